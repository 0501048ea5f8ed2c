//! The weights message: its header, the policy's name in a run, and the snapshot's codec.

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

use nets::snapshot::PolicySnapshot;

use super::{LAYOUT_VERSION, WireError};

/// The user header of a weights message.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, Pod, Zeroable)]
#[repr(C)]
pub struct WeightsHeader {
    /// [`LAYOUT_VERSION`] of the sender.
    pub layout_version: u32,
    /// [`WEIGHTS_FINAL`] when the learner has finished and actors should stop.
    pub flags: u32,
    /// The policy version: the number of updates the learner had done.
    pub policy_version: u64,
    /// Bytes of payload.
    pub len: u64,
    /// CRC-32 (IEEE) of the payload bytes.
    pub checksum: u32,
    /// Which learner process of the run published it: 0 for the first, one more for each
    /// restart. A restarted learner goes back to its checkpoint's version, so a policy is named
    /// by both ([`PolicyId`]).
    pub generation: u32,
}

impl WeightsHeader {
    /// The policy these weights are.
    pub fn policy(&self) -> PolicyId {
        PolicyId { generation: self.generation, version: self.policy_version }
    }
}

/// A policy's name within a run: the learner generation that published it and its version
/// there. A restarted learner goes back to its checkpoint's version under a new generation, so
/// ordered generation first, the names a run publishes only grow.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct PolicyId {
    /// The learner process: 0 for the first, one more for each restart.
    pub generation: u32,
    /// Updates that learner's lineage had done.
    pub version: u64,
}

/// Set in [`WeightsHeader::flags`] by a learner that has finished its run.
pub const WEIGHTS_FINAL: u32 = 1;

/// Encodes a snapshot into a weights payload and the header that goes with it.
pub fn encode_weights(snapshot: &PolicySnapshot, policy: PolicyId, flags: u32) -> (WeightsHeader, Vec<u8>) {
    let bytes = bincode::serde::encode_to_vec(snapshot, bincode::config::standard())
        .expect("a snapshot of vectors always encodes");
    let header = WeightsHeader {
        layout_version: LAYOUT_VERSION,
        flags,
        policy_version: policy.version,
        len: bytes.len() as u64,
        checksum: crc32fast::hash(&bytes),
        generation: policy.generation,
    };
    (header, bytes)
}

/// A weights message's decoding reads at most this many bytes' worth of lengths: room for a
/// policy of 64 million parameters, far beyond the networks of any config here.
const WEIGHTS_DECODE_LIMIT: usize = 256 << 20;

/// Checks and decodes a received weights message.
pub fn decode_weights(header: &WeightsHeader, bytes: &[u8]) -> Result<PolicySnapshot, WireError> {
    if header.layout_version != LAYOUT_VERSION {
        return Err(WireError::LayoutVersion { found: header.layout_version });
    }
    if header.len != bytes.len() as u64 {
        return Err(WireError::Length { found: bytes.len(), expected: header.len as usize });
    }
    let found = crc32fast::hash(bytes);
    if found != header.checksum {
        return Err(WireError::Checksum { found, expected: header.checksum });
    }
    // A length inside the bytes is believed only up to the limit: the checksum guards against
    // corruption, not against a forged message, whose length could otherwise ask for more memory
    // than there is (an abort, not an error).
    let config = bincode::config::standard().with_limit::<WEIGHTS_DECODE_LIMIT>();
    let (snapshot, used): (PolicySnapshot, usize) =
        bincode::serde::decode_from_slice(bytes, config).map_err(|e| WireError::Decode(e.to_string()))?;
    if used != bytes.len() {
        return Err(WireError::Decode(format!("{} trailing bytes", bytes.len() - used)));
    }
    Ok(snapshot)
}
