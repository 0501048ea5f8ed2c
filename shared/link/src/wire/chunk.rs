//! The rollout chunk: its header, its fields and their layout, and the learner's check of a
//! chunk received.

use std::ops::Range;

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

use nets::Stage;
use nets::normalize::RunningMeanStd;
use sim::ACTION_LEN;
use sim::obs::{PROPRIO_LEN, TEACHER_LEN};

use super::{LAYOUT_VERSION, PolicyId, WireError};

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
