//! The run's zenoh router (the learner machine's door and witness), opening a session with
//! it, and the names hosts may take.

use zenoh::{Session, Wait};

use crate::security::Security;

use super::endpoint::{Endpoint, Protocol};
use super::reason;
use crate::TransportError;

/// The run's router as this machine reaches it: its endpoint, and how the sessions to it are
/// secured (none: plain TCP, anyone who reaches the port can join).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Router {
    endpoint: Endpoint,
    security: Option<Security>,
}

/// Why an endpoint and a security file do not go together.
#[derive(Debug, thiserror::Error)]
pub enum RouterError {
    /// A `quic/` endpoint without a security file's `[tls]`.
    #[error("endpoint {0} needs a security file with a [tls] table (--security FILE)")]
    QuicWithoutCertificates(Endpoint),
    /// A security file's `[tls]` with a `tcp/` endpoint, which would carry the run unencrypted.
    #[error("the security file {file} has a [tls] table but the endpoint {endpoint} is plain TCP: name it quic/...")]
    CertificatesWithoutTls {
        /// The endpoint given.
        endpoint: Endpoint,
        /// The security file.
        file: std::path::PathBuf,
    },
    /// The router's port is the last one, leaving none for the learner.
    #[error("endpoint {0} leaves no port for the learner, which listens on the router's port + 1: name a lower port")]
    NoLearnerPort(Endpoint),
    /// The security file does not let a router admit anyone.
    #[error(transparent)]
    Security(#[from] crate::security::SecurityError),
}

impl Router {
    /// The router at `endpoint`, reached as `security` says; encryption (QUIC and `[tls]`) is in both or in neither.
    pub fn connecting(endpoint: Endpoint, security: Option<Security>) -> Result<Router, RouterError> {
        let tls = security.as_ref().is_some_and(Security::has_tls);
        match (endpoint.protocol(), tls) {
            (Protocol::Quic, false) => Err(RouterError::QuicWithoutCertificates(endpoint)),
            (Protocol::Tcp, true) => Err(RouterError::CertificatesWithoutTls {
                file: security.as_ref().map(|s| s.file().to_path_buf()).unwrap_or_default(),
                endpoint,
            }),
            _ if endpoint.next_port().is_none() => Err(RouterError::NoLearnerPort(endpoint)),
            _ => Ok(Router { endpoint, security }),
        }
    }

    /// The router to open on this machine at `endpoint`, secured as `security` says: as
    /// [`Router::connecting`], and with `[auth]` the file names the users it admits.
    pub fn listening(endpoint: Endpoint, security: Option<Security>) -> Result<Router, RouterError> {
        let router = Router::connecting(endpoint, security)?;
        if let Some(security) = &router.security {
            security.zenoh_settings(true)?;
        }
        Ok(router)
    }

    /// Where it listens.
    pub fn endpoint(&self) -> &Endpoint {
        &self.endpoint
    }

    /// Where the run's learner listens for remote actors: the router's host and transport at
    /// the next port, secured alike.
    pub fn learner_endpoint(&self) -> Endpoint {
        // Checked when the router was made.
        self.endpoint.next_port().expect("a router's port is below 65535")
    }

    /// How sessions to it are secured.
    pub fn security(&self) -> Option<&Security> {
        self.security.as_ref()
    }

    /// The same router as a process on its own machine reaches it ([`Endpoint::from_same_machine`]).
    pub fn from_same_machine(&self) -> Router {
        Router { endpoint: self.endpoint.from_same_machine(), security: self.security.clone() }
    }
}

/// Checks that a host's name can be one segment of a key expression.
pub fn check_host_name(host: &str) -> Result<(), TransportError> {
    if host.is_empty()
        || host.len() > 64
        || !host.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
    {
        return Err(TransportError::RunName {
            name: host.into(),
            reason: "a host name has 1 to 64 ASCII letters, digits, '-', '_' or '.'",
        });
    }
    Ok(())
}

/// What a zenoh session is to the run.
pub(super) enum Part<'a> {
    /// The run's router, listening on its endpoint.
    Router,
    /// A client of the router: a remote host's own session.
    Client,
    /// The learner: a peer of the router that listens for remote actors on `listen`.
    Learner { listen: &'a Endpoint },
    /// A remote actor: a peer of the router, connected straight to the learner at `learner`.
    Actor { learner: &'a Endpoint },
}

/// Opens a zenoh session of the run, as `part` says, with `router` the run's router as this
/// machine reaches it.
pub(super) fn open(router: &Router, part: Part) -> Result<Session, TransportError> {
    let endpoint = &router.endpoint;
    let list = |endpoints: &[&Endpoint]| {
        let quoted: Vec<String> = endpoints.iter().map(|e| format!("{:?}", e.to_string())).collect();
        format!("[{}]", quoted.join(", "))
    };
    let (mode, listen, connect) = match part {
        Part::Router => ("router", list(&[endpoint]), list(&[])),
        Part::Client => ("client", list(&[]), list(&[endpoint])),
        Part::Learner { listen } => ("peer", list(&[listen]), list(&[endpoint])),
        Part::Actor { learner } => ("peer", list(&[]), list(&[endpoint, learner])),
    };
    let listens = matches!(part, Part::Router | Part::Learner { .. });
    let mut config = zenoh::Config::default();
    let mut settings = vec![
        ("mode", format!("{mode:?}")),
        ("listen/endpoints", listen),
        ("connect/endpoints", connect),
        // The run's machines are the ones named: nothing is discovered or announced, by
        // multicast or by gossip among peers.
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
    ];
    if let Some(security) = &router.security {
        let secured = security
            .zenoh_settings(listens)
            .map_err(|e| TransportError::Net { operation: "configuring zenoh", reason: e.to_string() })?;
        settings.extend(secured);
    }
    for (key, value) in settings {
        config
            .insert_json5(key, &value)
            .map_err(|e| TransportError::Net { operation: "configuring zenoh", reason: format!("{key}: {e}") })?;
    }
    zenoh::open(config).wait().map_err(|e| {
        // zenoh says only that no endpoint answered; with security, a refused certificate or
        // password looks the same from here.
        let hint = match (&router.security, listens) {
            (Some(_), false) => {
                " (is the run's router up there, and does it accept this machine's certificate and password?)"
            }
            _ => "",
        };
        let (operation, at) = match part {
            Part::Router => ("listening", endpoint),
            Part::Learner { listen } => ("listening", listen),
            Part::Client | Part::Actor { .. } => ("connecting", endpoint),
        };
        TransportError::Net { operation, reason: format!("{at}: {}{hint}", reason(&e)) }
    })
}
