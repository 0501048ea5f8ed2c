//! The small fixed-size messages: what the learner has taken of each actor's chunks (flow
//! control), heartbeats, and the actors' and the learner's counters.

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

use super::{LAYOUT_VERSION, MAX_ACTORS, RolloutHeader};

/// What the learner has done with each actor's chunks, for the actors' flow control: for actor
/// id i, the process whose chunk it took last and the sequence number after that chunk. A chunk
/// is taken when it goes into a batch or is dropped (stale, orphaned or rejected); one that
/// waits in the learner's hands is not. Published by the learner whenever it changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Pod, Zeroable)]
#[repr(C)]
pub struct ChunksTaken {
    /// [`LAYOUT_VERSION`] of the sender.
    pub layout_version: u32,
    /// The learner generation that took them (chunks sent to an earlier one are lost).
    pub generation: u32,
    /// Per actor id, the pid its last taken chunk came from (0: none yet).
    pub pid: [u32; MAX_ACTORS],
    /// Per actor id, the sequence number after that chunk: how many of that process's chunks
    /// are behind the learner.
    pub next_sequence: [u64; MAX_ACTORS],
}

impl ChunksTaken {
    /// None taken yet, by learner `generation`.
    pub fn new(generation: u32) -> ChunksTaken {
        ChunksTaken { layout_version: LAYOUT_VERSION, generation, pid: [0; MAX_ACTORS], next_sequence: [0; MAX_ACTORS] }
    }

    /// Records that the chunk of `header` was taken; one from an actor id beyond the table (a
    /// malformed header) is not recorded.
    pub fn record(&mut self, header: &RolloutHeader) {
        let Some(i) = usize::try_from(header.actor_id).ok().filter(|&i| i < MAX_ACTORS) else { return };
        let next = header.sequence.saturating_add(1);
        if self.pid[i] == header.pid {
            self.next_sequence[i] = self.next_sequence[i].max(next);
        } else {
            (self.pid[i], self.next_sequence[i]) = (header.pid, next);
        }
    }

    /// How many of actor `actor_id`'s chunks (process `pid`) learner `generation` has taken,
    /// counting from its first: None if this table is another generation's or another
    /// layout's, 0 if it has taken none of that process's.
    pub fn of(&self, actor_id: u32, pid: u32, generation: u32) -> Option<u64> {
        if self.layout_version != LAYOUT_VERSION || self.generation != generation {
            return None;
        }
        let i = usize::try_from(actor_id).ok().filter(|&i| i < MAX_ACTORS)?;
        Some(if self.pid[i] == pid { self.next_sequence[i] } else { 0 })
    }
}

/// Which process sent a heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Role {
    /// The learner.
    Learner = 0,
    /// An actor.
    Actor = 1,
}

/// A sign of life, sent about once a second by every actor and the learner.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, Pod, Zeroable)]
#[repr(C)]
pub struct Heartbeat {
    /// [`Role`] code.
    pub role: u32,
    /// Actor id (0 for the learner).
    pub id: u32,
    /// Process id.
    pub pid: u32,
    /// [`LAYOUT_VERSION`].
    pub layout_version: u32,
    /// Heartbeats this process sent before this one.
    pub beat: u64,
}

/// An actor's cumulative counters, sent about once a second.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize, Pod, Zeroable)]
#[repr(C)]
pub struct ActorMetrics {
    /// The actor.
    pub actor_id: u32,
    /// Environments it runs.
    pub envs: u32,
    /// Its process id (on its own host).
    #[serde(default)]
    pub pid: u32,
    /// Its host: 0 for the learner's machine, k for the k-th remote host that joined the run.
    #[serde(default)]
    pub host: u32,
    /// The policy version it acts with now.
    pub policy_version: u64,
    /// Environment steps taken (over all its environments).
    pub env_steps: u64,
    /// Chunks published.
    pub chunks_sent: u64,
    /// Payload bytes published.
    pub bytes_sent: u64,
    /// Weight updates taken up.
    pub weights_taken: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// The learner generation of the policy it acts with now.
    pub generation: u64,
    /// Weights messages that named a policy not newer than the one held, ignored (0 unless
    /// policy names went backwards).
    pub weights_out_of_order: u64,
    /// Microseconds it waited for its turn (flow control: the learner had not yet taken its
    /// earlier chunks), collecting nothing: where it is held back by the learner or the link.
    #[serde(default)]
    pub waited_for_turn_us: u64,
}

/// The learner's cumulative counters, sent about once a second and after every update.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Serialize, Deserialize, Pod, Zeroable)]
#[repr(C)]
pub struct LearnerMetrics {
    /// The newest policy version published.
    pub policy_version: u64,
    /// Updates done in this process.
    pub updates: u64,
    /// Samples trained on in this process.
    pub samples_trained: u64,
    /// Updates discarded because their loss, gradient or new parameters were not finite.
    pub updates_discarded: u64,
    /// Environment steps of the run, over all actors (what `total_timesteps` counts).
    pub global_step: u64,
    /// Chunks accepted.
    pub chunks_received: u64,
    /// Chunks dropped because their policy was older than the lag bound.
    pub chunks_stale: u64,
    /// Chunks rejected as malformed (layout version, shape, length).
    pub chunks_rejected: u64,
    /// Chunks missing by sequence number (sent but never received).
    pub chunks_missing: u64,
    /// Chunks received after the run's last update, so not trained on.
    pub chunks_unused: u64,
    /// Chunks collected under an earlier learner generation's policy (before a restart, which
    /// went back to the checkpoint), dropped as lost.
    pub chunks_orphaned: u64,
    /// This learner's generation (0 for the first process, one more for each restart).
    pub generation: u64,
    /// Payload bytes received.
    pub bytes_received: u64,
    /// Smallest policy lag of the accepted chunks since the previous metrics message.
    pub lag_min: u64,
    /// Largest such lag.
    pub lag_max: u64,
    /// Sum of such lags.
    pub lag_sum: u64,
    /// Number of such chunks.
    pub lag_count: u64,
    /// Mean return of the episodes in the last update, NaN if none ended (`null` in JSON).
    #[serde(deserialize_with = "nan_for_null")]
    pub mean_return: f64,
    /// Seconds since the learner started.
    pub run_s: f64,
    /// Of those, seconds it spent waiting for chunks to arrive.
    pub wait_s: f64,
}

impl LearnerMetrics {
    /// The share of its time the learner waited for data.
    pub fn wait_fraction(&self) -> f64 {
        if self.run_s > 0.0 { self.wait_s / self.run_s } else { 0.0 }
    }
}

/// Reads JSON's `null` (which serde writes for NaN) back as NaN.
fn nan_for_null<'de, D: serde::Deserializer<'de>>(deserializer: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(deserializer)?.unwrap_or(f64::NAN))
}
