//! The actor: runs `envs` simulated tracking episodes at once, chooses actions by batched
//! inference of the learner's newest policy, and writes each chunk of `num_steps` steps straight
//! into a chunk loaned from its link (shared memory over iceoryx2): observations, actions,
//! log-probabilities, values, rewards, episode ends. New weights are taken up between steps.
//!
//! One rollout loop, [`Actor::collect_chunk`], serves both stages and every runner: the
//! multi-process run ([`act`], with flow control) and the serial runner, which alternates it with
//! the learner in one process. What differs between stages is the network ([`ActorCritic`]: the
//! teacher's MLP reads the state, the student's CNN the depth image and proprioception) and the
//! [`Behavior`]: plain PPO ([`OnPolicy`]) or the variant PPO's ε-mixing with a frozen teacher
//! ([`TeacherMixing`]).
//!
//! Per step the actor does what PPO's rollout does for its share of the environments: it
//! normalises observations and scales rewards with the learner's statistics updated by what it
//! sees itself (the reward scale only where the stage learns one), and adds γ V(final
//! observation) to the rewards of truncated episodes. It sends the moments of the raw
//! observations and of the returns, so the learner's statistics cover every actor.

mod behavior;
pub mod eval;
mod flow;

use std::time::{Duration, Instant};

use burn::tensor::Device;
use link::wire::{
    ActorMetrics, ChunkFields, LAYOUT_VERSION, PolicyId, RolloutHeader, RolloutLayout, WEIGHTS_FINAL, stage_code,
};
use link::{ActorLink, ChunkMut, TransportError, log_line};
use nets::normalize::{RewardScaler, RunningMeanStd};
use nets::policy::{ActorCritic, ObsRows, sample};
use nets::snapshot::{Applied, SnapshotError, apply};
use nets::{Stage, TrainConfig};
use rand::SeedableRng;
use rand_pcg::Pcg64;
use sim::obs::{PROPRIO_LEN, TEACHER_LEN};
use sim::{ACTION_LEN, ObsBuffers, OwnedBuffers, RewardTerms, StepBuffers, VecEnv};

pub use behavior::{Behavior, Choice, OnPolicy, TeacherMixing};

use flow::Flow;

/// Why an actor stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// The simulator config is invalid.
    #[error(transparent)]
    Config(#[from] sim::ConfigError),
    /// The network config is invalid.
    #[error(transparent)]
    Net(#[from] nets::model::NetConfigError),
    /// The link failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// A simulator buffer did not fit (a bug, reported rather than panicking).
    #[error(transparent)]
    Buffer(#[from] sim::BufferError),
    /// A behaviour that reads the state was given to a teacher-stage actor (only the student
    /// mixes in a teacher).
    #[error("actor {0}: only the student stage mixes in a teacher")]
    StateReadingTeacher(u32),
    /// A chunk was to be collected before any weights arrived.
    #[error("actor {0} has no policy yet: no weights arrived")]
    NoPolicy(u32),
}

/// What an actor did, for its last log line and summary file.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct ActorSummary {
    /// Counters at the end.
    pub metrics: ActorMetrics,
    /// Weight messages that were rejected (bad checksum, wrong shape).
    pub weights_rejected: u64,
    /// Whether the learner said it had finished.
    pub learner_finished: bool,
}

/// The seed of actor `id`'s environments and sampling: distinct per actor, fixed by the run seed.
pub fn actor_seed(run_seed: u64, id: u32) -> u64 {
    run_seed ^ (u64::from(id) + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15)
}

/// How often an actor reports its counters and a heartbeat.
const REPORT_EVERY: Duration = Duration::from_millis(500);

/// The policy an actor acts with, and what it knows of its version.
struct Policy<P> {
    model: P,
    log_std: Vec<f32>,
    obs_rms: RunningMeanStd,
    return_rms: RunningMeanStd,
    id: PolicyId,
}

/// The actor process's loop over any link: waits for the learner's first weights, then collects
/// and sends chunks, each when flow control allows, until the learner finishes or a stop is
/// requested.
pub fn act<P: ActorCritic>(
    config: &TrainConfig,
    id: u32,
    envs: usize,
    behavior: Box<dyn Behavior>,
    link: &mut impl ActorLink,
) -> Result<ActorSummary, ActorError> {
    let mut actor = Actor::<P>::new(config, id, envs, behavior)?;
    // Nothing is collected before the learner's first weights: every chunk has a known version.
    while actor.policy.is_none() {
        actor.take_up_weights(link)?;
        actor.report_if_due(link)?;
        if link.stop_requested() || actor.learner_finished() {
            return actor.finish(link);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let mut flow = Flow::new(config, actor.policy());
    while flow.wait_for_turn(&mut actor, link)? {
        if !actor.collect_chunk(link)? {
            break;
        }
    }
    actor.finish(link)
}

/// One actor: its environments, its acting policy and its behaviour, and what it has done.
pub struct Actor<P: ActorCritic> {
    id: u32,
    n: usize,
    config: TrainConfig,
    layout: RolloutLayout,
    envs: VecEnv,
    /// The raw observations of the current step, and the step's outputs.
    buffers: OwnedBuffers,
    rng: Pcg64,
    device: Device,
    template: P,
    policy: Option<Policy<P>>,
    behavior: Box<dyn Behavior>,
    book: Bookkeeping,
    actions: Vec<f32>,
    logp: Vec<f32>,
    summary: ActorSummary,
    last_report: Instant,
}

impl<P: ActorCritic> Actor<P> {
    /// Actor `id` with `envs` environments; it acts once the first weights are taken up.
    pub fn new(config: &TrainConfig, id: u32, n: usize, behavior: Box<dyn Behavior>) -> Result<Actor<P>, ActorError> {
        let sim = config.sim_model()?;
        let layout = RolloutLayout::new(P::STAGE, config.ppo.num_steps, n, sim.camera.pixels());
        let seed = actor_seed(config.run.seed, id);
        let envs = VecEnv::new(sim, n, seed);
        let student = P::STAGE == Stage::Student;
        // A teacher-stage chunk holds the state itself, normalised in place: no raw copy is kept.
        if !student && behavior.reads_state() {
            return Err(ActorError::StateReadingTeacher(id));
        }
        let mut buffers = OwnedBuffers::new(&envs, !student || behavior.reads_state(), student);
        envs.observe(obs_buffers(&mut buffers))?;
        let device = Device::flex();
        // Only the architecture matters (weights arrive before the first step), but drawing its
        // weights must not disturb another network's seeded initialisation in this process.
        let template = nets::model::seeded_init(&device, seed, || P::init(config, &device))?;
        let mut summary = ActorSummary::default();
        summary.metrics.actor_id = id;
        summary.metrics.envs = n as u32;
        summary.metrics.pid = std::process::id();
        Ok(Actor {
            id,
            n,
            config: config.clone(),
            layout,
            envs,
            buffers,
            rng: Pcg64::seed_from_u64(seed ^ 0x5851_f42d_4c95_7f2d),
            device,
            template,
            policy: None,
            behavior,
            book: Bookkeeping::new(n, config.ppo.gamma),
            actions: vec![0.0; n * ACTION_LEN],
            logp: vec![0.0; n],
            summary,
            last_report: Instant::now(),
        })
    }

    /// Its id in the run.
    pub fn id(&self) -> u32 {
        self.id
    }

    /// The version of the policy it acts with (0 before any).
    pub fn version(&self) -> u64 {
        self.policy().version
    }

    /// The policy it acts with (generation 0, version 0 before any).
    pub fn policy(&self) -> PolicyId {
        self.policy.as_ref().map_or_else(PolicyId::default, |p| p.id)
    }

    /// Whether the learner has said it finished.
    pub fn learner_finished(&self) -> bool {
        self.summary.learner_finished
    }

    /// What it has done so far.
    pub fn summary(&self) -> &ActorSummary {
        &self.summary
    }

    /// Counts `waited` as time spent waiting for its turn.
    pub(crate) fn count_wait(&mut self, waited: Duration) {
        let metrics = &mut self.summary.metrics;
        metrics.waited_for_turn_us = metrics.waited_for_turn_us.saturating_add(waited.as_micros() as u64);
    }

    /// Takes up the newest weights, if any arrived; returns whether a new policy was taken up.
    /// Weights that do not fit are counted, logged and ignored, and so are weights of a policy
    /// older than the one held (the learner's last message repeats its newest policy, with the
    /// final flag).
    pub fn take_up_weights(&mut self, link: &mut impl ActorLink) -> Result<bool, ActorError> {
        let Some(received) = link.newest_weights()? else { return Ok(false) };
        if received.header.flags & WEIGHTS_FINAL != 0 {
            self.summary.learner_finished = true;
        }
        let id = received.header.policy();
        if let Some(held) = &self.policy
            && id <= held.id
        {
            if id < held.id {
                self.summary.metrics.weights_out_of_order += 1;
                log_line(format_args!("actor {}: ignored weights {id:?}, older than {:?}", self.id, held.id));
            }
            return Ok(false);
        }
        let applied = received.snapshot.map_err(|e| SnapshotError::Mismatch(e.to_string())).and_then(|snapshot| {
            let model = self.policy.as_ref().map_or_else(|| self.template.clone(), |p| p.model.clone());
            apply(model, &snapshot, P::STAGE.normalised_features())
        });
        match applied {
            Ok(Applied { model, obs_rms, return_rms }) => {
                let log_std = model.log_std_host();
                self.policy = Some(Policy { model, log_std, obs_rms, return_rms, id });
                self.summary.metrics.weights_taken += 1;
                self.summary.metrics.generation = u64::from(id.generation);
                Ok(true)
            }
            Err(error) => {
                self.summary.weights_rejected += 1;
                log_line(format_args!(
                    "actor {}: rejected weights version {}: {error}",
                    self.id, received.header.policy_version
                ));
                Ok(false)
            }
        }
    }

    /// Collects one chunk of `ppo.num_steps` steps into a chunk loaned from `link` and sends it;
    /// newer weights are taken up between steps. Returns false,
    /// sending nothing, if a stop was requested or the learner finished midway.
    pub fn collect_chunk<L: ActorLink>(&mut self, link: &mut L) -> Result<bool, ActorError> {
        let (n, steps) = (self.n, self.config.ppo.num_steps);
        let Some(first) = &self.policy else { return Err(ActorError::NoPolicy(self.id)) };
        let oldest = first.id;
        let oldest_version = oldest.version;
        let mut chunk = link.loan_chunk(self.layout.len())?;
        self.behavior.start_chunk(self.config.eps_at(oldest_version as usize));
        let mut moments = RunningMeanStd::empty(P::STAGE.normalised_features());
        let mut return_moments = RunningMeanStd::empty(1);
        self.book.term_sums = [0.0; 4];
        let layout = self.layout.clone();
        let pixels = layout.pixels;
        let mut f = layout.fields_mut(chunk.payload_mut());
        // The environments' current observation opens the chunk; every step then writes the next
        // one straight into the chunk, the last step into `buffers`, where the next chunk starts.
        let first = ObsAt { at: 0, n, pixels };
        match P::STAGE {
            Stage::Teacher => f.teacher_obs[first.state()].copy_from_slice(&self.buffers.teacher),
            Stage::Student => {
                f.depth[first.depth()].copy_from_slice(&self.buffers.depth);
                f.proprio[first.proprio()].copy_from_slice(&self.buffers.proprio);
            }
        }
        for t in 0..steps {
            // The statistics the actor adds to become the learner's newest too.
            self.take_up_weights(link)?;
            // A chunk the learner can no longer take (it has finished) is not finished either:
            // sent after its last read, it would be counted by no one.
            if link.stop_requested() || self.learner_finished() {
                return Ok(false);
            }
            let at = t * n;
            let obs = ObsAt { at, n, pixels };
            self.normalise_in_chunk(&mut f, obs, &mut moments);
            if P::STAGE == Stage::Student {
                self.write_critic_state(&mut f, obs);
            }
            let reads_state = self.behavior.reads_state();
            let policy = self.policy.as_ref().expect("a policy was there at the start");
            let decision = policy.model.decide(obs.rows(&f), n, &self.device);
            sample(&decision.means, &policy.log_std, &mut self.rng, &mut self.actions, &mut self.logp);
            self.behavior.choose(
                Choice {
                    state: if reads_state { &self.buffers.teacher } else { &[] },
                    policy: &decision,
                    log_std: &policy.log_std,
                    logp: &self.logp,
                    actions: &mut self.actions,
                    logp_behavior: &mut f.logp_behavior[at..at + n],
                    logp_teacher: rows_of(f.logp_teacher, at, n),
                    teacher_means: rows_of(f.teacher_means, at * ACTION_LEN, n * ACTION_LEN),
                    teacher_log_std: rows_of(f.teacher_log_std, at * ACTION_LEN, n * ACTION_LEN),
                    values: &mut f.values[at..at + n],
                },
                &mut self.rng,
            );
            // The student's own values, for value clipping where the advantages use the teacher's.
            if P::STAGE == Stage::Student {
                f.values_student[at..at + n].copy_from_slice(&decision.values);
            }
            f.actions[at * ACTION_LEN..(at + n) * ACTION_LEN].copy_from_slice(&self.actions);
            let b = &mut self.buffers;
            let next = ObsAt { at: at + n, n, pixels };
            let obs = match (P::STAGE, t + 1 == steps) {
                (_, true) => ObsBuffers { teacher: &mut b.teacher, proprio: &mut b.proprio, depth: &mut b.depth },
                (Stage::Teacher, false) => {
                    ObsBuffers { teacher: &mut f.teacher_obs[next.state()], proprio: &mut [], depth: &mut [] }
                }
                // The student's chunk gets the state normalised as the teacher's (for a state
                // critic) at the next step; the raw state stays in the buffer for the teacher.
                (Stage::Student, false) => ObsBuffers {
                    teacher: &mut b.teacher,
                    proprio: &mut f.proprio[next.proprio()],
                    depth: &mut f.depth[next.depth()],
                },
            };
            let step = StepBuffers {
                obs,
                final_obs: ObsBuffers {
                    teacher: &mut b.final_teacher,
                    proprio: &mut b.final_proprio,
                    depth: &mut b.final_depth,
                },
                reward: &mut f.rewards[at..at + n],
                reward_terms: &mut b.reward_terms,
                terminated: &mut b.terminated,
                truncated: &mut b.truncated,
            };
            self.envs.step(&self.actions, step)?;
            let policy = self.policy.as_mut().expect("a policy was there at the start");
            let scale = self.config.ppo.scale_rewards.then_some(ScaleWith {
                stats: &mut policy.return_rms,
                moments: &mut return_moments,
                learn: P::STAGE.learns_reward_scale(),
            });
            self.book.record(&mut f, at, &self.buffers, scale, &mut self.summary);
            // Bootstrap truncated episodes from the value of their final observation, under the
            // value function the advantages use.
            let cut: Vec<usize> = (0..n).filter(|&e| self.buffers.truncated[e] == 1).collect();
            if !cut.is_empty() {
                let final_values = self.advantage_values(Rows::Final, &cut);
                for (&e, v) in cut.iter().zip(final_values) {
                    f.rewards[at + e] += self.config.ppo.gamma as f32 * v;
                }
            }
            self.summary.metrics.env_steps += n as u64;
        }
        let everyone: Vec<usize> = (0..n).collect();
        f.next_values.copy_from_slice(&self.advantage_values(Rows::Current, &everyone));
        f.write_moments(&moments, &return_moments);
        let newest_version = self.version();
        *chunk.header_mut() = RolloutHeader {
            layout_version: LAYOUT_VERSION,
            actor_id: self.id,
            policy_version: oldest_version,
            newest_policy_version: newest_version,
            sequence: self.summary.metrics.chunks_sent,
            steps: layout.steps as u32,
            envs: layout.envs as u32,
            pixels: layout.pixels as u32,
            stage: stage_code(layout.stage),
            reward_term_sums: self.book.term_sums,
            pid: std::process::id(),
            generation: oldest.generation,
        };
        link.send_chunk(chunk)?;
        let metrics = &mut self.summary.metrics;
        metrics.chunks_sent += 1;
        metrics.bytes_sent += (layout.len() * size_of::<f32>()) as u64;
        metrics.policy_version = newest_version;
        self.report_if_due(link)?;
        Ok(true)
    }

    /// Reports the counters (and a heartbeat) if [`REPORT_EVERY`] has passed since the last time.
    pub fn report_if_due(&mut self, link: &mut impl ActorLink) -> Result<(), ActorError> {
        if self.last_report.elapsed() >= REPORT_EVERY {
            self.summary.metrics.policy_version = self.version();
            link.report(&self.summary.metrics)?;
            self.last_report = Instant::now();
        }
        Ok(())
    }

    /// Sends the final counters (so the orchestrator's totals are exact) and returns them.
    pub fn finish(mut self, link: &mut impl ActorLink) -> Result<ActorSummary, ActorError> {
        self.summary.metrics.policy_version = self.version();
        link.report(&self.summary.metrics)?;
        Ok(self.summary)
    }

    /// Adds the raw normalised features of the step at `obs` to `moments` and to the policy's
    /// statistics, and normalises them in place (the chunk holds what the policy saw).
    fn normalise_in_chunk(&mut self, f: &mut ChunkFields<'_>, obs: ObsAt, moments: &mut RunningMeanStd) {
        let features = match P::STAGE {
            Stage::Teacher => &mut f.teacher_obs[obs.state()],
            Stage::Student => &mut f.proprio[obs.proprio()],
        };
        moments.update(features);
        if self.config.ppo.normalize_obs {
            let policy = self.policy.as_mut().expect("a policy was there at the start");
            policy.obs_rms.update(features);
            policy.obs_rms.normalise_in_place(features);
        }
    }

    /// Writes the student's chunk the state of the step at `obs`, normalised as the teacher
    /// normalises it, for a state critic; zeros where no teacher is mixed in (no critic reads it).
    fn write_critic_state(&self, f: &mut ChunkFields<'_>, obs: ObsAt) {
        let rows = &mut f.teacher_obs[obs.state()];
        if self.behavior.reads_state() {
            rows.copy_from_slice(&self.buffers.teacher);
            self.behavior.normalise_state(rows);
        } else {
            rows.fill(0.0);
        }
    }

    /// The values the advantages use for the environments `envs`, of their final observations
    /// (truncated episodes) or their current ones (the bootstrap after the last step).
    fn advantage_values(&self, which: Rows, envs: &[usize]) -> Vec<f32> {
        let b = &self.buffers;
        let (state, depth, proprio) = match which {
            Rows::Final => (&b.final_teacher, &b.final_depth, &b.final_proprio),
            Rows::Current => (&b.teacher, &b.depth, &b.proprio),
        };
        let pixels = self.layout.pixels;
        if self.behavior.reads_state() {
            let rows = gather(state, TEACHER_LEN, envs);
            if let Some(values) = self.behavior.values(&rows) {
                return values;
            }
        }
        let policy = self.policy.as_ref().expect("values are asked for while collecting");
        let (mut state, depth, mut proprio) = match P::STAGE {
            Stage::Teacher => (gather(state, TEACHER_LEN, envs), Vec::new(), Vec::new()),
            Stage::Student => {
                // The state, for a state critic, normalised as the teacher's.
                let mut critic_state = Vec::new();
                if self.behavior.reads_state() {
                    critic_state = gather(state, TEACHER_LEN, envs);
                    self.behavior.normalise_state(&mut critic_state);
                }
                (critic_state, gather(depth, pixels, envs), gather(proprio, PROPRIO_LEN, envs))
            }
        };
        if self.config.ppo.normalize_obs {
            let features = if P::STAGE == Stage::Teacher { &mut state } else { &mut proprio };
            policy.obs_rms.normalise_in_place(features);
        }
        let rows = ObsRows { state: &state, depth: &depth, proprio: &proprio };
        policy.model.decide(rows, envs.len(), &self.device).values
    }
}

/// Which observations of the environments [`Actor::advantage_values`] reads.
#[derive(Clone, Copy)]
enum Rows {
    /// The last observations of episodes that ended this step.
    Final,
    /// The observations the environments are at now.
    Current,
}

/// Where one step's observation lies in a chunk.
#[derive(Clone, Copy)]
struct ObsAt {
    at: usize,
    n: usize,
    pixels: usize,
}

impl ObsAt {
    fn state(&self) -> std::ops::Range<usize> {
        self.at * TEACHER_LEN..(self.at + self.n) * TEACHER_LEN
    }
    fn depth(&self) -> std::ops::Range<usize> {
        self.at * self.pixels..(self.at + self.n) * self.pixels
    }
    fn proprio(&self) -> std::ops::Range<usize> {
        self.at * PROPRIO_LEN..(self.at + self.n) * PROPRIO_LEN
    }

    /// The step's rows of every observation field the chunk has (empty where it has none).
    fn rows<'a>(&self, f: &'a ChunkFields<'_>) -> ObsRows<'a> {
        let part =
            |field: &'a [f32], range: std::ops::Range<usize>| if field.is_empty() { field } else { &field[range] };
        ObsRows {
            state: part(&*f.teacher_obs, self.state()),
            depth: part(&*f.depth, self.depth()),
            proprio: part(&*f.proprio, self.proprio()),
        }
    }
}

/// Floats `at..at + n` of a per-sample field, or nothing where the chunk has no such field.
fn rows_of(field: &mut [f32], at: usize, n: usize) -> &mut [f32] {
    if field.is_empty() { field } else { &mut field[at..at + n] }
}

/// The rows `envs` of `src`, rows of `width` floats.
fn gather(src: &[f32], width: usize, envs: &[usize]) -> Vec<f32> {
    envs.iter().flat_map(|&e| src[e * width..(e + 1) * width].iter().copied()).collect()
}

/// The observation views of owned buffers, for [`VecEnv::observe`].
fn obs_buffers(b: &mut OwnedBuffers) -> ObsBuffers<'_> {
    ObsBuffers { teacher: &mut b.teacher, proprio: &mut b.proprio, depth: &mut b.depth }
}

/// The return statistics a step's rewards are scaled with, and where its returns go.
struct ScaleWith<'a> {
    stats: &'a mut RunningMeanStd,
    moments: &'a mut RunningMeanStd,
    learn: bool,
}

/// Per-environment episode bookkeeping and reward scaling.
struct Bookkeeping {
    dones: Vec<u8>,
    scaler: RewardScaler,
    episode_return: Vec<f64>,
    episode_length: Vec<u32>,
    term_sums: [f64; 4],
}

impl Bookkeeping {
    fn new(n: usize, gamma: f64) -> Bookkeeping {
        Bookkeeping {
            dones: vec![0; n],
            scaler: RewardScaler::new(n, gamma),
            episode_return: vec![0.0; n],
            episode_length: vec![0; n],
            term_sums: [0.0; 4],
        }
    }

    /// After a step whose raw rewards are in `f.rewards` at `at..at + n`: writes dones and
    /// finished episodes into the chunk, then scales the rewards in place if asked.
    fn record(
        &mut self,
        f: &mut ChunkFields<'_>,
        at: usize,
        step: &OwnedBuffers,
        scale: Option<ScaleWith<'_>>,
        summary: &mut ActorSummary,
    ) {
        let n = self.dones.len();
        let rewards = &mut f.rewards[at..at + n];
        for (e, &reward) in rewards.iter().enumerate() {
            let t: &RewardTerms = &step.reward_terms[e];
            for (sum, x) in self.term_sums.iter_mut().zip([t.visibility, t.safe_distance, t.occlusion, t.collision]) {
                *sum += f64::from(x);
            }
            self.episode_return[e] += f64::from(reward);
            self.episode_length[e] += 1;
            self.dones[e] = step.terminated[e] | step.truncated[e];
            f.dones[at + e] = f32::from(self.dones[e]);
            if self.dones[e] == 1 {
                f.episode_returns[at + e] = self.episode_return[e] as f32;
                f.episode_lengths[at + e] = self.episode_length[e] as f32;
                (self.episode_return[e], self.episode_length[e]) = (0.0, 0);
                summary.metrics.episodes += 1;
            } else {
                f.episode_returns[at + e] = f32::NAN;
                f.episode_lengths[at + e] = f32::NAN;
            }
        }
        if let Some(with) = scale {
            self.scaler.scale(rewards, &self.dones, with.stats, with.moments, with.learn);
        }
    }
}
