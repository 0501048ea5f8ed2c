//! The runtime's messages as network bytes, framed here and only here: each fixed-size message is
//! its `#[repr(C)]` struct's bytes (the structs have no padding, which `bytemuck` checks when it
//! derives `Pod`), in the byte order of the machines, which must agree (every host of a run is
//! little-endian x86-64 or AArch64 in practice; a receiver on a machine of the other order
//! rejects the layout version, whose bytes would read reversed); a rollout is its header's bytes,
//! then its floats; the join request and answer are bincode.

use bytemuck::Pod;
use serde::{Deserialize, Serialize};

use nets::Stage;

use crate::wire::{RolloutHeader, WeightsHeader, WireError};

/// Bytes of a [`RolloutHeader`] on the network, before the payload's floats.
pub const ROLLOUT_HEADER_BYTES: usize = std::mem::size_of::<RolloutHeader>();

/// A rollout chunk as one network message: the header's bytes, then the payload's.
pub fn encode_rollout(header: &RolloutHeader, payload: &[f32]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(ROLLOUT_HEADER_BYTES + std::mem::size_of_val(payload));
    bytes.extend_from_slice(bytemuck::bytes_of(header));
    bytes.extend_from_slice(bytemuck::cast_slice(payload));
    bytes
}

/// The header and payload of a rollout message, the payload into `payload` (cleared first). The
/// chunk is then checked as any other ([`check_rollout`]); this only refuses bytes that cannot
/// be a header and whole floats.
pub fn decode_rollout(bytes: &[u8], payload: &mut Vec<f32>) -> Result<RolloutHeader, WireError> {
    let body =
        bytes.len().checked_sub(ROLLOUT_HEADER_BYTES).filter(|body| body % 4 == 0).ok_or(WireError::Framing {
            message: "rollout",
            found: bytes.len(),
            expected: format!("{ROLLOUT_HEADER_BYTES} header bytes and whole floats"),
        })?;
    let header: RolloutHeader = bytemuck::pod_read_unaligned(&bytes[..ROLLOUT_HEADER_BYTES]);
    payload.clear();
    payload.reserve(body / 4);
    payload.extend(
        bytes[ROLLOUT_HEADER_BYTES..].chunks_exact(4).map(|b| f32::from_ne_bytes(b.try_into().expect("4 bytes"))),
    );
    Ok(header)
}

/// A weights message on the network: the header's bytes, then the encoded snapshot.
pub fn encode_weights_message(header: &WeightsHeader, bytes: &[u8]) -> Vec<u8> {
    let mut message = Vec::with_capacity(std::mem::size_of::<WeightsHeader>() + bytes.len());
    message.extend_from_slice(bytemuck::bytes_of(header));
    message.extend_from_slice(bytes);
    message
}

/// The header and snapshot bytes of a weights message (checked by [`decode_weights`]).
pub fn decode_weights_message(message: &[u8]) -> Result<(WeightsHeader, &[u8]), WireError> {
    let size = std::mem::size_of::<WeightsHeader>();
    if message.len() < size {
        return Err(WireError::Framing {
            message: "weights",
            found: message.len(),
            expected: format!("at least {size}"),
        });
    }
    Ok((bytemuck::pod_read_unaligned(&message[..size]), &message[size..]))
}

/// A fixed-size message ([`ChunksTaken`], [`Heartbeat`], [`ActorMetrics`], [`LearnerMetrics`])
/// as network bytes.
pub fn encode_message<T: Pod>(message: &T) -> Vec<u8> {
    bytemuck::bytes_of(message).to_vec()
}

/// A fixed-size message from network bytes, which must be exactly its size.
pub fn decode_message<T: Pod>(bytes: &[u8], message: &'static str) -> Result<T, WireError> {
    let size = std::mem::size_of::<T>();
    if bytes.len() != size {
        return Err(WireError::Framing { message, found: bytes.len(), expected: size.to_string() });
    }
    Ok(bytemuck::pod_read_unaligned(bytes))
}

/// A remote host's request to join a run with `actors` actor processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JoinRequest {
    /// [`LAYOUT_VERSION`] of the host's build.
    pub layout_version: u32,
    /// The host's name, unique in the run; a host that joins again under the same name gets
    /// the same actor ids back.
    pub host: String,
    /// Actor processes it will run.
    pub actors: u32,
}

/// What a remote host needs to run actors of a run: everything the learner's machine would
/// give its own actors on their command line, and the files of the student's teacher.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JoinReply {
    /// The run's name.
    pub run: String,
    /// Which policy it trains.
    pub stage: Stage,
    /// The run's training config, as TOML.
    pub config_toml: String,
    /// The host's number in the run (1 for the first remote host).
    pub host_index: u32,
    /// The actor id and environments of each of the host's actors.
    pub actors: Vec<(u32, u32)>,
    /// The teacher checkpoint's files (name, bytes) when the actors mix in a teacher.
    pub teacher_files: Vec<(String, Vec<u8>)>,
}

/// The answer to a [`JoinRequest`]: a place in the run, or why not.
pub type JoinAnswer = Result<JoinReply, String>;

/// A join request as network bytes.
pub fn encode_join_request(request: &JoinRequest) -> Vec<u8> {
    bincode::serde::encode_to_vec(request, bincode::config::standard()).expect("a request of strings always encodes")
}

/// A join request from network bytes.
pub fn decode_join_request(bytes: &[u8]) -> Result<JoinRequest, WireError> {
    decode_bincode(bytes)
}

/// A join answer as network bytes.
pub fn encode_join_answer(answer: &JoinAnswer) -> Vec<u8> {
    bincode::serde::encode_to_vec(answer, bincode::config::standard()).expect("an answer of strings always encodes")
}

/// A join answer from network bytes.
pub fn decode_join_answer(bytes: &[u8]) -> Result<JoinAnswer, WireError> {
    decode_bincode(bytes)
}

/// A join message's decoding reads at most this many bytes' worth of lengths, so a forged length
/// cannot ask for more memory than the largest honest message (a teacher's files) needs.
const JOIN_MESSAGE_LIMIT: usize = 256 << 20;

fn decode_bincode<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, WireError> {
    let config = bincode::config::standard().with_limit::<JOIN_MESSAGE_LIMIT>();
    let (value, used): (T, usize) =
        bincode::serde::decode_from_slice(bytes, config).map_err(|e| WireError::Decode(e.to_string()))?;
    if used != bytes.len() {
        return Err(WireError::Decode(format!("{} trailing bytes", bytes.len() - used)));
    }
    Ok(value)
}
