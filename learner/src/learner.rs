//! The learner: receives rollout chunks from every actor over a [`LearnerLink`], checks and
//! assembles them into batches, runs PPO (or the variant PPO) on each full batch and publishes
//! every new policy. The same component serves the multi-process run ([`learn`]) and the serial
//! runner, which calls [`Learner::step`] after each chunk its actor collects.
//!
//! One step reads as PPO's loop: collect (chunks until a batch is full; GAE is computed per
//! chunk, since each chunk is one actor's stretch of time), epochs x minibatches, publish, log. A
//! chunk is refused when its layout is not the run's or it holds a non-finite number (counted as
//! rejected) and dropped when the policy that collected it is more than
//! `runtime.max_policy_lag` updates old (counted as stale); chunks lost between an actor and the
//! learner show as gaps in the actor's sequence numbers (counted as missing).

use std::collections::HashMap;
use std::ops::ControlFlow;
use std::time::{Duration, Instant};

use burn::tensor::Device;
use link::wire::{
    ChunksTaken, Field, LearnerMetrics, PolicyId, RolloutHeader, RolloutLayout, WEIGHTS_FINAL, check_rollout,
    encode_weights,
};
use link::{ChunkRef, LearnerLink, TransportError, Wake, log_line};
use nets::config::{BehaviorDensity, StudentAlgorithm};
use nets::snapshot::{SnapshotError, snapshot};
use nets::{Stage, TrainConfig};
use rand::SeedableRng;
use rand_pcg::Pcg64;

use crate::gae::gae;
use crate::update::{Batch, EpisodeLog, EpochStats, Learnable, RunState, Schedule, UpdateLog, WeightStats, ppo_update};

/// Why the learner stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// The link failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// Weights could not be serialised.
    #[error(transparent)]
    Snapshot(#[from] SnapshotError),
    /// No chunk was accepted and no update made for `runtime.progress_timeout_s`.
    #[error(
        "the learner made no progress for {seconds:.0} s (runtime.progress_timeout_s): no chunk accepted, no update; meanwhile {rejected} chunks were rejected and {stale} dropped as stale"
    )]
    NoProgress {
        /// How long it waited.
        seconds: f64,
        /// Chunks rejected in that time.
        rejected: u64,
        /// Chunks dropped as stale in that time.
        stale: u64,
    },
}

/// What the learner did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct LearnerSummary {
    /// Counters at the end.
    pub metrics: LearnerMetrics,
    /// Whether the run reached its `total_timesteps` (else it was stopped).
    pub completed: bool,
    /// The chunk counters of `metrics`, per actor id (over all of that id's processes), so a
    /// run's accounting can be checked actor by actor, wherever the actor ran.
    pub by_actor: std::collections::BTreeMap<u32, ActorChunks>,
}

/// What the learner did with one actor's chunks.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ActorChunks {
    /// Put into a batch.
    pub received: u64,
    /// Dropped as stale.
    pub stale: u64,
    /// Rejected as malformed.
    pub rejected: u64,
    /// Received after the last update.
    pub unused: u64,
    /// Collected under an earlier learner generation's policy.
    pub orphaned: u64,
    /// Missing by sequence number.
    pub missing: u64,
}

/// Whether the learner trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// PPO on every batch.
    Train,
    /// Batches are assembled and discarded; the same weights go out under a new version
    /// (`bench scaling`).
    CollectOnly,
}

/// After the last update, the learner reads chunks until none arrives for this long.
const DRAIN_QUIET: Duration = Duration::from_millis(300);

/// How often the learner reports its counters.
pub const REPORT_EVERY: Duration = Duration::from_millis(500);

/// The multi-process learner's loop: trains `state` on chunks from `link` until
/// `ppo.total_timesteps` or a stop request, calling `on_update` after each update (which may stop
/// the run). `device` must have autodiff; `generation` is this learner process's
/// ([`Learner::new`]).
pub fn learn<M: Learnable, L: LearnerLink>(
    config: &TrainConfig,
    state: RunState<M>,
    device: &Device,
    link: &mut L,
    mode: Mode,
    generation: u32,
    mut on_update: impl FnMut(&UpdateLog, &RunState<M>) -> ControlFlow<()>,
) -> Result<(RunState<M>, LearnerSummary), LearnerError> {
    let mut learner = Learner::new(config, state, device, mode, generation, link)?;
    let patience = Duration::from_secs_f64(config.runtime.progress_timeout_s);
    // The counters at the last progress (a chunk accepted or an update made), and when.
    let mut last = (Instant::now(), learner.summary.metrics);
    while !learner.done() {
        let waiting = Instant::now();
        let wake = link.wait(REPORT_EVERY)?;
        learner.summary.metrics.wait_s += waiting.elapsed().as_secs_f64();
        if wake == Wake::Stop {
            break;
        }
        if learner.step(link, &mut on_update)?.is_break() {
            break;
        }
        let (now, before) = (&learner.summary.metrics, &last.1);
        if (now.chunks_received, now.updates) != (before.chunks_received, before.updates) {
            last = (Instant::now(), *now);
        } else if last.0.elapsed() > patience {
            return Err(LearnerError::NoProgress {
                seconds: last.0.elapsed().as_secs_f64(),
                rejected: now.chunks_rejected - before.chunks_rejected,
                stale: now.chunks_stale - before.chunks_stale,
            });
        }
    }
    learner.finish(link)
}

/// The learner component: the run's state, the batch being assembled and the chunks held.
pub struct Learner<M, C> {
    config: TrainConfig,
    /// Always there, but for the moment an update takes it over.
    state: Option<RunState<M>>,
    device: Device,
    mode: Mode,
    expected: RolloutLayout,
    /// Which learner process of the run this is: the first of a run's policy names.
    generation: u32,
    /// A fine-tuning student's policy at the hand-over, which the anchor holds it near: taken at
    /// the hand-over, or by a learner restarted after it from the policy it restarts with.
    anchor: Option<M>,
    /// Whether it keeps the teacher's action distributions for the distillation term.
    distills: bool,
    rng: Pcg64,
    summary: LearnerSummary,
    batch: Batch,
    episodes: EpisodeLog,
    /// The next sequence number expected from each actor process (an actor restarted by the
    /// orchestrator starts again at 0 under a new pid; a restarted learner takes up each actor's
    /// numbering where it finds it, the chunks lost with its predecessor being the orchestrator's
    /// to count).
    next_sequence: HashMap<(u32, u32), u64>,
    /// Checked chunks held in place (zero-copy, at most a few per actor: the transport's borrow
    /// limit, then backpressure, bounds how far actors run ahead).
    staged: Vec<(C, RolloutLayout)>,
    /// What it has taken of each actor's chunks (the actors' flow control), and whether that
    /// changed since it was last published.
    taken: ChunksTaken,
    taken_changed: bool,
    started: Instant,
    last_report: Instant,
}

impl<M: Learnable, C: ChunkRef> Learner<M, C> {
    /// Takes over `state` and publishes its policy as the first version. `generation` is 0 for a
    /// run's first learner process and one more for each restart: chunks collected under an
    /// earlier generation's policies are dropped (`chunks_orphaned`), since the restart went
    /// back to the checkpoint, before the updates those policies came from.
    pub fn new<L: LearnerLink<Chunk = C>>(
        config: &TrainConfig,
        state: RunState<M>,
        device: &Device,
        mode: Mode,
        generation: u32,
        link: &mut L,
    ) -> Result<Learner<M, C>, LearnerError> {
        let pixels = (config.sim.camera.width_px * config.sim.camera.height_px) as usize;
        let mut summary = LearnerSummary::default();
        reset_lag(&mut summary.metrics);
        summary.metrics.global_step = state.global_step;
        summary.metrics.mean_return = f64::NAN;
        summary.metrics.policy_version = state.updates_done as u64;
        summary.metrics.generation = u64::from(generation);
        let learner = Learner {
            config: config.clone(),
            expected: RolloutLayout::new(M::STAGE, config.ppo.num_steps, 1, pixels),
            generation,
            anchor: None,
            distills: M::STAGE == Stage::Student && config.student.distills(),
            rng: Pcg64::seed_from_u64(config.run.seed ^ 0x2545_f491_4f6c_dd1d ^ state.updates_done as u64),
            state: Some(state),
            device: device.clone(),
            mode,
            summary,
            batch: Batch::default(),
            episodes: EpisodeLog::default(),
            next_sequence: HashMap::new(),
            staged: Vec::new(),
            taken: ChunksTaken::new(generation),
            taken_changed: false,
            started: Instant::now(),
            last_report: Instant::now(),
        };
        learner.publish(link, 0)?;
        Ok(learner)
    }

    /// Whether the run's updates are all done.
    pub fn done(&self) -> bool {
        self.state().updates_done >= self.config.num_updates()
    }

    /// The run's state.
    pub fn state(&self) -> &RunState<M> {
        self.state.as_ref().expect("an update gives the state back")
    }

    fn state_mut(&mut self) -> &mut RunState<M> {
        self.state.as_mut().expect("an update gives the state back")
    }

    /// Receives and checks every chunk that arrived, takes the oldest policy's first into the
    /// batch, and each time the batch is full updates, publishes and calls `on_update`, until
    /// the chunks it holds no longer fill the batch: so it never returns holding a chunk while
    /// the batch has room for it (its actor may be waiting for it to be taken, and no other
    /// chunk need come to wake the learner).
    pub fn step<L: LearnerLink<Chunk = C>>(
        &mut self,
        link: &mut L,
        on_update: &mut impl FnMut(&UpdateLog, &RunState<M>) -> ControlFlow<()>,
    ) -> Result<ControlFlow<()>, LearnerError> {
        // Collect.
        while let Some(chunk) = link.receive_chunk()? {
            let header = *chunk.header();
            match check_rollout(&header, chunk.payload(), &self.expected) {
                Ok(layout) => {
                    self.count_sequence(&header);
                    self.staged.push((chunk, layout));
                }
                Err(reason) => {
                    self.summary.metrics.chunks_rejected += 1;
                    self.summary.by_actor.entry(header.actor_id).or_default().rejected += 1;
                    self.record_taken(&header);
                    log_line(format_args!(
                        "learner: rejected a chunk from actor {} (pid {}): {reason}",
                        header.actor_id, header.pid
                    ));
                }
            }
        }
        loop {
            self.take_staged();
            if self.taken_changed {
                link.publish_chunks_taken(&self.taken)?;
                self.taken_changed = false;
            }
            if self.last_report.elapsed() >= REPORT_EVERY {
                self.summary.metrics.run_s = self.started.elapsed().as_secs_f64();
                link.report(&self.summary.metrics)?;
                reset_lag(&mut self.summary.metrics);
                self.last_report = Instant::now();
            }
            if self.batch.samples() < self.config.batch_size() {
                return Ok(ControlFlow::Continue(()));
            }
            let flow = self.update(link, on_update)?;
            if flow.is_break() || self.done() {
                return Ok(flow);
            }
        }
    }

    /// Takes staged chunks into the batch, the oldest policy's first (so no actor is starved and
    /// fewer go stale), whole chunks until it is full; the rest wait for the next update.
    fn take_staged(&mut self) {
        self.staged.sort_by_key(|(c, _)| c.header().policy_version);
        let mut taken = 0;
        let mut staged = std::mem::take(&mut self.staged);
        for (chunk, layout) in &staged {
            if self.batch.samples() >= self.config.batch_size() {
                break;
            }
            taken += 1;
            self.take_chunk(chunk.header(), chunk.payload(), layout);
        }
        // Releasing the chunks hands their memory back to the actors.
        staged.drain(..taken);
        self.staged = staged;
    }

    /// Trains on the full batch (epochs x minibatches), publishes the new version, then logs
    /// through `on_update`.
    fn update<L: LearnerLink<Chunk = C>>(
        &mut self,
        link: &mut L,
        on_update: &mut impl FnMut(&UpdateLog, &RunState<M>) -> ControlFlow<()>,
    ) -> Result<ControlFlow<()>, LearnerError> {
        // Epochs x minibatches.
        let p = &self.config.ppo;
        let update = self.state().updates_done;
        let frac = 1.0 - update as f64 / self.config.num_updates() as f64;
        let learning_rate = if p.anneal_lr { p.learning_rate * frac } else { p.learning_rate };
        let (mut stats, mut discarded) = (EpochStats::default(), None);
        let student = M::STAGE == Stage::Student;
        if student && self.anchor.is_none() && self.config.fine_tuning_at(update) {
            self.anchor = Some(self.state().model.clone());
        }
        if self.mode == Mode::Train {
            let state = self.state.take().expect("an update gives the state back");
            let anchor = self.anchor.as_ref();
            let (state, outcome) =
                ppo_update(&self.config, state, &self.batch, anchor, learning_rate, &mut self.rng, &self.device);
            self.state = Some(state);
            match outcome {
                Ok(epoch_stats) => stats = epoch_stats,
                Err(why) => {
                    log_line(format_args!(
                        "update {} discarded: {why}; the parameters and the optimiser stay as they were",
                        update + 1
                    ));
                    discarded = Some(why);
                }
            }
        }
        // A discarded update still ends with a new version (of the same weights), so that the
        // actors, which wait for versions, go on.
        self.state_mut().updates_done = update + 1;
        let metrics = &mut self.summary.metrics;
        metrics.updates += 1;
        metrics.policy_version = (update + 1) as u64;
        if discarded.is_some() {
            metrics.updates_discarded += 1;
        } else {
            metrics.samples_trained += self.batch.samples() as u64;
        }
        let weights = WeightStats::of(&self.batch.is_weight, self.config.student.is_weight_max);
        self.batch.clear();

        // Publish, then log.
        self.publish(link, if self.done() { WEIGHTS_FINAL } else { 0 })?;
        let mut log = self.episodes.update_log(self.state(), learning_rate, &stats);
        (log.is_weight, log.discarded, log.generation) = (weights, discarded, self.generation);
        log.schedule = student.then(|| Schedule::at(&self.config, update));
        self.summary.metrics.mean_return = log.mean_return.unwrap_or(f64::NAN);
        self.episodes = EpisodeLog::default();
        Ok(on_update(&log, self.state()))
    }

    /// Ends the run: tells the actors (the final flag, also on a stopped run), reads and counts
    /// the chunks they were writing, so every chunk sent is accounted for, and reports.
    pub fn finish<L: LearnerLink<Chunk = C>>(
        mut self,
        link: &mut L,
    ) -> Result<(RunState<M>, LearnerSummary), LearnerError> {
        self.summary.completed = self.done();
        self.publish(link, WEIGHTS_FINAL)?;
        self.summary.metrics.chunks_unused += self.staged.len() as u64;
        for (chunk, _) in &self.staged {
            self.summary.by_actor.entry(chunk.header().actor_id).or_default().unused += 1;
        }
        self.staged.clear();
        let mut last_chunk = Instant::now();
        while last_chunk.elapsed() < DRAIN_QUIET {
            // On a stopped run `wait` returns at once, but chunks are still on their way: from
            // remote actors, which no signal stopped and which stop only at the final flag.
            if link.wait(DRAIN_QUIET.saturating_sub(last_chunk.elapsed()))? == Wake::Stop {
                std::thread::sleep(Duration::from_millis(5));
            }
            while let Some(chunk) = link.receive_chunk()? {
                let header = *chunk.header();
                self.count_sequence(&header);
                self.summary.metrics.chunks_unused += 1;
                self.summary.by_actor.entry(header.actor_id).or_default().unused += 1;
                last_chunk = Instant::now();
            }
        }
        self.summary.metrics.run_s = self.started.elapsed().as_secs_f64();
        link.report(&self.summary.metrics)?;
        let state = self.state.take().expect("an update gives the state back");
        Ok((state, self.summary))
    }

    /// Counts the chunks missing before this one from its actor.
    fn count_sequence(&mut self, header: &RolloutHeader) {
        let first = if self.generation == 0 { 0 } else { header.sequence };
        let next = self.next_sequence.entry((header.actor_id, header.pid)).or_insert(first);
        let missing = header.sequence.saturating_sub(*next);
        *next = header.sequence.saturating_add(1);
        self.summary.metrics.chunks_missing += missing;
        self.summary.by_actor.entry(header.actor_id).or_default().missing += missing;
    }

    /// Adds a checked chunk to the batch, or counts it stale or orphaned: either way the learner
    /// has taken it.
    fn take_chunk(&mut self, header: &RolloutHeader, payload: &[f32], layout: &RolloutLayout) {
        self.record_taken(header);
        let updates_done = self.state().updates_done as u64;
        let metrics = &mut self.summary.metrics;
        let counts = self.summary.by_actor.entry(header.actor_id).or_default();
        if header.generation != self.generation {
            metrics.chunks_orphaned += 1;
            counts.orphaned += 1;
            return;
        }
        let lag = updates_done.saturating_sub(header.policy_version);
        if lag > self.config.runtime.max_policy_lag {
            metrics.chunks_stale += 1;
            counts.stale += 1;
            return;
        }
        counts.received += 1;
        metrics.lag_min = metrics.lag_min.min(lag);
        metrics.lag_max = metrics.lag_max.max(lag);
        metrics.lag_sum += lag;
        metrics.lag_count += 1;
        metrics.chunks_received += 1;
        metrics.bytes_received += std::mem::size_of_val(payload) as u64;
        // A variant PPO's batch has importance weights; each chunk's come from the ε of the
        // update that collected it (the mixture density's).
        let variant = M::STAGE == Stage::Student
            && self.config.algorithm_at(updates_done as usize) == StudentAlgorithm::VariantPpo;
        let eps = variant.then(|| self.config.eps_at(header.policy_version as usize));
        let sample = SampleFields { eps, teacher_actions: self.distills };
        add_chunk(&self.config, layout, payload, header.reward_term_sums, sample, &mut self.batch, &mut self.episodes);
        let normalize = self.config.ppo.normalize_obs;
        let learn_scale = self.config.ppo.scale_rewards && M::STAGE.learns_reward_scale();
        let state = self.state_mut();
        if normalize {
            state.obs_rms.merge(&layout.moments(payload));
        }
        if learn_scale {
            state.return_rms.merge(&layout.return_moments(payload));
        }
        state.global_step += layout.samples() as u64;
        self.summary.metrics.global_step = self.state().global_step;
    }

    /// Notes that the chunk of `header` is out of the learner's hands, for the actors' flow
    /// control.
    fn record_taken(&mut self, header: &RolloutHeader) {
        self.taken.record(header);
        self.taken_changed = true;
    }

    /// Publishes the policy of the state as version `updates_done` of its generation.
    fn publish<L: LearnerLink>(&self, link: &mut L, flags: u32) -> Result<(), LearnerError> {
        let state = self.state();
        let snapshot = snapshot(&state.model.valid(), &state.obs_rms, &state.return_rms)?;
        let policy = PolicyId { generation: self.generation, version: state.updates_done as u64 };
        let (header, bytes) = encode_weights(&snapshot, policy, flags);
        link.publish_weights(&header, &bytes)?;
        Ok(())
    }
}

/// Lag statistics since the previous report.
fn reset_lag(metrics: &mut LearnerMetrics) {
    (metrics.lag_min, metrics.lag_max, metrics.lag_sum, metrics.lag_count) = (u64::MAX, 0, 0, 0);
}

/// What the batch takes of a chunk beyond what every PPO batch takes.
#[derive(Clone, Copy)]
struct SampleFields {
    /// The variant PPO's importance weights, with the ε that the chunk was collected with.
    eps: Option<f64>,
    /// The teacher's action distributions, for the distillation term.
    teacher_actions: bool,
}

/// Appends one chunk's samples to the batch, with its advantages and returns (and what `sample`
/// asks for), and its finished episodes and reward terms to the log.
fn add_chunk(
    config: &TrainConfig,
    layout: &RolloutLayout,
    payload: &[f32],
    term_sums: [f64; 4],
    sample: SampleFields,
    batch: &mut Batch,
    episodes: &mut EpisodeLog,
) {
    let p = &config.ppo;
    let field = |f| layout.field(payload, f);
    let dones: Vec<u8> = field(Field::Dones).iter().map(|&d| u8::from(d != 0.0)).collect();
    let values = field(Field::Values);
    let (advantages, returns) =
        gae(field(Field::Rewards), values, &dones, field(Field::NextValues), p.gamma as f32, p.gae_lambda as f32);
    batch.state.extend_from_slice(field(Field::TeacherObs));
    batch.depth.extend_from_slice(field(Field::Depth));
    batch.proprio.extend_from_slice(field(Field::Proprio));
    batch.actions.extend_from_slice(field(Field::Actions));
    batch.logp_behavior.extend_from_slice(field(Field::LogpBehavior));
    // The trained network's own values at collection: the student's where the advantages use the
    // teacher's.
    let own_values = if layout.stage == Stage::Student { field(Field::ValuesStudent) } else { values };
    batch.values_old.extend_from_slice(own_values);
    batch.advantages.extend_from_slice(&advantages);
    batch.returns.extend_from_slice(&returns);
    if sample.teacher_actions {
        batch.teacher_means.extend_from_slice(field(Field::TeacherMeans));
        batch.teacher_log_std.extend_from_slice(field(Field::TeacherLogStd));
    }
    if let Some(eps) = sample.eps {
        let pairs = field(Field::LogpBehavior).iter().zip(field(Field::LogpTeacher));
        batch.is_weight.extend(pairs.map(|(&lb, &lt)| is_weight(config, eps, lb, lt)));
    }
    for (&r, &l) in field(Field::EpisodeReturns).iter().zip(field(Field::EpisodeLengths)) {
        if !r.is_nan() {
            episodes.record_finished(f64::from(r), f64::from(l));
        }
    }
    episodes.add_term_sums(term_sums, layout.samples());
}

/// The clipped importance weight of one sample (Eq. 6; the weight is held constant): π_θk / π_ξ,
/// or π_θk over the true behaviour density with [`BehaviorDensity::Mixture`].
pub fn is_weight(config: &TrainConfig, eps: f64, logp_behavior: f32, logp_teacher: f32) -> f32 {
    let s = &config.student;
    let w = match s.behavior_density {
        BehaviorDensity::Teacher => ((logp_behavior - logp_teacher) as f64).exp(),
        // π_θk / (ε π_ξ + (1 - ε) π_θk) = 1 / (ε exp(log π_ξ - log π_θk) + 1 - ε): from the
        // difference of the log-densities, so densities too small for an f64 (log below about
        // -745) still give the weight instead of 0 / 0.
        BehaviorDensity::Mixture => 1.0 / (eps * ((logp_teacher - logp_behavior) as f64).exp() + (1.0 - eps)),
    };
    w.min(s.is_weight_max) as f32
}
