//! Where a run's zenoh router and learner are reached: `PROTOCOL/HOST:PORT`.

use std::fmt;
use std::str::FromStr;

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
    pub(super) fn next_port(&self) -> Option<Endpoint> {
        Some(Endpoint { protocol: self.protocol, host: self.host.clone(), port: self.port.checked_add(1)? })
    }
}
