//! The actor: runs `envs` simulated tracking episodes at once, chooses actions by batched
//! inference of the learner's newest policy, and writes each chunk of `num_steps` steps straight
//! into a chunk loaned from the transport (shared memory for iceoryx2): the simulator writes its
//! observations and rewards into the chunk's fields, the policy its actions, log-probabilities
//! and values. New weights are taken up between steps.
//!
//! The actor does what the reference trainers do per step for its share of the environments:
//! it normalises observations with the learner's statistics updated by what it sees itself,
//! scales rewards, and adds γ V(final observation) to the rewards of truncated episodes; for the
//! student's variant PPO it also runs the frozen teacher, executes its action with probability ε,
//! and records both log-probabilities and the teacher's value. It sends the raw observations'
//! moments so the learner's statistics cover every actor.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use learner::checkpoint::{CheckpointError, load_teacher};
use learner::config::{StudentAlgorithm, TrainConfig, TrainConfigError};
use learner::normalize::{RewardScaler, RunningMeanStd};
use learner::policy::{log_prob, sample};
use learner::progress::log_line;
use learner::student::{Teacher, init_network};
use learner::train::{TrainError, hover_action};
use learner::weights::{SnapshotError, apply};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use shared::nets::{ACTION_DIM, CnnActorCritic, MlpActorCritic, NetConfigError};
use shared::obs::{PROPRIO_LEN, TEACHER_LEN};
use shared::transport::{ActorLink, ChunkMut, IpcActorLink, Scope, TransportError, stop_requested};
use shared::wire::{ActorMetrics, ChunkFields, LAYOUT_VERSION, RolloutHeader, RolloutLayout, Stage, WEIGHTS_FINAL};
use shared::{ObsBuffers, RewardTerms, SimModel, StepBuffers, VecEnv};

/// Command-line arguments of an actor process.
#[derive(Debug, Clone, clap::Args)]
pub struct ActorArgs {
    /// The run to join (names its iceoryx2 scope).
    #[arg(long)]
    pub run: String,
    /// The run's training config (TOML), as the learner reads it.
    #[arg(long)]
    pub config: PathBuf,
    /// This actor's id, 0-based and unique in the run.
    #[arg(long)]
    pub id: u32,
    /// Environments this actor runs.
    #[arg(long)]
    pub envs: usize,
    /// Act for the depth-based student instead of the teacher.
    #[arg(long)]
    pub student: bool,
    /// The teacher checkpoint the student's variant PPO mixes in.
    #[arg(long)]
    pub teacher: Option<PathBuf>,
    /// Write the final counters to this JSON file.
    #[arg(long)]
    pub summary: Option<PathBuf>,
}

/// Why an actor stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// The config file could not be read.
    #[error("cannot read config {path}: {error}")]
    ConfigFile {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        error: std::io::Error,
    },
    /// The config is invalid.
    #[error(transparent)]
    Config(#[from] TrainConfigError),
    /// The simulator or network could not be built.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// The network config is invalid.
    #[error(transparent)]
    Net(#[from] NetConfigError),
    /// The teacher checkpoint could not be loaded.
    #[error(transparent)]
    Teacher(#[from] CheckpointError),
    /// The transport failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// A simulator buffer did not fit (a bug, reported rather than panicking).
    #[error(transparent)]
    Buffer(#[from] shared::BufferError),
    /// The arguments cannot run.
    #[error("{0}")]
    Arguments(String),
    /// The summary file could not be written.
    #[error("cannot write the summary {path}: {error}")]
    Summary {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        error: std::io::Error,
    },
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

/// Reads the config (and the teacher, for the variant PPO), joins the run's scope over iceoryx2
/// and acts until the learner finishes or a stop is requested.
pub fn run_process(args: &ActorArgs) -> Result<ActorSummary, ActorError> {
    let text = std::fs::read_to_string(&args.config)
        .map_err(|error| ActorError::ConfigFile { path: args.config.clone(), error })?;
    let config = TrainConfig::from_toml_str(&text)?;
    if args.envs == 0 {
        return Err(ActorError::Arguments("--envs must be at least 1".into()));
    }
    let stage = if args.student { Stage::Student } else { Stage::Teacher };
    let pixels = (config.sim.camera.width_px * config.sim.camera.height_px) as usize;
    let layout = RolloutLayout::new(stage, config.ppo.num_steps, args.envs, pixels);
    let scope = Scope::new(&args.run)?;
    let mut link = IpcActorLink::connect(&scope, args.id, layout.len())?;
    let summary = if args.student {
        let teacher = match (&args.teacher, config.student.algorithm) {
            (Some(dir), StudentAlgorithm::VariantPpo) => {
                let (teacher_config, state) = load_teacher(dir, &Device::flex())?;
                Some(Teacher {
                    model: state.model.valid(),
                    obs_rms: state.obs_rms,
                    normalize_obs: teacher_config.ppo.normalize_obs,
                })
            }
            (None, StudentAlgorithm::VariantPpo) => {
                return Err(ActorError::Arguments("the variant PPO needs --teacher DIR".into()));
            }
            (_, StudentAlgorithm::Ppo) => None,
        };
        act_student(&config, args.id, args.envs, teacher.as_ref(), &mut link)?
    } else {
        act(&config, args.id, args.envs, &mut link)?
    };
    if let Some(path) = &args.summary {
        let json = serde_json::to_string_pretty(&summary).expect("counters always serialise");
        std::fs::write(path, json).map_err(|error| ActorError::Summary { path: path.clone(), error })?;
    }
    Ok(summary)
}

/// The seed of actor `id`'s environments and sampling: distinct per actor, fixed by the run seed.
pub fn actor_seed(run_seed: u64, id: u32) -> u64 {
    run_seed ^ (u64::from(id) + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15)
}

/// How often an actor reports its counters and a heartbeat.
const REPORT_EVERY: Duration = Duration::from_millis(500);

/// The policy an actor acts with, and what it knows of its version.
struct Policy<M> {
    model: M,
    log_std: Vec<f32>,
    obs_rms: RunningMeanStd,
    version: u64,
}

/// A network an actor can act with.
trait Acting: Module {
    /// Features its observation statistics cover.
    const FEATURES: usize;
    /// Its log standard deviation, on the host.
    fn log_std_host(&self) -> Vec<f32>;
}

impl Acting for MlpActorCritic {
    const FEATURES: usize = TEACHER_LEN;
    fn log_std_host(&self) -> Vec<f32> {
        to_vec(self.log_std.val())
    }
}

impl Acting for CnnActorCritic {
    const FEATURES: usize = PROPRIO_LEN;
    fn log_std_host(&self) -> Vec<f32> {
        to_vec(self.log_std.val())
    }
}

/// Means and values of the teacher MLP for rows of normalised state observations.
fn forward_mlp(model: &MlpActorCritic, obs: &[f32], device: &Device) -> (Vec<f32>, Vec<f32>) {
    let rows = obs.len() / TEACHER_LEN;
    let out = model.forward(Tensor::from_data(TensorData::new(obs.to_vec(), [rows, TEACHER_LEN]), device));
    (to_vec(out.mean), to_vec(out.value))
}

/// Means and values of the student CNN for depth images and normalised proprioception.
fn forward_cnn(
    model: &CnnActorCritic,
    depth: &[f32],
    proprio: &[f32],
    (height, width): (usize, usize),
    device: &Device,
) -> (Vec<f32>, Vec<f32>) {
    let rows = proprio.len() / PROPRIO_LEN;
    let out = model.forward(
        Tensor::from_data(TensorData::new(depth.to_vec(), [rows, 1, height, width]), device),
        Tensor::from_data(TensorData::new(proprio.to_vec(), [rows, PROPRIO_LEN]), device),
    );
    (to_vec(out.mean), to_vec(out.value))
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().expect("float tensors hold f32")
}

/// Takes up the newest weights, if any arrived; returns whether the learner has finished.
fn take_up_weights<M: Acting>(
    link: &mut impl ActorLink,
    policy: &mut Option<Policy<M>>,
    template: &M,
    summary: &mut ActorSummary,
    id: u32,
) -> Result<bool, ActorError> {
    let Some(received) = link.newest_weights()? else { return Ok(false) };
    let finished = received.header.flags & WEIGHTS_FINAL != 0;
    let applied = received.snapshot.map_err(|e| SnapshotError::Mismatch(e.to_string())).and_then(|snapshot| {
        let model = policy.as_ref().map_or_else(|| template.clone(), |p| p.model.clone());
        apply(model, &snapshot, M::FEATURES)
    });
    match applied {
        Ok((model, obs_rms)) => {
            let log_std = model.log_std_host();
            *policy = Some(Policy { model, log_std, obs_rms, version: received.header.policy_version });
            summary.metrics.weights_taken += 1;
        }
        Err(error) => {
            summary.weights_rejected += 1;
            log_line(format_args!("actor {id}: rejected weights version {}: {error}", received.header.policy_version));
        }
    }
    Ok(finished)
}

/// Waits for the learner's first weights; `None` if the run ends first.
fn first_policy<M: Acting>(
    link: &mut impl ActorLink,
    template: &M,
    summary: &mut ActorSummary,
    id: u32,
) -> Result<Option<Policy<M>>, ActorError> {
    let mut policy = None;
    while policy.is_none() {
        if stop_requested() {
            return Ok(None);
        }
        if take_up_weights(link, &mut policy, template, summary, id)? {
            summary.learner_finished = true;
            return Ok(None);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(policy)
}

/// Replaces the acting policy with newer weights if any arrived, and notes a finished learner.
fn take_up_newer<M: Acting>(
    link: &mut impl ActorLink,
    policy: &mut Policy<M>,
    flow: &mut Flow,
    summary: &mut ActorSummary,
    id: u32,
) -> Result<(), ActorError> {
    let mut next = None;
    if take_up_weights(link, &mut next, &policy.model, summary, id)? {
        summary.learner_finished = true;
    }
    if let Some(newer) = next {
        *policy = newer;
        flow.version_arrived();
    }
    Ok(())
}

/// Flow control. The learner trains on about `share` chunks per actor per update (one, when the
/// environments are split evenly), so chunk k waits for version base + k / share - run_ahead,
/// which bounds the policy lag of what is sent. If the wait lasts much longer than the learner's
/// usual update cycle, the learner is short of data (a peer died): the actor takes a larger
/// share, up to enough chunks to fill a batch alone, and rebases.
struct Flow {
    ahead: u64,
    max_share: u64,
    share: u64,
    base_version: u64,
    /// How long the last chunk took to collect.
    chunk_time: Duration,
    /// Mean time between new policy versions (exponential moving average).
    update_interval: Duration,
    last_version: Instant,
}

impl Flow {
    fn new(config: &TrainConfig, envs: usize, first_version: u64) -> Flow {
        Flow {
            ahead: config.runtime.actor_run_ahead,
            max_share: config.ppo.num_envs.div_ceil(envs).max(1) as u64,
            share: 1,
            base_version: first_version,
            chunk_time: Duration::ZERO,
            update_interval: Duration::ZERO,
            last_version: Instant::now(),
        }
    }

    fn version_arrived(&mut self) {
        let interval = self.last_version.elapsed();
        self.update_interval = if self.update_interval.is_zero() {
            interval
        } else {
            self.update_interval.mul_f64(0.8) + interval.mul_f64(0.2)
        };
        self.last_version = Instant::now();
    }

    /// Never less than two seconds: with many processes on few cores (or another job on the
    /// machine), scheduling alone delays a version by several update cycles now and then, and
    /// that is no dead peer. A share once raised stays, so a false alarm costs stale chunks.
    fn patience(&self) -> Duration {
        (2 * self.chunk_time + 4 * self.update_interval).max(Duration::from_secs(2))
    }

    /// Waits until the next chunk may be collected; false if the run ends first.
    fn wait_for_turn<M: Acting>(
        &mut self,
        link: &mut impl ActorLink,
        policy: &mut Policy<M>,
        summary: &mut ActorSummary,
        id: u32,
    ) -> Result<bool, ActorError> {
        let sent = summary.metrics.chunks_sent;
        let needed = (self.base_version + sent / self.share).saturating_sub(self.ahead);
        let waiting = Instant::now();
        while policy.version < needed {
            if waiting.elapsed() > self.patience() {
                self.share = (self.share + 1).min(self.max_share);
                self.base_version = (policy.version + self.ahead).saturating_sub(sent / self.share);
                break;
            }
            take_up_newer(link, policy, self, summary, id)?;
            if stop_requested() || summary.learner_finished {
                return Ok(false);
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        Ok(!stop_requested() && !summary.learner_finished)
    }
}

/// Per-environment episode bookkeeping and reward scaling, shared by both stages.
struct Bookkeeping {
    terms: Vec<RewardTerms>,
    terminated: Vec<u8>,
    truncated: Vec<u8>,
    dones: Vec<u8>,
    scaler: RewardScaler,
    episode_return: Vec<f64>,
    episode_length: Vec<u32>,
    term_sums: [f64; 4],
}

impl Bookkeeping {
    fn new(n: usize, gamma: f64) -> Bookkeeping {
        Bookkeeping {
            terms: vec![RewardTerms::default(); n],
            terminated: vec![0; n],
            truncated: vec![0; n],
            dones: vec![0; n],
            scaler: RewardScaler::new(n, gamma),
            episode_return: vec![0.0; n],
            episode_length: vec![0; n],
            term_sums: [0.0; 4],
        }
    }

    /// After a step whose raw rewards are in `f.rewards` at `at..at + n`: writes dones and
    /// finished episodes into the chunk, then scales the rewards in place if asked.
    fn record(&mut self, f: &mut ChunkFields<'_>, at: usize, scale: bool, summary: &mut ActorSummary) {
        let n = self.dones.len();
        let rewards = &mut f.rewards[at..at + n];
        for (e, &reward) in rewards.iter().enumerate() {
            let t = &self.terms[e];
            for (sum, x) in self.term_sums.iter_mut().zip([t.visibility, t.safe_distance, t.occlusion, t.collision]) {
                *sum += f64::from(x);
            }
            self.episode_return[e] += f64::from(reward);
            self.episode_length[e] += 1;
            self.dones[e] = self.terminated[e] | self.truncated[e];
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
        if scale {
            self.scaler.scale(rewards, &self.dones);
        }
    }

    /// The environments whose episode was truncated this step.
    fn truncated_envs(&self) -> Vec<usize> {
        (0..self.truncated.len()).filter(|&e| self.truncated[e] == 1).collect()
    }
}

/// Writes the observation moments and the header, then sends the chunk and reports when due.
#[allow(clippy::too_many_arguments)]
fn finish_chunk<C: ChunkMut>(
    link: &mut impl ActorLink<Chunk = C>,
    mut chunk: C,
    layout: &RolloutLayout,
    moments: &RunningMeanStd,
    (oldest_version, newest_version): (u64, u64),
    term_sums: [f64; 4],
    id: u32,
    summary: &mut ActorSummary,
    last_report: &mut Instant,
) -> Result<(), ActorError> {
    let d = moments.features();
    let f = layout.fields_mut(chunk.payload_mut());
    f.obs_moments[0] = moments.count as f32;
    for j in 0..d {
        f.obs_moments[1 + j] = moments.mean[j] as f32;
        f.obs_moments[1 + d + j] = moments.var[j] as f32;
    }
    *chunk.header_mut() = RolloutHeader {
        layout_version: LAYOUT_VERSION,
        actor_id: id,
        policy_version: oldest_version,
        newest_policy_version: newest_version,
        sequence: summary.metrics.chunks_sent,
        steps: layout.steps as u32,
        envs: layout.envs as u32,
        pixels: layout.pixels as u32,
        stage: layout.stage as u32,
        reward_term_sums: term_sums,
        pid: std::process::id(),
        flags: 0,
    };
    link.send_chunk(chunk)?;
    summary.metrics.chunks_sent += 1;
    summary.metrics.bytes_sent += (layout.len() * size_of::<f32>()) as u64;
    summary.metrics.policy_version = newest_version;
    if last_report.elapsed() >= REPORT_EVERY {
        link.report(&summary.metrics)?;
        *last_report = Instant::now();
    }
    Ok(())
}

/// The teacher-stage actor over any transport: waits for the first weights, then publishes
/// chunks until the learner finishes or a stop is requested.
pub fn act(config: &TrainConfig, id: u32, n: usize, link: &mut impl ActorLink) -> Result<ActorSummary, ActorError> {
    let p = &config.ppo;
    let steps = p.num_steps;
    let layout = RolloutLayout::new(Stage::Teacher, steps, n, 0);
    let seed = actor_seed(config.run.seed, id);
    let mut envs = VecEnv::new(SimModel::new(config.sim.clone()).map_err(TrainError::from)?, n, seed);
    let mut rng = Pcg64::seed_from_u64(seed ^ 0x5851_f42d_4c95_7f2d);
    let device = Device::flex();
    let template = config.model.teacher.init(TEACHER_LEN, &hover_action(config)?, &device)?;
    let mut summary = ActorSummary::default();
    summary.metrics.actor_id = id;
    summary.metrics.envs = n as u32;
    // Nothing is collected before the learner's first weights: every chunk has a known version.
    let Some(mut policy) = first_policy(link, &template, &mut summary, id)? else { return Ok(summary) };

    let width = n * TEACHER_LEN;
    let mut carry = vec![0.0f32; width];
    let mut final_obs = vec![0.0f32; width];
    let mut logp = vec![0.0f32; n];
    let mut book = Bookkeeping::new(n, p.gamma);
    envs.observe(ObsBuffers { teacher: &mut carry, proprio: &mut [], depth: &mut [] })?;
    let mut last_report = Instant::now();
    let mut flow = Flow::new(config, n, policy.version);

    'chunks: while flow.wait_for_turn(link, &mut policy, &mut summary, id)? {
        let collecting = Instant::now();
        let mut chunk = link.loan_chunk(layout.len())?;
        let oldest_version = policy.version;
        let mut moments = RunningMeanStd::empty(TEACHER_LEN);
        book.term_sums = [0.0; 4];
        let mut f = layout.fields_mut(chunk.payload_mut());
        f.teacher_obs[..width].copy_from_slice(&carry);
        for t in 0..steps {
            // The statistics the actor adds to become the learner's newest too.
            take_up_newer(link, &mut policy, &mut flow, &mut summary, id)?;
            if stop_requested() {
                break 'chunks;
            }
            let (obs_t, later) = f.teacher_obs.split_at_mut((t + 1) * width);
            let obs_t = &mut obs_t[t * width..];
            moments.update(obs_t);
            if p.normalize_obs {
                policy.obs_rms.update(obs_t);
                policy.obs_rms.normalise_in_place(obs_t);
            }
            let (means, values) = forward_mlp(&policy.model, obs_t, &device);
            let at = t * n;
            let actions = &mut f.actions[at * ACTION_DIM..(at + n) * ACTION_DIM];
            sample(&means, &policy.log_std, &mut rng, actions, &mut logp);
            f.logp_behavior[at..at + n].copy_from_slice(&logp);
            f.values[at..at + n].copy_from_slice(&values);
            let next_obs = if t + 1 < steps { &mut later[..width] } else { &mut carry[..] };
            envs.step(
                actions,
                StepBuffers {
                    obs: ObsBuffers { teacher: next_obs, proprio: &mut [], depth: &mut [] },
                    final_obs: ObsBuffers { teacher: &mut final_obs, proprio: &mut [], depth: &mut [] },
                    reward: &mut f.rewards[at..at + n],
                    reward_terms: &mut book.terms,
                    terminated: &mut book.terminated,
                    truncated: &mut book.truncated,
                },
            )?;
            book.record(&mut f, at, p.scale_rewards, &mut summary);
            // Bootstrap truncated episodes from the value of their final observation.
            let cut = book.truncated_envs();
            if !cut.is_empty() {
                let mut rows = Vec::with_capacity(cut.len() * TEACHER_LEN);
                for &e in &cut {
                    rows.extend_from_slice(&final_obs[e * TEACHER_LEN..(e + 1) * TEACHER_LEN]);
                }
                if p.normalize_obs {
                    policy.obs_rms.normalise_in_place(&mut rows);
                }
                let (_, final_values) = forward_mlp(&policy.model, &rows, &device);
                for (&e, v) in cut.iter().zip(final_values) {
                    f.rewards[at + e] += p.gamma as f32 * v;
                }
            }
            summary.metrics.env_steps += n as u64;
        }
        let mut next = carry.clone();
        if p.normalize_obs {
            policy.obs_rms.normalise_in_place(&mut next);
        }
        f.next_values.copy_from_slice(&forward_mlp(&policy.model, &next, &device).1);
        flow.chunk_time = collecting.elapsed();
        let versions = (oldest_version, policy.version);
        finish_chunk(link, chunk, &layout, &moments, versions, book.term_sums, id, &mut summary, &mut last_report)?;
    }
    summary.metrics.policy_version = policy.version;
    // The final counters, so the orchestrator's totals are exact.
    link.report(&summary.metrics)?;
    Ok(summary)
}

/// The student-stage actor over any transport: the student CNN acts; with a `teacher` (the
/// variant PPO) the teacher's action is executed with probability ε (the schedule at the acting
/// policy's version), and both log-probabilities and the teacher's value are recorded.
pub fn act_student(
    config: &TrainConfig,
    id: u32,
    n: usize,
    teacher: Option<&Teacher>,
    link: &mut impl ActorLink,
) -> Result<ActorSummary, ActorError> {
    let p = &config.ppo;
    let steps = p.num_steps;
    let sim = SimModel::new(config.sim.clone()).map_err(TrainError::from)?;
    let (pixels, shape) = (sim.camera.pixels(), (sim.camera.height, sim.camera.width));
    let layout = RolloutLayout::new(Stage::Student, steps, n, pixels);
    let seed = actor_seed(config.run.seed, id);
    let mut envs = VecEnv::new(sim, n, seed);
    let mut rng = Pcg64::seed_from_u64(seed ^ 0x5851_f42d_4c95_7f2d);
    let device = Device::flex();
    let template = init_network(config, &device)?;
    let mut summary = ActorSummary::default();
    summary.metrics.actor_id = id;
    summary.metrics.envs = n as u32;
    let Some(mut policy) = first_policy(link, &template, &mut summary, id)? else { return Ok(summary) };

    let teacher_len = if teacher.is_some() { n * TEACHER_LEN } else { 0 };
    let (mut teacher_obs, mut final_teacher) = (vec![0.0f32; teacher_len], vec![0.0f32; teacher_len]);
    let (mut carry_depth, mut final_depth) = (vec![0.0f32; n * pixels], vec![0.0f32; n * pixels]);
    let (mut carry_proprio, mut final_proprio) = (vec![0.0f32; n * PROPRIO_LEN], vec![0.0f32; n * PROPRIO_LEN]);
    let teacher_log_std = teacher.map(|t| to_vec(t.model.log_std.val())).unwrap_or_default();
    let normalise_teacher = |rows: &mut [f32]| {
        if let Some(t) = teacher.filter(|t| t.normalize_obs) {
            t.obs_rms.normalise_in_place(rows);
        }
    };
    let (mut logp_s, mut teacher_actions, mut logp_scratch) =
        (vec![0.0f32; n], vec![0.0f32; n * ACTION_DIM], vec![0.0f32; n]);
    let mut book = Bookkeeping::new(n, p.gamma);
    envs.observe(ObsBuffers { teacher: &mut teacher_obs, proprio: &mut carry_proprio, depth: &mut carry_depth })?;
    let mut last_report = Instant::now();
    let mut flow = Flow::new(config, n, policy.version);

    'chunks: while flow.wait_for_turn(link, &mut policy, &mut summary, id)? {
        let collecting = Instant::now();
        let mut chunk = link.loan_chunk(layout.len())?;
        let oldest_version = policy.version;
        let eps = if teacher.is_some() { config.eps_at(policy.version as usize) } else { 0.0 };
        let mut moments = RunningMeanStd::empty(PROPRIO_LEN);
        book.term_sums = [0.0; 4];
        let mut f = layout.fields_mut(chunk.payload_mut());
        f.depth[..n * pixels].copy_from_slice(&carry_depth);
        f.proprio[..n * PROPRIO_LEN].copy_from_slice(&carry_proprio);
        for t in 0..steps {
            take_up_newer(link, &mut policy, &mut flow, &mut summary, id)?;
            if stop_requested() {
                break 'chunks;
            }
            let (depth_t, depth_later) = f.depth.split_at_mut((t + 1) * n * pixels);
            let depth_t = &depth_t[t * n * pixels..];
            let (proprio_t, proprio_later) = f.proprio.split_at_mut((t + 1) * n * PROPRIO_LEN);
            let proprio_t = &mut proprio_t[t * n * PROPRIO_LEN..];
            moments.update(proprio_t);
            if p.normalize_obs {
                policy.obs_rms.update(proprio_t);
                policy.obs_rms.normalise_in_place(proprio_t);
            }
            let (means, values_s) = forward_cnn(&policy.model, depth_t, proprio_t, shape, &device);
            let at = t * n;
            let actions = &mut f.actions[at * ACTION_DIM..(at + n) * ACTION_DIM];
            sample(&means, &policy.log_std, &mut rng, actions, &mut logp_s);
            match teacher {
                Some(t) => {
                    let mut rows = teacher_obs.clone();
                    normalise_teacher(&mut rows);
                    let (t_means, t_values) = forward_mlp(&t.model, &rows, &device);
                    sample(&t_means, &teacher_log_std, &mut rng, &mut teacher_actions, &mut logp_scratch);
                    for e in 0..n {
                        let a = e * ACTION_DIM..(e + 1) * ACTION_DIM;
                        if rng.random::<f64>() < eps {
                            actions[a.clone()].copy_from_slice(&teacher_actions[a.clone()]);
                        }
                        f.logp_behavior[at + e] = log_prob(&means[a.clone()], &policy.log_std, &actions[a.clone()]);
                        f.logp_teacher[at + e] = log_prob(&t_means[a.clone()], &teacher_log_std, &actions[a]);
                    }
                    f.values[at..at + n].copy_from_slice(&t_values);
                }
                None => {
                    f.logp_behavior[at..at + n].copy_from_slice(&logp_s);
                    f.logp_teacher[at..at + n].fill(0.0);
                    f.values[at..at + n].copy_from_slice(&values_s);
                }
            }
            f.values_student[at..at + n].copy_from_slice(&values_s);
            let last = t + 1 == steps;
            envs.step(
                actions,
                StepBuffers {
                    obs: ObsBuffers {
                        teacher: &mut teacher_obs,
                        proprio: if last { &mut carry_proprio[..] } else { &mut proprio_later[..n * PROPRIO_LEN] },
                        depth: if last { &mut carry_depth[..] } else { &mut depth_later[..n * pixels] },
                    },
                    final_obs: ObsBuffers {
                        teacher: &mut final_teacher,
                        proprio: &mut final_proprio,
                        depth: &mut final_depth,
                    },
                    reward: &mut f.rewards[at..at + n],
                    reward_terms: &mut book.terms,
                    terminated: &mut book.terminated,
                    truncated: &mut book.truncated,
                },
            )?;
            book.record(&mut f, at, p.scale_rewards, &mut summary);
            // Bootstrap truncated episodes from the value function the advantages use.
            let cut = book.truncated_envs();
            if !cut.is_empty() {
                let final_values = match teacher {
                    Some(t) => {
                        let mut rows = Vec::with_capacity(cut.len() * TEACHER_LEN);
                        for &e in &cut {
                            rows.extend_from_slice(&final_teacher[e * TEACHER_LEN..(e + 1) * TEACHER_LEN]);
                        }
                        normalise_teacher(&mut rows);
                        forward_mlp(&t.model, &rows, &device).1
                    }
                    None => {
                        let (mut d, mut q) = (Vec::new(), Vec::new());
                        for &e in &cut {
                            d.extend_from_slice(&final_depth[e * pixels..(e + 1) * pixels]);
                            q.extend_from_slice(&final_proprio[e * PROPRIO_LEN..(e + 1) * PROPRIO_LEN]);
                        }
                        if p.normalize_obs {
                            policy.obs_rms.normalise_in_place(&mut q);
                        }
                        forward_cnn(&policy.model, &d, &q, shape, &device).1
                    }
                };
                for (&e, v) in cut.iter().zip(final_values) {
                    f.rewards[at + e] += p.gamma as f32 * v;
                }
            }
            summary.metrics.env_steps += n as u64;
        }
        let next_values = match teacher {
            Some(t) => {
                let mut rows = teacher_obs.clone();
                normalise_teacher(&mut rows);
                forward_mlp(&t.model, &rows, &device).1
            }
            None => {
                let mut q = carry_proprio.clone();
                if p.normalize_obs {
                    policy.obs_rms.normalise_in_place(&mut q);
                }
                forward_cnn(&policy.model, &carry_depth, &q, shape, &device).1
            }
        };
        f.next_values.copy_from_slice(&next_values);
        flow.chunk_time = collecting.elapsed();
        let versions = (oldest_version, policy.version);
        finish_chunk(link, chunk, &layout, &moments, versions, book.term_sums, id, &mut summary, &mut last_report)?;
    }
    summary.metrics.policy_version = policy.version;
    link.report(&summary.metrics)?;
    Ok(summary)
}
