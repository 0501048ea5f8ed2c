//! The zenoh links for actors on other machines: [`NetActorLink`], [`NetLearnerLink`], the
//! learner machine's [`NetMonitor`] (the run's router, its door for joining hosts and its view of
//! their heartbeats), and the remote host's [`NetHost`].
//!
//! Topology: the orchestrator on the learner's machine opens a zenoh *router* listening on the
//! run's endpoint, `PROTOCOL/HOST:PORT`: the run's door for joining hosts and the witness of
//! their liveliness, which stays up while a learner process is restarted. Remote hosts' own
//! sessions are its *clients*. The learner process and the remote actors are zenoh *peers*
//! connected to the router, and the learner listens on the next port, `PORT + 1`
//! ([`Router::learner_endpoint`]), where every remote actor connects straight to it: rollouts,
//! weights and the table of chunks taken cross the network once, not twice through the router's
//! store and forward. zenoh reconnects a peer to the endpoints it was given, so remote actors
//! find a restarted learner at the same port. Peers find nothing by themselves (no multicast
//! scouting, no gossip): the run's machines are the ones named. Key expressions start with
//! `quadtrack/<run>/`, so two runs behind one router never meet ([`keys`]).
//!
//! Quality of service, and why:
//! - rollouts use `CongestionControl::Block`: a chunk is never dropped, and a full queue holds
//!   the actor back; the learner's subscriber is a bounded FIFO whose full state blocks zenoh's
//!   reader, so backpressure reaches the actor over the network. The actors' own flow control
//!   keeps at most `runtime.remote_actor_run_ahead` chunks of each remote actor in flight, so
//!   this rarely acts. What is in flight when a link breaks is lost with its connection: the
//!   actor learns of it when its session forgets the learner's subscriber, and stops waiting for
//!   those chunks (the learner counts them missing).
//! - weights are published with `Block` too and kept by a queryable that answers with the newest
//!   message, for actors that join late; an actor subscribes through a one-slot ring (only the
//!   newest policy matters).
//! - the table of chunks taken goes to a one-slot ring as well; heartbeats and metrics are
//!   dropped rather than waited for under congestion (the next comes within a second).
//! - hosts declare liveliness tokens, so the learner's machine learns at once when a host (its
//!   process or its network) is gone.
//!
//! Bytes from the network are decoded by [`crate::wire`] only; a message that does not decode
//! is logged and dropped (a rollout: rejected by the learner's checks), never trusted.

use std::fmt;
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use zenoh::handlers::{FifoChannel, FifoChannelHandler, RingChannel, RingChannelHandler};
use zenoh::liveliness::LivelinessToken;
use zenoh::matching::MatchingListener;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::query::Queryable;
use zenoh::sample::{Sample, SampleKind};
use zenoh::{Session, Wait};

use crate::ipc::stop_requested;
use crate::security::Security;
use crate::wire::{
    ActorMetrics, ChunksTaken, Heartbeat, JoinAnswer, JoinReply, JoinRequest, LAYOUT_VERSION, LearnerMetrics,
    MAX_ACTORS, PolicyId, Role, RolloutHeader, WeightsHeader, decode_join_answer, decode_join_request, decode_message,
    decode_rollout, decode_weights, decode_weights_message, encode_join_answer, encode_join_request, encode_message,
    encode_rollout, encode_weights_message,
};
use crate::{ActorLink, ChunkMut, ChunkRef, LearnerLink, ReceivedWeights, TransportError, Wake, log_line};

fn net(operation: &'static str) -> impl Fn(zenoh::Error) -> TransportError {
    move |e| TransportError::Net { operation, reason: reason(&e) }
}

/// zenoh's message without the source location it appends (a path into its own sources).
fn reason(e: &zenoh::Error) -> String {
    let text = e.to_string();
    let message = text.split(" at /").next().unwrap_or(&text);
    message.trim_end_matches(['.', ' ']).to_string()
}

/// Writes zenoh's own log to stderr where the environment's `RUST_LOG` asks for it (for example
/// `RUST_LOG=zenoh=debug`): how a link breaks or a session is refused, seen from inside zenoh.
pub fn zenoh_log_from_env() {
    zenoh::try_init_log_from_env();
}

/// How an endpoint's links are carried.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocol {
    /// Plain TCP: neither encrypted nor, without `[auth]`, authenticated.
    Tcp,
    /// QUIC over UDP: every link encrypted with TLS 1.3, configured by the security file's
    /// `[tls]`. (zenoh's TLS-over-TCP link is not built: at zenoh 1.10 it reads and writes one
    /// rustls connection from two tasks at once, and a write that meets a read in progress fails
    /// with "handshake not complete", closing the link and losing what was in flight.)
    Quic,
}

impl Protocol {
    fn prefix(self) -> &'static str {
        match self {
            Protocol::Tcp => "tcp",
            Protocol::Quic => "quic",
        }
    }
}

/// An endpoint, `tcp/HOST:PORT` or `quic/HOST:PORT`: where a run's router listens, or where hosts
/// reach it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint {
    protocol: Protocol,
    host: String,
    port: u16,
}

/// Why an endpoint was refused.
#[derive(Debug, thiserror::Error)]
#[error(
    "endpoint {given:?} is not valid: {reason} (expected tcp/HOST:PORT or quic/HOST:PORT, for example tcp/192.0.2.1:7447)"
)]
pub struct EndpointError {
    given: String,
    reason: &'static str,
}

impl FromStr for Endpoint {
    type Err = EndpointError;

    fn from_str(given: &str) -> Result<Endpoint, EndpointError> {
        let refuse = |reason| EndpointError { given: given.into(), reason };
        let (protocol, rest) = match given.split_once('/') {
            Some(("tcp", rest)) => (Protocol::Tcp, rest),
            Some(("quic", rest)) => (Protocol::Quic, rest),
            _ => return Err(refuse("only the tcp and quic transports are built")),
        };
        let (host, port) = rest.rsplit_once(':').ok_or_else(|| refuse("no port"))?;
        let port: u16 = port.parse().map_err(|_| refuse("the port is not a number from 1 to 65535"))?;
        if port == 0 {
            return Err(refuse("port 0 cannot be reached by other hosts; name a port"));
        }
        let bare = host.strip_prefix('[').and_then(|h| h.strip_suffix(']')).unwrap_or(host);
        let valid = !bare.is_empty()
            && bare.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | ':'))
            && (bare == host || bare.contains(':'));
        if !valid {
            return Err(refuse("the host is not an address or a name"));
        }
        Ok(Endpoint { protocol, host: host.into(), port })
    }
}

impl fmt::Display for Endpoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}:{}", self.protocol.prefix(), self.host, self.port)
    }
}

impl Endpoint {
    /// How the endpoint's links are carried.
    pub fn protocol(&self) -> Protocol {
        self.protocol
    }

    /// Where a process on the listening machine itself connects: the loopback address when the
    /// router listens on every address.
    pub fn from_same_machine(&self) -> Endpoint {
        let host = match self.host.as_str() {
            "0.0.0.0" => "127.0.0.1",
            "[::]" => "[::1]",
            other => other,
        };
        Endpoint { protocol: self.protocol, host: host.into(), port: self.port }
    }

    /// The same host and transport at the next port (None at port 65535).
    fn next_port(&self) -> Option<Endpoint> {
        Some(Endpoint { protocol: self.protocol, host: self.host.clone(), port: self.port.checked_add(1)? })
    }
}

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
        match (endpoint.protocol, tls) {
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

/// The run's key expressions: the one place they are spelled.
pub mod keys {
    use crate::wire::Role;

    /// Actor `id`'s rollouts.
    pub fn rollouts(run: &str, id: u32) -> String {
        format!("quadtrack/{run}/rollouts/{id}")
    }
    /// Every actor's rollouts.
    pub fn all_rollouts(run: &str) -> String {
        format!("quadtrack/{run}/rollouts/*")
    }
    /// The learner's weights (published, and kept by a queryable).
    pub fn weights(run: &str) -> String {
        format!("quadtrack/{run}/weights")
    }
    /// The learner's table of chunks taken.
    pub fn chunks_taken(run: &str) -> String {
        format!("quadtrack/{run}/chunks-taken")
    }
    /// A process's heartbeat.
    pub fn heartbeat(run: &str, role: Role, id: u32) -> String {
        let role = match role {
            Role::Learner => "learner",
            Role::Actor => "actor",
        };
        format!("quadtrack/{run}/heartbeat/{role}/{id}")
    }
    /// Every heartbeat of the run.
    pub fn all_heartbeats(run: &str) -> String {
        format!("quadtrack/{run}/heartbeat/**")
    }
    /// Actor `id`'s counters.
    pub fn actor_metrics(run: &str, id: u32) -> String {
        format!("quadtrack/{run}/metrics/actor/{id}")
    }
    /// Every actor's counters.
    pub fn all_actor_metrics(run: &str) -> String {
        format!("quadtrack/{run}/metrics/actor/*")
    }
    /// The learner's counters.
    pub fn learner_metrics(run: &str) -> String {
        format!("quadtrack/{run}/metrics/learner")
    }
    /// The run's door for hosts that join.
    pub fn join(run: &str) -> String {
        format!("quadtrack/{run}/join")
    }
    /// The door of whichever run the router serves.
    pub const ANY_JOIN: &str = "quadtrack/*/join";
    /// The liveliness token of a remote host.
    pub fn host(run: &str, host: &str) -> String {
        format!("quadtrack/{run}/hosts/{host}")
    }
    /// Every remote host's token.
    pub fn all_hosts(run: &str) -> String {
        format!("quadtrack/{run}/hosts/*")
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
enum Part<'a> {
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
fn open(router: &Router, part: Part) -> Result<Session, TransportError> {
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

fn bytes_of(sample: &Sample) -> std::borrow::Cow<'_, [u8]> {
    sample.payload().to_bytes()
}

/// A process's counters and heartbeat over zenoh.
struct NetReporter {
    metrics: Publisher<'static>,
    heartbeat: Publisher<'static>,
    role: Role,
    id: u32,
    beats: u64,
}

impl NetReporter {
    fn declare(
        session: &Session,
        metrics_key: String,
        run: &str,
        role: Role,
        id: u32,
    ) -> Result<NetReporter, TransportError> {
        let metrics = session.declare_publisher(metrics_key).wait().map_err(net("declaring the metrics publisher"))?;
        let heartbeat = session
            .declare_publisher(keys::heartbeat(run, role, id))
            .wait()
            .map_err(net("declaring the heartbeat publisher"))?;
        Ok(NetReporter { metrics, heartbeat, role, id, beats: 0 })
    }

    fn report(&mut self, metrics: Vec<u8>) -> Result<(), TransportError> {
        self.metrics.put(metrics).wait().map_err(net("sending metrics"))?;
        let beat = Heartbeat {
            role: self.role as u32,
            id: self.id,
            pid: std::process::id(),
            layout_version: LAYOUT_VERSION,
            beat: self.beats,
        };
        // A lost heartbeat is only a late one; the next is a second away.
        let _ = self.heartbeat.put(encode_message(&beat)).wait();
        self.beats += 1;
        Ok(())
    }
}

/// A remote actor's end of the zenoh transport.
pub struct NetActorLink {
    rollouts: Publisher<'static>,
    weights: Subscriber<RingChannelHandler<Sample>>,
    chunks_taken: Subscriber<RingChannelHandler<Sample>>,
    /// The newest weights when the actor joined or its link to the learner came back, from the
    /// learner's queryable.
    joined_with: Option<ReceivedWeights>,
    /// The run's name, to ask for the newest weights again.
    run: String,
    /// The policy of the last weights handed out, so a message received twice (by the query
    /// and the subscription) is handed out once.
    delivered: Option<(PolicyId, u32)>,
    reporter: NetReporter,
    host: u32,
    /// The payload buffer of the last chunk sent, reused for the next.
    spare: Vec<f32>,
    /// Set when this session stops knowing of the learner's subscriber: the link to the learner
    /// broke (or the learner went), and what was in flight may be lost.
    learner_lost: Arc<AtomicBool>,
    _learner_watch: MatchingListener<()>,
    // Declared last so the ports above go before the session.
    session: Session,
}

impl NetActorLink {
    /// Joins run `run` through `router` as actor `id` of host number `host`, connected straight
    /// to the learner at [`Router::learner_endpoint`].
    pub fn connect(router: &Router, run: &str, id: u32, host: u32) -> Result<NetActorLink, TransportError> {
        // Installs the handler that turns SIGINT and SIGTERM into stop requests.
        stop_requested();
        let learner = router.learner_endpoint();
        let session = open(router, Part::Actor { learner: &learner })?;
        let rollouts = session
            .declare_publisher(keys::rollouts(run, id))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(net("declaring the rollout publisher"))?;
        let weights = session
            .declare_subscriber(keys::weights(run))
            .with(RingChannel::new(1))
            .wait()
            .map_err(net("subscribing to weights"))?;
        let chunks_taken = session
            .declare_subscriber(keys::chunks_taken(run))
            .with(RingChannel::new(1))
            .wait()
            .map_err(net("subscribing to the chunks taken"))?;
        let reporter = NetReporter::declare(&session, keys::actor_metrics(run, id), run, Role::Actor, id)?;
        wait_for_the_learner(&rollouts, &learner)?;
        let learner_lost = Arc::new(AtomicBool::new(false));
        let lost = learner_lost.clone();
        let learner_watch = rollouts
            .matching_listener()
            .callback(move |status| {
                if !status.matching() {
                    lost.store(true, Ordering::SeqCst);
                }
            })
            .wait()
            .map_err(net("watching the learner's subscriber"))?;
        let joined_with = newest_weights_of(&session, run)?;
        Ok(NetActorLink {
            rollouts,
            weights,
            chunks_taken,
            joined_with,
            run: run.to_string(),
            delivered: None,
            reporter,
            host,
            spare: Vec::new(),
            learner_lost,
            _learner_watch: learner_watch,
            session,
        })
    }
}

/// How long a new actor waits to see the learner's subscriber.
const LEARNER_UNSEEN: Duration = Duration::from_secs(10);

/// Waits until this session knows of the learner's subscriber to `rollouts`, which it learns
/// over its direct link to the learner at `learner` (the router does not relay between peers):
/// a peer sends a publication only to subscribers it knows of, and it learns of them shortly
/// after the link opens, so a chunk sent at once (over an encrypted link, whose handshake makes
/// the window wider) could go nowhere. Without a learner after [`LEARNER_UNSEEN`] the actor says
/// so and goes on as it does while a learner is restarted (zenoh keeps trying the endpoint).
fn wait_for_the_learner(rollouts: &Publisher<'static>, learner: &Endpoint) -> Result<(), TransportError> {
    let start = Instant::now();
    while !rollouts.matching_status().wait().map_err(net("asking for the learner's subscriber"))?.matching() {
        if stop_requested() {
            break;
        }
        if start.elapsed() > LEARNER_UNSEEN {
            log_line(format_args!(
                "no learner reached at {learner} after {} s (the router's port + 1 must be open to this host too); waiting for it",
                LEARNER_UNSEEN.as_secs()
            ));
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(())
}

/// The learner's newest weights, asked of its queryable (None before its first publication).
fn newest_weights_of(session: &Session, run: &str) -> Result<Option<ReceivedWeights>, TransportError> {
    let replies = session
        .get(keys::weights(run))
        .timeout(Duration::from_secs(2))
        .wait()
        .map_err(net("asking for the newest weights"))?;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            return Ok(received_weights(&bytes_of(sample)));
        }
    }
    Ok(None)
}

/// Decodes a weights message; one whose header does not even frame is logged and dropped.
fn received_weights(message: &[u8]) -> Option<ReceivedWeights> {
    match decode_weights_message(message) {
        Ok((header, bytes)) => Some(ReceivedWeights { header, snapshot: decode_weights(&header, bytes) }),
        Err(e) => {
            log_line(format_args!("weights from the network dropped: {e}"));
            None
        }
    }
}

/// A chunk being written for the network: owned memory, sent as one message.
pub struct NetChunkMut {
    header: RolloutHeader,
    payload: Vec<f32>,
}

impl ChunkMut for NetChunkMut {
    fn header_mut(&mut self) -> &mut RolloutHeader {
        &mut self.header
    }
    fn payload_mut(&mut self) -> &mut [f32] {
        &mut self.payload
    }
}

impl ActorLink for NetActorLink {
    type Chunk = NetChunkMut;

    fn loan_chunk(&mut self, len: usize) -> Result<NetChunkMut, TransportError> {
        let mut payload = std::mem::take(&mut self.spare);
        payload.resize(len, 0.0);
        Ok(NetChunkMut { header: RolloutHeader::default(), payload })
    }

    fn send_chunk(&mut self, chunk: NetChunkMut) -> Result<(), TransportError> {
        self.rollouts.put(encode_rollout(&chunk.header, &chunk.payload)).wait().map_err(net("sending a chunk"))?;
        self.spare = chunk.payload;
        Ok(())
    }

    fn newest_weights(&mut self) -> Result<Option<ReceivedWeights>, TransportError> {
        let mut newest = self.joined_with.take();
        while let Some(sample) = self.weights.try_recv().map_err(net("receiving weights"))? {
            newest = received_weights(&bytes_of(&sample)).or(newest);
        }
        let Some(weights) = newest else { return Ok(None) };
        let name = (weights.header.policy(), weights.header.flags);
        if self.delivered == Some(name) {
            return Ok(None);
        }
        self.delivered = Some(name);
        Ok(Some(weights))
    }

    fn newest_chunks_taken(&mut self) -> Result<Option<ChunksTaken>, TransportError> {
        let mut newest = None;
        while let Some(sample) = self.chunks_taken.try_recv().map_err(net("receiving the chunks taken"))? {
            match decode_message::<ChunksTaken>(&bytes_of(&sample), "chunks-taken") {
                Ok(table) => newest = Some(table),
                Err(e) => log_line(format_args!("a table of chunks taken from the network dropped: {e}")),
            }
        }
        Ok(newest)
    }

    fn report(&mut self, metrics: &ActorMetrics) -> Result<(), TransportError> {
        let metrics = ActorMetrics { host: self.host, ..*metrics };
        self.reporter.report(encode_message(&metrics))
    }

    // Once the link broke, what it had in flight is written off when the learner's subscriber
    // is known again, not before: what the actor sent meanwhile would go nowhere, so it waits.
    // The learner may be a new one, which published its first weights before this actor's link
    // to it was back: they are asked of its queryable, as on joining, or the actor would go on
    // with a policy the new learner does not take chunks of, waiting for weights that come only
    // after an update.
    fn lost_in_flight(&mut self) -> bool {
        if !self.learner_lost.load(Ordering::SeqCst) {
            return false;
        }
        let back = self.rollouts.matching_status().wait().is_ok_and(|status| status.matching());
        if back {
            self.learner_lost.store(false, Ordering::SeqCst);
            match newest_weights_of(&self.session, &self.run) {
                Ok(newest) => self.joined_with = newest.or(self.joined_with.take()),
                Err(e) => {
                    log_line(format_args!("the learner's newest weights not asked for after its link came back: {e}"))
                }
            }
        }
        back
    }

    fn stop_requested(&self) -> bool {
        stop_requested()
    }
}

impl Drop for NetActorLink {
    fn drop(&mut self) {
        // Closing drains the session's send queues, so the last chunk and the final counters
        // leave before the process ends (a session merely dropped may lose them).
        let _ = self.session.close().wait();
    }
}

/// The learner's end of the zenoh transport, for the chunks of remote actors.
pub struct NetLearnerLink {
    rollouts: Subscriber<FifoChannelHandler<Sample>>,
    /// A chunk taken off the queue by [`LearnerLink::wait`], not yet received.
    pending: Option<Sample>,
    weights: Publisher<'static>,
    /// The newest weights message, which the queryable hands to actors that join later.
    newest_weights: Arc<Mutex<Option<Vec<u8>>>>,
    _weights_queryable: Queryable<()>,
    chunks_taken: Publisher<'static>,
    reporter: NetReporter,
    session: Session,
}

/// How many remote chunks may wait at the learner before zenoh stops reading (backpressure).
const QUEUED_CHUNKS: usize = 2 * MAX_ACTORS;

impl NetLearnerLink {
    /// Serves run `run` to the remote actors: connected to `router`, a router listening on this
    /// machine, and listening at its [`Router::learner_endpoint`].
    pub fn connect(router: &Router, run: &str) -> Result<NetLearnerLink, TransportError> {
        stop_requested();
        let session = open(&router.from_same_machine(), Part::Learner { listen: &router.learner_endpoint() })?;
        let rollouts = session
            .declare_subscriber(keys::all_rollouts(run))
            .with(FifoChannel::new(QUEUED_CHUNKS))
            .wait()
            .map_err(net("subscribing to rollouts"))?;
        let weights = session
            .declare_publisher(keys::weights(run))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(net("declaring the weights publisher"))?;
        let newest_weights: Arc<Mutex<Option<Vec<u8>>>> = Arc::default();
        let kept = newest_weights.clone();
        let weights_queryable = session
            .declare_queryable(keys::weights(run))
            .callback(move |query| {
                let newest = kept.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).clone();
                if let Some(message) = newest {
                    // An actor that asked and is gone needs no answer.
                    let _ = query.reply(query.key_expr().clone(), message).wait();
                }
            })
            .wait()
            .map_err(net("declaring the weights queryable"))?;
        let chunks_taken = session
            .declare_publisher(keys::chunks_taken(run))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(net("declaring the chunks-taken publisher"))?;
        let reporter = NetReporter::declare(&session, keys::learner_metrics(run), run, Role::Learner, 0)?;
        Ok(NetLearnerLink {
            rollouts,
            pending: None,
            weights,
            newest_weights,
            _weights_queryable: weights_queryable,
            chunks_taken,
            reporter,
            session,
        })
    }
}

impl Drop for NetLearnerLink {
    fn drop(&mut self) {
        // As for an actor: the final weights and counters leave before the session ends.
        let _ = self.session.close().wait();
    }
}

/// A chunk received over the network, decoded into owned memory.
pub struct NetChunk {
    header: RolloutHeader,
    payload: Vec<f32>,
}

impl ChunkRef for NetChunk {
    fn header(&self) -> &RolloutHeader {
        &self.header
    }
    fn payload(&self) -> &[f32] {
        &self.payload
    }
}

impl LearnerLink for NetLearnerLink {
    type Chunk = NetChunk;

    fn wait(&mut self, timeout: Duration) -> Result<Wake, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            if stop_requested() {
                return Ok(Wake::Stop);
            }
            if self.pending.is_some() {
                return Ok(Wake::Ready);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            // In slices, so that a stop request is seen within a twentieth of a second.
            self.pending =
                self.rollouts.recv_timeout(left.min(Duration::from_millis(50))).map_err(net("waiting for rollouts"))?;
            if self.pending.is_none() && left.is_zero() {
                return Ok(Wake::Timeout);
            }
        }
    }

    fn receive_chunk(&mut self) -> Result<Option<NetChunk>, TransportError> {
        let sample = match self.pending.take() {
            Some(sample) => sample,
            None => match self.rollouts.try_recv().map_err(net("receiving a chunk"))? {
                Some(sample) => sample,
                None => return Ok(None),
            },
        };
        // Owned by the chunk, which the learner holds until its batch is trained: one allocation
        // per remote chunk (a local chunk is read in place).
        let mut payload = Vec::new();
        let header = decode_rollout(&bytes_of(&sample), &mut payload).unwrap_or_else(|e| {
            // A header of layout version 0, which the learner's checks reject and count.
            log_line(format_args!("a rollout message on {} does not decode: {e}; rejecting it", sample.key_expr()));
            RolloutHeader::default()
        });
        Ok(Some(NetChunk { header, payload }))
    }

    fn publish_weights(&mut self, header: &WeightsHeader, bytes: &[u8]) -> Result<(), TransportError> {
        let message = encode_weights_message(header, bytes);
        *self.newest_weights.lock().unwrap_or_else(|poisoned| poisoned.into_inner()) = Some(message.clone());
        self.weights.put(message).wait().map_err(net("publishing weights"))
    }

    fn publish_chunks_taken(&mut self, taken: &ChunksTaken) -> Result<(), TransportError> {
        self.chunks_taken.put(encode_message(taken)).wait().map_err(net("publishing the chunks taken"))
    }

    fn report(&mut self, metrics: &LearnerMetrics) -> Result<(), TransportError> {
        self.reporter.report(encode_message(metrics))
    }
}

/// A remote host coming or going, as its liveliness token says.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum HostEvent {
    /// The host joined (or came back).
    Up(String),
    /// The host is gone: its process ended or its network went.
    Down(String),
}

/// What the learner machine's monitor heard from remote hosts since the previous poll.
#[derive(Debug, Default)]
pub struct NetPoll {
    /// Heartbeats of remote actors.
    pub heartbeats: Vec<Heartbeat>,
    /// Counters of remote actors, oldest first.
    pub actor_metrics: Vec<ActorMetrics>,
    /// Hosts that came or went.
    pub hosts: Vec<HostEvent>,
    /// Messages that did not decode (dropped).
    pub malformed: u64,
}

/// The learner machine's side of the network: the run's zenoh router on the listening
/// endpoint, the queryable that answers joining hosts, and subscriptions to the remote actors'
/// heartbeats and counters and the hosts' tokens.
pub struct NetMonitor {
    heartbeats: Subscriber<FifoChannelHandler<Sample>>,
    actor_metrics: Subscriber<FifoChannelHandler<Sample>>,
    hosts: Subscriber<FifoChannelHandler<Sample>>,
    _join: Queryable<()>,
    _session: Session,
}

impl NetMonitor {
    /// Opens `router`, listening, for run `run`; `answer` decides each host's place in the run.
    pub fn listen(
        router: &Router,
        run: &str,
        answer: impl Fn(JoinRequest) -> JoinAnswer + Send + Sync + 'static,
    ) -> Result<NetMonitor, TransportError> {
        let session = open(router, Part::Router)?;
        let join = session
            .declare_queryable(keys::join(run))
            .callback(move |query| {
                let request = query.payload().map(|bytes| decode_join_request(&bytes.to_bytes()));
                let reply = match request {
                    Some(Ok(request)) if request.layout_version != LAYOUT_VERSION => Err(format!(
                        "the host speaks layout version {} and this run {LAYOUT_VERSION}: build both from the same source",
                        request.layout_version
                    )),
                    Some(Ok(request)) => answer(request),
                    Some(Err(e)) => Err(format!("the join request does not decode: {e}")),
                    None => Err("a join request must say who joins".into()),
                };
                let _ = query.reply(query.key_expr().clone(), encode_join_answer(&reply)).wait();
            })
            .wait()
            .map_err(net("declaring the join queryable"))?;
        let fifo = || FifoChannel::new(4096);
        let heartbeats = session
            .declare_subscriber(keys::all_heartbeats(run))
            .with(fifo())
            .wait()
            .map_err(net("subscribing to heartbeats"))?;
        let actor_metrics = session
            .declare_subscriber(keys::all_actor_metrics(run))
            .with(fifo())
            .wait()
            .map_err(net("subscribing to actor metrics"))?;
        let hosts = session
            .liveliness()
            .declare_subscriber(keys::all_hosts(run))
            .history(true)
            .with(fifo())
            .wait()
            .map_err(net("subscribing to the hosts' tokens"))?;
        Ok(NetMonitor { heartbeats, actor_metrics, hosts, _join: join, _session: session })
    }

    /// Everything heard since the previous poll. Only actors' heartbeats are kept: the learner's
    /// own goes to the orchestrator over shared memory.
    pub fn poll(&mut self) -> Result<NetPoll, TransportError> {
        let mut poll = NetPoll::default();
        while let Some(sample) = self.heartbeats.try_recv().map_err(net("receiving heartbeats"))? {
            match decode_message::<Heartbeat>(&bytes_of(&sample), "heartbeat") {
                Ok(beat) if beat.role == Role::Actor as u32 => poll.heartbeats.push(beat),
                Ok(_) => {}
                Err(_) => poll.malformed += 1,
            }
        }
        while let Some(sample) = self.actor_metrics.try_recv().map_err(net("receiving actor metrics"))? {
            match decode_message::<ActorMetrics>(&bytes_of(&sample), "actor metrics") {
                Ok(metrics) => poll.actor_metrics.push(metrics),
                Err(_) => poll.malformed += 1,
            }
        }
        while let Some(sample) = self.hosts.try_recv().map_err(net("receiving host tokens"))? {
            let host = sample.key_expr().as_str().rsplit('/').next().unwrap_or_default().to_string();
            poll.hosts.push(match sample.kind() {
                SampleKind::Put => HostEvent::Up(host),
                SampleKind::Delete => HostEvent::Down(host),
            });
        }
        Ok(poll)
    }
}

/// A remote host's place in a run: its session with the run's router, its liveliness token,
/// and the heartbeats of the run's processes (its own actors' and the learner's).
pub struct NetHost {
    heartbeats: Subscriber<FifoChannelHandler<Sample>>,
    _token: LivelinessToken,
    _session: Session,
}

impl NetHost {
    /// Asks `router` for a place in its run (`run`, or whichever it serves) and
    /// declares the host present.
    pub fn join(
        router: &Router,
        run: Option<&str>,
        request: &JoinRequest,
    ) -> Result<(NetHost, JoinReply), TransportError> {
        check_host_name(&request.host)?;
        let session = open(router, Part::Client)?;
        let key = run.map_or_else(|| keys::ANY_JOIN.to_string(), keys::join);
        let replies = session
            .get(key)
            .payload(encode_join_request(request))
            .timeout(Duration::from_secs(10))
            .wait()
            .map_err(net("asking to join"))?;
        let endpoint = router.endpoint();
        let refused = |reason: String| TransportError::Join { endpoint: endpoint.to_string(), reason };
        let sample = replies.recv().ok().and_then(|reply| reply.into_result().ok()).ok_or_else(|| {
            TransportError::NoRun { endpoint: endpoint.to_string(), run: run.unwrap_or("any run").to_string() }
        })?;
        let reply = decode_join_answer(&bytes_of(&sample))
            .map_err(|e| refused(format!("the answer does not decode: {e}")))?
            .map_err(refused)?;
        let token = session
            .liveliness()
            .declare_token(keys::host(&reply.run, &request.host))
            .wait()
            .map_err(net("declaring the host's token"))?;
        let heartbeats = session
            .declare_subscriber(keys::all_heartbeats(&reply.run))
            .with(FifoChannel::new(4096))
            .wait()
            .map_err(net("subscribing to heartbeats"))?;
        Ok((NetHost { heartbeats, _token: token, _session: session }, reply))
    }

    /// The heartbeats heard since the previous poll (malformed ones dropped).
    pub fn poll(&mut self) -> Result<Vec<Heartbeat>, TransportError> {
        let mut beats = Vec::new();
        while let Some(sample) = self.heartbeats.try_recv().map_err(net("receiving heartbeats"))? {
            if let Ok(beat) = decode_message::<Heartbeat>(&bytes_of(&sample), "heartbeat") {
                beats.push(beat);
            }
        }
        Ok(beats)
    }
}
