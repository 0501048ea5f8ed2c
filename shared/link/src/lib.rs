//! What crosses a process boundary, defined once: the wire types ([`wire`]), the two interfaces
//! the actor and the learner are written against ([`ActorLink`], [`LearnerLink`]), and their
//! implementations: iceoryx2 shared memory for processes on one machine ([`ipc`]), zenoh for
//! actors on other machines ([`net`]), an in-process queue for the serial runner and tests
//! ([`local`]), and [`joined::JoinedLearnerLink`], a learner's two links taken as one.
//!
//! Architecture invariant: the actor and learner crates name no transport library; they see
//! these traits.

pub mod ipc;
pub mod joined;
pub mod local;
pub mod net;
pub mod security;
pub mod wire;

use std::path::PathBuf;
use std::time::Duration;

use crate::ipc::services::ServiceError;
use crate::wire::{ActorMetrics, ChunksTaken, LearnerMetrics, RolloutHeader, WeightsHeader, WireError};
use nets::snapshot::PolicySnapshot;

/// Why the transport failed.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// A service could not be created or opened.
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// The run name cannot name files.
    #[error("run name {name:?} is not valid: {reason}")]
    RunName {
        /// The name given.
        name: String,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// iceoryx2 refused an operation (node, port, loan, send, receive, wait).
    #[error("{operation} failed: {reason}")]
    Ipc {
        /// What was attempted.
        operation: &'static str,
        /// What iceoryx2 said.
        reason: String,
    },
    /// zenoh refused an operation (session, declaration, put, receive).
    #[error("{operation} failed: {reason}")]
    Net {
        /// What was attempted.
        operation: &'static str,
        /// What zenoh said.
        reason: String,
    },
    /// The router answered no join request: it serves no run (of that name) yet.
    #[error("no run answered at {endpoint} ({run})")]
    NoRun {
        /// Where it asked.
        endpoint: String,
        /// The run asked for, or "any run".
        run: String,
    },
    /// A host could not join a run.
    #[error("joining the run at {endpoint} failed: {reason}")]
    Join {
        /// Where it asked.
        endpoint: String,
        /// Why not.
        reason: String,
    },
    /// A filesystem operation of the scope failed.
    #[error("{path}: {error}")]
    Io {
        /// The path.
        path: PathBuf,
        /// What the OS said.
        error: std::io::Error,
    },
}

/// A rollout chunk being written.
pub trait ChunkMut {
    /// Its header.
    fn header_mut(&mut self) -> &mut RolloutHeader;
    /// Its payload.
    fn payload_mut(&mut self) -> &mut [f32];
}

/// A received rollout chunk.
pub trait ChunkRef {
    /// Its header.
    fn header(&self) -> &RolloutHeader;
    /// Its payload.
    fn payload(&self) -> &[f32];
}

/// Weights as received: the header and the decoded snapshot, or why it did not decode.
pub struct ReceivedWeights {
    /// The header.
    pub header: WeightsHeader,
    /// The snapshot.
    pub snapshot: Result<PolicySnapshot, WireError>,
}

/// What an actor needs from the transport.
pub trait ActorLink {
    /// A chunk being written.
    type Chunk: ChunkMut;
    /// A chunk of `len` floats to write into; in shared memory where the transport has it.
    fn loan_chunk(&mut self, len: usize) -> Result<Self::Chunk, TransportError>;
    /// Publishes a written chunk and wakes the learner. Waits while the learner's queue for this
    /// actor is full, unless a stop is requested.
    fn send_chunk(&mut self, chunk: Self::Chunk) -> Result<(), TransportError>;
    /// The newest weights published since the previous call, if any.
    fn newest_weights(&mut self) -> Result<Option<ReceivedWeights>, TransportError>;
    /// The newest table of what the learner has taken of each actor's chunks, if one was
    /// published since the previous call.
    fn newest_chunks_taken(&mut self) -> Result<Option<ChunksTaken>, TransportError>;
    /// Publishes the actor's counters and a heartbeat.
    fn report(&mut self, metrics: &ActorMetrics) -> Result<(), TransportError>;
    /// Whether chunks sent before this call may have been lost on the way: true once, when the
    /// link to the learner is whole again after it broke. Shared memory loses none; a network
    /// link loses what was in flight when its connection closed.
    fn lost_in_flight(&mut self) -> bool;
    /// Whether the actor was asked to stop (a signal to its process; an in-process actor's
    /// caller simply stops calling). Latched: once true it stays true.
    fn stop_requested(&self) -> bool;
}

/// Why [`LearnerLink::wait`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// An actor published something.
    Ready,
    /// The timeout passed.
    Timeout,
    /// A stop was requested.
    Stop,
}

/// What the learner needs from the transport.
pub trait LearnerLink {
    /// A received chunk.
    type Chunk: ChunkRef;
    /// Sleeps until an actor publishes, the timeout passes or a stop is requested.
    fn wait(&mut self, timeout: Duration) -> Result<Wake, TransportError>;
    /// The next received chunk, if any.
    fn receive_chunk(&mut self) -> Result<Option<Self::Chunk>, TransportError>;
    /// Publishes weights to every actor (and to any that joins later).
    fn publish_weights(&mut self, header: &WeightsHeader, bytes: &[u8]) -> Result<(), TransportError>;
    /// Publishes what the learner has taken of each actor's chunks.
    fn publish_chunks_taken(&mut self, taken: &ChunksTaken) -> Result<(), TransportError>;
    /// Publishes the learner's counters and a heartbeat.
    fn report(&mut self, metrics: &LearnerMetrics) -> Result<(), TransportError>;
}

/// Where [`log_line`] writes instead of stderr, when a process's terminal view is drawn there.
type LogSink = std::sync::Arc<dyn Fn(&str) + Send + Sync>;

static LOG_SINK: std::sync::RwLock<Option<LogSink>> = std::sync::RwLock::new(None);

/// Sends this process's log lines to `sink` (a terminal view that prints them above its
/// progress bar), or back to stderr with None.
pub fn set_log_sink(sink: Option<LogSink>) {
    *LOG_SINK.write().unwrap_or_else(|poisoned| poisoned.into_inner()) = sink;
}

/// Writes one line to stderr, ignoring failure: the orchestrator forwards its children's stderr,
/// and a process whose reader is gone must still reach its checkpoint or final report instead of
/// panicking in `eprintln!`. Every process logs through this one function (which a terminal
/// view may redirect, [`set_log_sink`]).
pub fn log_line(line: std::fmt::Arguments<'_>) {
    use std::io::Write;
    let sink = LOG_SINK.read().unwrap_or_else(|poisoned| poisoned.into_inner()).clone();
    match sink {
        Some(sink) => sink(&line.to_string()),
        None => {
            let _ = writeln!(std::io::stderr().lock(), "{line}");
        }
    }
}
