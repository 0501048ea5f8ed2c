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
//! Bytes from the network are decoded by [`framing`] and [`crate::wire`] only; a message that does not decode
//! is logged and dropped (a rollout: rejected by the learner's checks), never trusted.

mod actor_link;
mod endpoint;
pub mod framing;
mod host;
mod learner_link;
mod monitor;
mod router;

pub use actor_link::{NetActorLink, NetChunkMut};
pub use endpoint::{Endpoint, EndpointError, Protocol};
pub use host::NetHost;
pub use learner_link::{NetChunk, NetLearnerLink};
pub use monitor::{HostEvent, NetMonitor, NetPoll};
pub use router::{Router, RouterError, check_host_name};

use zenoh::pubsub::Publisher;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use crate::wire::{Heartbeat, LAYOUT_VERSION, Role};

use crate::TransportError;
use framing::encode_message;

pub(super) fn net(operation: &'static str) -> impl Fn(zenoh::Error) -> TransportError {
    move |e| TransportError::Net { operation, reason: reason(&e) }
}

/// zenoh's message without the source location it appends (a path into its own sources).
pub(super) fn reason(e: &zenoh::Error) -> String {
    let text = e.to_string();
    let message = text.split(" at /").next().unwrap_or(&text);
    message.trim_end_matches(['.', ' ']).to_string()
}

/// Writes zenoh's own log to stderr where the environment's `RUST_LOG` asks for it (for example
/// `RUST_LOG=zenoh=debug`): how a link breaks or a session is refused, seen from inside zenoh.
pub fn zenoh_log_from_env() {
    zenoh::try_init_log_from_env();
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

pub(super) fn bytes_of(sample: &Sample) -> std::borrow::Cow<'_, [u8]> {
    sample.payload().to_bytes()
}

/// A process's counters and heartbeat over zenoh.
pub(super) struct NetReporter {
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
