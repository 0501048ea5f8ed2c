//! The messages of the runtime, defined once for every process and every transport: the rollout
//! chunk's layout ([`chunk`]), the weights and their codec ([`weights`]), and the fixed-size
//! messages of flow control, heartbeats and counters ([`metrics`]). Nothing here knows a
//! transport: the iceoryx2 services are `crate::ipc`'s, the network framing `crate::net`'s.
//!
//! A rollout chunk is a `#[repr(C)]` [`RolloutHeader`] and a flat `[f32]` payload whose fields
//! follow each other in the order of [`Field`], each step-major (`[steps, envs, width]`), so the
//! learner copies whole fields into its tensors without parsing. [`RolloutLayout`] computes the
//! field offsets from the header's shape; the learner rebuilds it from every header and rejects a
//! chunk whose layout version, stage or length it does not expect. Weights travel as bytes
//! ([`WeightsHeader`] + a bincode-encoded `PolicySnapshot`) with a CRC-32 of the payload.

mod chunk;
mod metrics;
mod weights;

pub use chunk::*;
pub use metrics::*;
pub use weights::*;

/// Layout version of every message defined here; a receiver rejects any other.
pub const LAYOUT_VERSION: u32 = 7;

/// The most actor processes one run may have (publishers on the rollout service).
pub const MAX_ACTORS: usize = 64;

/// Chunks of one actor queued unread at the learner, and also the most the learner holds while
/// assembling a batch; past both the actor waits (backpressure), which bounds its policy lag.
pub const ROLLOUT_BUFFER: usize = 2;

/// Why a message could not be encoded or was rejected.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum WireError {
    /// The sender speaks another layout version.
    #[error("layout version {found} (this build speaks {LAYOUT_VERSION})")]
    LayoutVersion {
        /// The version in the message.
        found: u32,
    },
    /// The chunk's stage code is unknown.
    #[error("unknown stage code {0}")]
    UnknownStage(u32),
    /// The chunk's shape is not what the learner expects.
    #[error("chunk shape {found} does not match the run's {expected}")]
    Shape {
        /// What the chunk says.
        found: String,
        /// What the run expects.
        expected: String,
    },
    /// The payload's length does not fit the header.
    #[error("payload holds {found} values, the header implies {expected}")]
    Length {
        /// Values present.
        found: usize,
        /// Values implied.
        expected: usize,
    },
    /// The weights' checksum does not match their bytes.
    #[error("weights checksum {found:#010x} does not match the header's {expected:#010x}")]
    Checksum {
        /// Checksum of the bytes received.
        found: u32,
        /// Checksum in the header.
        expected: u32,
    },
    /// The bytes do not decode.
    #[error("payload does not decode: {0}")]
    Decode(String),
    /// A network message's size cannot be that of its kind.
    #[error("a {message} message of {found} bytes (expected {expected})")]
    Framing {
        /// Which kind of message.
        message: &'static str,
        /// Bytes received.
        found: usize,
        /// What its size must be.
        expected: String,
    },
    /// A field holds a NaN or infinity where only numbers belong.
    #[error("non-finite values in {0:?}")]
    NonFinite(Field),
    /// A field holds a value it cannot hold (a done flag other than 0 or 1, a negative episode
    /// length, count or variance).
    #[error("values out of range in {0:?}")]
    OutOfRange(Field),
}
