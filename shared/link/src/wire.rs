//! Wire types and service definitions of the multi-process runtime, defined once for every process.
//!
//! A rollout chunk is one iceoryx2 sample: a `#[repr(C)]` [`RolloutHeader`] and a flat `[f32]`
//! payload whose fields follow each other in the order of [`Field`], each step-major
//! (`[steps, envs, width]`), so the learner copies whole fields into its tensors without parsing.
//! [`RolloutLayout`] computes the field offsets from the header's shape; the learner rebuilds it
//! from every header and rejects a chunk whose layout version, stage or length it does not expect.
//!
//! Weights travel as bytes ([`WeightsHeader`] + a bincode-encoded [`PolicySnapshot`]) with a
//! CRC-32 of the payload; heartbeats and metrics are small fixed-size messages.
//!
//! Every service is built by one function of [`services`], used by every process, because
//! iceoryx2 treats the builder's settings as requirements when a second process opens a service.
//!
//! Over the network ([`crate::net`]) the same messages travel as bytes, framed here and only here
//! ([`encode_rollout`], [`decode_rollout`], [`encode_weights_message`], [`decode_weights_message`],
//! [`encode_message`], [`decode_message`], and the join request and reply): each fixed-size
//! message is its `#[repr(C)]` struct's bytes (the structs have no padding, which `bytemuck`
//! checks when it derives `Pod`), in the byte order of the machines, which must agree (every
//! host of a run is little-endian x86-64 or AArch64 in practice; a receiver on a machine of the
//! other order rejects the layout version, whose bytes would read reversed).

use std::ops::Range;

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

use nets::Stage;
use nets::normalize::RunningMeanStd;
use nets::snapshot::PolicySnapshot;
use sim::ACTION_LEN;
use sim::obs::{PROPRIO_LEN, TEACHER_LEN};

/// Layout version of every message defined here; a receiver rejects any other.
pub const LAYOUT_VERSION: u32 = 7;

/// The most actor processes one run may have (publishers on the rollout service).
pub const MAX_ACTORS: usize = 64;

/// Chunks of one actor queued unread at the learner, and also the most the learner holds while
/// assembling a batch; past both the actor waits (backpressure), which bounds its policy lag.
pub const ROLLOUT_BUFFER: usize = 2;

/// The wire code of a stage, in [`RolloutHeader::stage`].
pub fn stage_code(stage: Stage) -> u32 {
    match stage {
        Stage::Teacher => 0,
        Stage::Student => 1,
    }
}

/// The stage with this wire code, if any.
pub fn stage_of_code(code: u32) -> Option<Stage> {
    match code {
        0 => Some(Stage::Teacher),
        1 => Some(Stage::Student),
        _ => None,
    }
}

/// The user header of a rollout chunk.
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[repr(C)]
pub struct RolloutHeader {
    /// [`LAYOUT_VERSION`] of the sender.
    pub layout_version: u32,
    /// Which actor sent the chunk (0-based).
    pub actor_id: u32,
    /// The oldest policy version that chose an action in this chunk.
    pub policy_version: u64,
    /// The newest policy version that chose an action in this chunk (weights are taken up
    /// between steps, so a chunk may span two versions).
    pub newest_policy_version: u64,
    /// Chunks this actor sent before this one, since it started.
    pub sequence: u64,
    /// Control steps in the chunk.
    pub steps: u32,
    /// Environments of the actor.
    pub envs: u32,
    /// Depth pixels per image (0 for the teacher stage).
    pub pixels: u32,
    /// The stage's code ([`stage_code`]).
    pub stage: u32,
    /// Per-step sums of the reward terms over the chunk: visibility, safe distance, occlusion, collision.
    pub reward_term_sums: [f64; 4],
    /// Process id of the actor, so logs can name it.
    pub pid: u32,
    /// The learner generation of the oldest policy that acted ([`WeightsHeader::generation`]).
    pub generation: u32,
}

impl RolloutHeader {
    /// The oldest policy that acted in the chunk.
    pub fn policy(&self) -> PolicyId {
        PolicyId { generation: self.generation, version: self.policy_version }
    }
}

/// The fields of a rollout payload, in payload order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Field {
    /// Teacher observations, `[steps, envs, TEACHER_LEN]`, normalised as the teacher normalises
    /// them: what the teacher trains on, and what a student's state critic reads (zero in
    /// student chunks whose actors mix in no teacher).
    TeacherObs,
    /// Depth images, `[steps, envs, pixels]` (student stage).
    Depth,
    /// Normalised proprioception, `[steps, envs, PROPRIO_LEN]` (student stage).
    Proprio,
    /// Executed actions, `[steps, envs, ACTION_LEN]`.
    Actions,
    /// Log-probability of the action under the learner's policy that acted (π_θk).
    LogpBehavior,
    /// Log-probability of the action under the teacher (π_ξ; student stage).
    LogpTeacher,
    /// The teacher's mean action at the state, `[steps, envs, ACTION_LEN]` (student stage; zero
    /// where the actors do not mix in a teacher), for the distillation term.
    TeacherMeans,
    /// The teacher's log standard deviation there, `[steps, envs, ACTION_LEN]` (as `TeacherMeans`).
    TeacherLogStd,
    /// The value the advantages are computed from: the teacher's V_ξ in the variant PPO, else the policy's.
    Values,
    /// The trained policy's own value estimate (student stage; used for value clipping).
    ValuesStudent,
    /// Training rewards: scaled if the config says so, plus γ V(final obs) on truncation.
    Rewards,
    /// 1 where the episode ended at this step (terminated or truncated), else 0.
    Dones,
    /// The unscaled return of the episode that ended at this step, NaN where none ended.
    EpisodeReturns,
    /// The length in steps of the episode that ended at this step, NaN where none ended.
    EpisodeLengths,
    /// The value of the observation after the last step, `[envs]`, for GAE's bootstrap.
    NextValues,
    /// Moments of the raw normalised features seen in the chunk: `[count, mean[d], var[d]]`.
    ObsMoments,
    /// Moments of the discounted (unscaled) returns seen in the chunk: `[count, mean, var]`.
    ReturnMoments,
}

impl Field {
    /// Every field, in payload order.
    pub const ALL: [Field; 17] = [
        Field::TeacherObs,
        Field::Depth,
        Field::Proprio,
        Field::Actions,
        Field::LogpBehavior,
        Field::LogpTeacher,
        Field::TeacherMeans,
        Field::TeacherLogStd,
        Field::Values,
        Field::ValuesStudent,
        Field::Rewards,
        Field::Dones,
        Field::EpisodeReturns,
        Field::EpisodeLengths,
        Field::NextValues,
        Field::ObsMoments,
        Field::ReturnMoments,
    ];
}

/// Where each field of a chunk lies in its payload, for one stage and shape.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RolloutLayout {
    /// The stage.
    pub stage: Stage,
    /// Steps per chunk.
    pub steps: usize,
    /// Environments per actor.
    pub envs: usize,
    /// Depth pixels per image (0 for the teacher).
    pub pixels: usize,
    ranges: [Range<usize>; Field::ALL.len()],
}

impl RolloutLayout {
    /// The layout for a stage and shape.
    pub fn new(stage: Stage, steps: usize, envs: usize, pixels: usize) -> RolloutLayout {
        let pixels = if stage == Stage::Teacher { 0 } else { pixels };
        let student = stage == Stage::Student;
        let samples = steps * envs;
        let mut start = 0;
        let ranges = Field::ALL.map(|field| {
            let len = match field {
                Field::TeacherObs => samples * TEACHER_LEN,
                Field::Depth if student => samples * pixels,
                Field::Proprio if student => samples * PROPRIO_LEN,
                Field::Actions => samples * ACTION_LEN,
                Field::TeacherMeans | Field::TeacherLogStd if student => samples * ACTION_LEN,
                Field::LogpTeacher | Field::ValuesStudent if student => samples,
                Field::LogpBehavior
                | Field::Values
                | Field::Rewards
                | Field::Dones
                | Field::EpisodeReturns
                | Field::EpisodeLengths => samples,
                Field::NextValues => envs,
                Field::ObsMoments => 1 + 2 * stage.normalised_features(),
                Field::ReturnMoments => 3,
                _ => 0,
            };
            start += len;
            start - len..start
        });
        RolloutLayout { stage, steps, envs, pixels, ranges }
    }

    /// The observation moments a payload carries ([`Field::ObsMoments`]).
    pub fn moments(&self, payload: &[f32]) -> RunningMeanStd {
        decode_moments(self.field(payload, Field::ObsMoments))
    }

    /// The return moments a payload carries ([`Field::ReturnMoments`]).
    pub fn return_moments(&self, payload: &[f32]) -> RunningMeanStd {
        decode_moments(self.field(payload, Field::ReturnMoments))
    }

    /// Floats in the whole payload.
    pub fn len(&self) -> usize {
        self.ranges[Field::ALL.len() - 1].end
    }

    /// Whether the payload is empty (never, for a real shape).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Samples (steps x envs) in a chunk.
    pub fn samples(&self) -> usize {
        self.steps * self.envs
    }

    /// Where `field` lies in the payload.
    pub fn range(&self, field: Field) -> Range<usize> {
        self.ranges[Field::ALL.iter().position(|&f| f == field).expect("every field is listed")].clone()
    }

    /// `field` of a received payload.
    pub fn field<'a>(&self, payload: &'a [f32], field: Field) -> &'a [f32] {
        &payload[self.range(field)]
    }

    /// Every field of a payload being written, as disjoint mutable slices.
    pub fn fields_mut<'a>(&self, payload: &'a mut [f32]) -> ChunkFields<'a> {
        let mut rest = payload;
        let mut take = |field: Field| {
            let (head, tail) = std::mem::take(&mut rest).split_at_mut(self.range(field).len());
            rest = tail;
            head
        };
        ChunkFields {
            teacher_obs: take(Field::TeacherObs),
            depth: take(Field::Depth),
            proprio: take(Field::Proprio),
            actions: take(Field::Actions),
            logp_behavior: take(Field::LogpBehavior),
            logp_teacher: take(Field::LogpTeacher),
            teacher_means: take(Field::TeacherMeans),
            teacher_log_std: take(Field::TeacherLogStd),
            values: take(Field::Values),
            values_student: take(Field::ValuesStudent),
            rewards: take(Field::Rewards),
            dones: take(Field::Dones),
            episode_returns: take(Field::EpisodeReturns),
            episode_lengths: take(Field::EpisodeLengths),
            next_values: take(Field::NextValues),
            obs_moments: take(Field::ObsMoments),
            return_moments: take(Field::ReturnMoments),
        }
    }
}

/// Mutable views of every field of one chunk (see [`Field`] for each one's meaning).
#[allow(missing_docs)]
pub struct ChunkFields<'a> {
    pub teacher_obs: &'a mut [f32],
    pub depth: &'a mut [f32],
    pub proprio: &'a mut [f32],
    pub actions: &'a mut [f32],
    pub logp_behavior: &'a mut [f32],
    pub logp_teacher: &'a mut [f32],
    pub teacher_means: &'a mut [f32],
    pub teacher_log_std: &'a mut [f32],
    pub values: &'a mut [f32],
    pub values_student: &'a mut [f32],
    pub rewards: &'a mut [f32],
    pub dones: &'a mut [f32],
    pub episode_returns: &'a mut [f32],
    pub episode_lengths: &'a mut [f32],
    pub next_values: &'a mut [f32],
    pub obs_moments: &'a mut [f32],
    pub return_moments: &'a mut [f32],
}

impl ChunkFields<'_> {
    /// Writes the moments of the raw normalised features and of the returns seen in the chunk
    /// into [`Field::ObsMoments`] and [`Field::ReturnMoments`], read back by
    /// [`RolloutLayout::moments`] and [`RolloutLayout::return_moments`].
    pub fn write_moments(&mut self, obs: &RunningMeanStd, returns: &RunningMeanStd) {
        encode_moments(obs, self.obs_moments);
        encode_moments(returns, self.return_moments);
    }
}

/// Moments as floats: `[count, mean[d], var[d]]`.
fn encode_moments(moments: &RunningMeanStd, out: &mut [f32]) {
    let d = moments.features();
    out[0] = moments.count as f32;
    for j in 0..d {
        out[1 + j] = moments.mean[j] as f32;
        out[1 + d + j] = moments.var[j] as f32;
    }
}

/// The moments [`encode_moments`] wrote.
fn decode_moments(floats: &[f32]) -> RunningMeanStd {
    let d = (floats.len() - 1) / 2;
    RunningMeanStd {
        count: f64::from(floats[0]),
        mean: floats[1..1 + d].iter().map(|&x| f64::from(x)).collect(),
        var: floats[1 + d..1 + 2 * d].iter().map(|&x| f64::from(x)).collect(),
    }
}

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

/// Checks a received rollout chunk against the layout the learner expects: layout version,
/// stage, shape, length, and finite values in every field where only numbers belong (the episode
/// fields use NaN for "no episode ended here"). Returns the chunk's layout (actors may differ in
/// their number of environments; everything else must agree).
pub fn check_rollout(
    header: &RolloutHeader,
    payload: &[f32],
    expected: &RolloutLayout,
) -> Result<RolloutLayout, WireError> {
    if header.layout_version != LAYOUT_VERSION {
        return Err(WireError::LayoutVersion { found: header.layout_version });
    }
    let stage = stage_of_code(header.stage).ok_or(WireError::UnknownStage(header.stage))?;
    let pixels = if stage == Stage::Teacher { 0 } else { header.pixels as usize };
    let shape = |stage: Stage, steps: usize, envs: usize, pixels: usize| {
        format!("{stage:?} {steps} steps x {envs} envs x {pixels} px")
    };
    let (steps, envs) = (header.steps as usize, header.envs as usize);
    if stage != expected.stage || steps != expected.steps || pixels != expected.pixels {
        return Err(WireError::Shape {
            found: shape(stage, steps, envs, pixels),
            expected: shape(expected.stage, expected.steps, expected.envs, expected.pixels),
        });
    }
    // Every sample takes more than one float, so more samples than floats cannot be right (and
    // the layout of an absurd header is not computed, whose sizes would overflow).
    if steps.checked_mul(envs).is_none_or(|samples| samples > payload.len()) {
        return Err(WireError::Length { found: payload.len(), expected: steps.saturating_mul(envs) });
    }
    let layout = RolloutLayout::new(stage, steps, envs, pixels);
    if payload.len() != layout.len() {
        return Err(WireError::Length { found: payload.len(), expected: layout.len() });
    }
    let numbers_only = Field::ALL.into_iter().filter(|f| !matches!(f, Field::EpisodeReturns | Field::EpisodeLengths));
    if let Some(field) = numbers_only.into_iter().find(|&f| !layout.field(payload, f).iter().all(|x| x.is_finite())) {
        return Err(WireError::NonFinite(field));
    }
    let field = |f| layout.field(payload, f);
    let moments_in_range = |floats: &[f32]| {
        let d = (floats.len() - 1) / 2;
        floats[0] >= 0.0 && floats[1 + d..].iter().all(|&var| var >= 0.0)
    };
    let checks: [(Field, bool); 5] = [
        (Field::Dones, field(Field::Dones).iter().all(|&d| d == 0.0 || d == 1.0)),
        (Field::EpisodeReturns, field(Field::EpisodeReturns).iter().all(|&r| r.is_nan() || r.is_finite())),
        (Field::EpisodeLengths, field(Field::EpisodeLengths).iter().all(|&l| l.is_nan() || l >= 0.0)),
        (Field::ObsMoments, moments_in_range(field(Field::ObsMoments))),
        (Field::ReturnMoments, moments_in_range(field(Field::ReturnMoments))),
    ];
    if let Some((field, _)) = checks.into_iter().find(|(_, in_range)| !in_range) {
        return Err(WireError::OutOfRange(field));
    }
    Ok(layout)
}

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

/// Names and builders of the run's services: the only place their settings are written.
pub mod services {
    use iceoryx2::node::Node;
    use iceoryx2::prelude::*;
    use iceoryx2::service::port_factory::{event, publish_subscribe};

    use super::{
        ActorMetrics, ChunksTaken, Heartbeat, LearnerMetrics, MAX_ACTORS, ROLLOUT_BUFFER, RolloutHeader, WeightsHeader,
    };

    /// Every process of a run, and a spare for benchmarks and the orchestrator's probes.
    const MAX_NODES: usize = MAX_ACTORS + 4;

    /// The rollout chunks, actors to learner.
    pub const ROLLOUTS: &str = "quadtrack/rollouts";
    /// Rung by an actor after it publishes a chunk, so the learner can sleep on a WaitSet.
    pub const ROLLOUTS_READY: &str = "quadtrack/rollouts-ready";
    /// The policy weights, learner to actors.
    pub const WEIGHTS: &str = "quadtrack/weights";
    /// What the learner has taken of each actor's chunks, learner to actors.
    pub const CHUNKS_TAKEN: &str = "quadtrack/chunks-taken";
    /// Heartbeats of every process.
    pub const HEARTBEAT: &str = "quadtrack/heartbeat";
    /// Actors' counters.
    pub const ACTOR_METRICS: &str = "quadtrack/metrics/actor";
    /// The learner's counters.
    pub const LEARNER_METRICS: &str = "quadtrack/metrics/learner";

    /// A failure to create or open a service, with the service's name.
    #[derive(Debug, thiserror::Error)]
    #[error("service {service}: {reason}")]
    pub struct ServiceError {
        /// The service.
        pub service: &'static str,
        /// What iceoryx2 said.
        pub reason: String,
    }

    fn name(service: &'static str) -> Result<ServiceName, ServiceError> {
        service.try_into().map_err(|e| ServiceError { service, reason: format!("{e:?}") })
    }

    fn failed(service: &'static str) -> impl Fn(&dyn std::fmt::Debug) -> ServiceError {
        move |e| ServiceError { service, reason: format!("{e:?}") }
    }

    /// The rollout service: up to [`MAX_ACTORS`] publishers, a learner (and a spare) subscribing,
    /// [`ROLLOUT_BUFFER`] chunks queued per actor, no history (a chunk is consumed once).
    pub fn rollouts(
        node: &Node<ipc::Service>,
    ) -> Result<publish_subscribe::PortFactory<ipc::Service, [f32], RolloutHeader>, ServiceError> {
        node.service_builder(&name(ROLLOUTS)?)
            .publish_subscribe::<[f32]>()
            .user_header::<RolloutHeader>()
            .max_publishers(MAX_ACTORS)
            .max_subscribers(2)
            .max_nodes(MAX_NODES)
            .subscriber_max_buffer_size(ROLLOUT_BUFFER)
            .subscriber_max_borrowed_samples(ROLLOUT_BUFFER)
            .history_size(0)
            .enable_safe_overflow(false)
            .open_or_create()
            .map_err(|e| failed(ROLLOUTS)(&e))
    }

    /// The event the learner waits on for new chunks.
    pub fn rollouts_ready(node: &Node<ipc::Service>) -> Result<event::PortFactory<ipc::Service>, ServiceError> {
        node.service_builder(&name(ROLLOUTS_READY)?)
            .event()
            .max_notifiers(MAX_ACTORS)
            .max_listeners(2)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| failed(ROLLOUTS_READY)(&e))
    }

    /// The weights service: one learner publishing, history 1 so a late joiner gets the newest,
    /// and a buffer of 1 that overflows safely so an actor only ever sees the newest weights.
    pub fn weights(
        node: &Node<ipc::Service>,
    ) -> Result<publish_subscribe::PortFactory<ipc::Service, [u8], WeightsHeader>, ServiceError> {
        node.service_builder(&name(WEIGHTS)?)
            .publish_subscribe::<[u8]>()
            .user_header::<WeightsHeader>()
            .max_publishers(2)
            .max_subscribers(MAX_NODES)
            .max_nodes(MAX_NODES)
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .subscriber_max_borrowed_samples(1)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| failed(WEIGHTS)(&e))
    }

    /// What the learner has taken: one learner publishing, history 1 and a buffer of 1 that
    /// overflows safely, so an actor only ever sees the newest table.
    pub fn chunks_taken(
        node: &Node<ipc::Service>,
    ) -> Result<publish_subscribe::PortFactory<ipc::Service, ChunksTaken, ()>, ServiceError> {
        node.service_builder(&name(CHUNKS_TAKEN)?)
            .publish_subscribe::<ChunksTaken>()
            .max_publishers(2)
            .max_subscribers(MAX_NODES)
            .max_nodes(MAX_NODES)
            .history_size(1)
            .subscriber_max_buffer_size(1)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| failed(CHUNKS_TAKEN)(&e))
    }

    /// Heartbeats: every process publishes, the orchestrator subscribes.
    pub fn heartbeat(
        node: &Node<ipc::Service>,
    ) -> Result<publish_subscribe::PortFactory<ipc::Service, Heartbeat, ()>, ServiceError> {
        node.service_builder(&name(HEARTBEAT)?)
            .publish_subscribe::<Heartbeat>()
            .max_publishers(MAX_NODES)
            .max_subscribers(4)
            .max_nodes(MAX_NODES)
            .subscriber_max_buffer_size(16)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| failed(HEARTBEAT)(&e))
    }

    /// Actors' metrics: newest first, old ones overwritten.
    pub fn actor_metrics(
        node: &Node<ipc::Service>,
    ) -> Result<publish_subscribe::PortFactory<ipc::Service, ActorMetrics, ()>, ServiceError> {
        node.service_builder(&name(ACTOR_METRICS)?)
            .publish_subscribe::<ActorMetrics>()
            .max_publishers(MAX_ACTORS)
            .max_subscribers(4)
            .max_nodes(MAX_NODES)
            .subscriber_max_buffer_size(16)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| failed(ACTOR_METRICS)(&e))
    }

    /// The learner's metrics, with history 1 so the orchestrator sees the latest on joining.
    pub fn learner_metrics(
        node: &Node<ipc::Service>,
    ) -> Result<publish_subscribe::PortFactory<ipc::Service, LearnerMetrics, ()>, ServiceError> {
        node.service_builder(&name(LEARNER_METRICS)?)
            .publish_subscribe::<LearnerMetrics>()
            .max_publishers(2)
            .max_subscribers(4)
            .max_nodes(MAX_NODES)
            .subscriber_max_buffer_size(16)
            .history_size(1)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| failed(LEARNER_METRICS)(&e))
    }
}
