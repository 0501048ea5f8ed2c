//! The learner of the multi-process runtime: receives rollout chunks from every actor, checks
//! and assembles them into batches, trains with the same PPO update as the reference trainer,
//! and broadcasts each new policy. Written against [`LearnerLink`], not against iceoryx2.
//!
//! One iteration reads as the reference's: collect (chunks until a batch is full; GAE is
//! computed per chunk, since each chunk is one actor's stretch of time), epochs x minibatches,
//! publish, log. A chunk is refused when its layout is not the run's (counted as rejected) and
//! dropped when the policy that collected it is more than `runtime.max_policy_lag` updates old
//! (counted as stale); chunks lost between an actor and the learner show as gaps in the actor's
//! sequence numbers (counted as missing).

use std::collections::HashMap;
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use burn::module::Module;
use burn::tensor::Device;
use rand::SeedableRng;
use rand_pcg::Pcg64;
use shared::nets::{CnnActorCritic, MlpActorCritic};
use shared::transport::{ChunkRef, IpcLearnerLink, LearnerLink, Scope, TransportError, Wake};
use shared::wire::{
    Field, LearnerMetrics, RolloutHeader, RolloutLayout, Stage, WEIGHTS_FINAL, check_rollout, encode_weights,
};

use crate::checkpoint::{CheckpointError, load_student, load_teacher, save_student, save_teacher};
use crate::config::{StudentAlgorithm, TrainConfig, TrainConfigError};
use crate::gae::gae;
use crate::normalize::RunningMeanStd;
use crate::progress::{Progress, ProgressError, log_line};
use crate::student::{StudentBatch, init_student, is_weight, update_student};
use crate::train::{
    Episodes, EpochStats, RunState, TeacherBatch, TrainError, UpdateLog, init_teacher, update_log, update_teacher,
};
use crate::weights::{SnapshotError, snapshot};

/// Command-line arguments of a learner process.
#[derive(Debug, Clone, clap::Args)]
pub struct LearnerArgs {
    /// The run to serve (names its iceoryx2 scope).
    #[arg(long)]
    pub run: String,
    /// The run's training config (TOML).
    #[arg(long)]
    pub config: PathBuf,
    /// Directory for checkpoints and the learning curve.
    #[arg(long)]
    pub out: PathBuf,
    /// Continue from the checkpoint in `--out` instead of starting fresh.
    #[arg(long)]
    pub resume: bool,
    /// Write the final counters to this JSON file.
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// Train the depth-based student (the variant PPO, or the PPO baseline, as the config says)
    /// instead of the teacher.
    #[arg(long)]
    pub student: bool,
    /// Receive and discard chunks without training (for `bench scaling`): each full batch still
    /// counts as an update and publishes a new version, so actors run as in training.
    #[arg(long)]
    pub collect_only: bool,
}

/// Why the learner stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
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
    /// The run could not be set up.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// The transport failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// Weights could not be serialised.
    #[error(transparent)]
    Snapshot(#[from] SnapshotError),
    /// A checkpoint could not be read or written.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The learning curve could not be written.
    #[error(transparent)]
    Progress(#[from] ProgressError),
    /// The summary file could not be written.
    #[error("cannot write the summary {path}: {error}")]
    Summary {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        error: std::io::Error,
    },
}

/// What the learner did.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct LearnerSummary {
    /// Counters at the end.
    pub metrics: LearnerMetrics,
    /// Whether the run reached its `total_timesteps` (else it was stopped).
    pub completed: bool,
}

/// Reads the config, serves the run's scope over iceoryx2, trains and checkpoints into `--out`.
pub fn run_process(args: &LearnerArgs) -> Result<LearnerSummary, LearnerError> {
    let text = std::fs::read_to_string(&args.config)
        .map_err(|error| LearnerError::ConfigFile { path: args.config.clone(), error })?;
    let config = TrainConfig::from_toml_str(&text)?;
    let device = Device::flex().autodiff();
    if args.student {
        let state = if args.resume { load_student(&args.out, &device)?.1 } else { init_student(&config, &device)? };
        serve(args, &config, state, &device, "student", save_student)
    } else {
        let state = if args.resume { load_teacher(&args.out, &device)?.1 } else { init_teacher(&config, &device)? };
        serve(args, &config, state, &device, "teacher", save_teacher)
    }
}

/// How a stage's state is checkpointed.
type Save<M> = fn(&std::path::Path, &TrainConfig, &RunState<M>) -> Result<(), CheckpointError>;

fn serve<M: Learnable>(
    args: &LearnerArgs,
    config: &TrainConfig,
    state: RunState<M>,
    device: &Device,
    what: &str,
    save: Save<M>,
) -> Result<LearnerSummary, LearnerError> {
    let weights_len = encode_weights(&snapshot(&state.model.valid(), &state.obs_rms)?, 0, 0).1.len();
    let scope = Scope::new(&args.run)?;
    // Room to spare in case the encoding of the statistics grows by a few bytes.
    let mut link = IpcLearnerLink::connect(&scope, weights_len + 4096)?;
    let machine = format!("pid {}", std::process::id());
    let mut progress =
        Progress::new(&args.out, config, state.global_step, &format!("{what} (multi-process learner)"), &machine)?;
    let every = config.run.checkpoint_every;
    let mode = if args.collect_only { Mode::CollectOnly } else { Mode::Train };
    let (state, summary) = learn(config, state, device, &mut link, mode, |log, state| {
        progress.record(log)?;
        progress.checkpoint(every > 0 && log.update % every == 0, || save(&args.out, config, state))
    })?;
    progress.finish()?;
    save(&args.out, config, &state)?;
    if let Some(path) = &args.summary {
        let json = serde_json::to_string_pretty(&summary).expect("counters always serialise");
        std::fs::write(path, json).map_err(|error| LearnerError::Summary { path: path.clone(), error })?;
    }
    Ok(summary)
}

/// A network the runtime trains: which chunks feed it, and its PPO update.
pub trait Learnable: Module + Sized {
    /// The stage whose chunks it learns from.
    const STAGE: Stage;
    /// Its state-independent log standard deviation.
    fn log_std(&self) -> burn::tensor::Tensor<1>;
    /// Epochs x minibatches over the assembled batch.
    fn update(
        config: &TrainConfig,
        state: RunState<Self>,
        batch: &BatchBuffer,
        learning_rate: f64,
        rng: &mut Pcg64,
        device: &Device,
    ) -> (RunState<Self>, EpochStats);
}

impl Learnable for MlpActorCritic {
    const STAGE: Stage = Stage::Teacher;

    fn log_std(&self) -> burn::tensor::Tensor<1> {
        self.log_std.val()
    }

    fn update(
        config: &TrainConfig,
        state: RunState<Self>,
        batch: &BatchBuffer,
        learning_rate: f64,
        rng: &mut Pcg64,
        device: &Device,
    ) -> (RunState<Self>, EpochStats) {
        let view = TeacherBatch {
            obs: &batch.teacher_obs,
            actions: &batch.actions,
            logp: &batch.logp,
            values: &batch.values,
            advantages: &batch.advantages,
            returns: &batch.returns,
        };
        update_teacher(config, state, view, learning_rate, rng, device)
    }
}

impl Learnable for CnnActorCritic {
    const STAGE: Stage = Stage::Student;

    fn log_std(&self) -> burn::tensor::Tensor<1> {
        self.log_std.val()
    }

    fn update(
        config: &TrainConfig,
        state: RunState<Self>,
        batch: &BatchBuffer,
        learning_rate: f64,
        rng: &mut Pcg64,
        device: &Device,
    ) -> (RunState<Self>, EpochStats) {
        let view = StudentBatch {
            depth: &batch.depth,
            proprio: &batch.proprio,
            actions: &batch.actions,
            logp_behavior: &batch.logp,
            values_student: &batch.values_student,
            advantages: &batch.advantages,
            returns: &batch.returns,
            is_weight: (!batch.is_weight.is_empty()).then_some(&batch.is_weight[..]),
        };
        update_student(config, state, view, learning_rate, rng, device)
    }
}

/// After the last update, the learner reads chunks until none arrives for this long.
const DRAIN_QUIET: Duration = Duration::from_millis(300);

/// How often the learner reports its counters while waiting.
const REPORT_EVERY: Duration = Duration::from_millis(500);

/// Samples of the batch being assembled; the fields of the other stage stay empty.
#[derive(Default)]
pub struct BatchBuffer {
    teacher_obs: Vec<f32>,
    depth: Vec<f32>,
    proprio: Vec<f32>,
    actions: Vec<f32>,
    logp: Vec<f32>,
    values: Vec<f32>,
    values_student: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
    is_weight: Vec<f32>,
}

impl BatchBuffer {
    fn samples(&self) -> usize {
        self.advantages.len()
    }

    fn clear(&mut self) {
        for v in [
            &mut self.teacher_obs,
            &mut self.depth,
            &mut self.proprio,
            &mut self.actions,
            &mut self.logp,
            &mut self.values,
            &mut self.values_student,
            &mut self.advantages,
            &mut self.returns,
            &mut self.is_weight,
        ] {
            v.clear();
        }
    }
}

/// Lag statistics since the previous report.
fn reset_lag(metrics: &mut LearnerMetrics) {
    (metrics.lag_min, metrics.lag_max, metrics.lag_sum, metrics.lag_count) = (u64::MAX, 0, 0, 0);
}

/// Publishes the policy of `state` as version `state.updates_done`.
fn publish<M: Module>(link: &mut impl LearnerLink, state: &RunState<M>, flags: u32) -> Result<(), LearnerError> {
    let (header, bytes) =
        encode_weights(&snapshot(&state.model.valid(), &state.obs_rms)?, state.updates_done as u64, flags);
    link.publish_weights(&header, &bytes)?;
    Ok(())
}

/// Whether the learner trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// PPO on every batch.
    Train,
    /// Batches are assembled and discarded; the same weights go out under a new version.
    CollectOnly,
}

/// Trains `state` on chunks from `link` until `ppo.total_timesteps` or a stop request, calling
/// `on_update` after each update (which may stop the run). `device` must have autodiff.
pub fn learn<M: Learnable, L: LearnerLink>(
    config: &TrainConfig,
    mut state: RunState<M>,
    device: &Device,
    link: &mut L,
    mode: Mode,
    mut on_update: impl FnMut(&UpdateLog, &RunState<M>) -> ControlFlow<()>,
) -> Result<(RunState<M>, LearnerSummary), LearnerError> {
    let p = &config.ppo;
    let pixels = (config.sim.camera.width_px * config.sim.camera.height_px) as usize;
    let expected = RolloutLayout::new(M::STAGE, p.num_steps, 1, pixels);
    let variant = M::STAGE == Stage::Student && config.student.algorithm == StudentAlgorithm::VariantPpo;
    let mut rng = Pcg64::seed_from_u64(config.run.seed ^ 0x2545_f491_4f6c_dd1d ^ state.updates_done as u64);
    let mut summary = LearnerSummary::default();
    let metrics = &mut summary.metrics;
    reset_lag(metrics);
    metrics.global_step = state.global_step;
    metrics.mean_return = f64::NAN;
    let mut batch = BatchBuffer::default();
    let mut episodes = Episodes::new(0);
    // The next sequence number expected from each actor process (an actor restarted by the
    // orchestrator starts again at 0 under a new pid).
    let mut next_sequence: HashMap<(u32, u32), u64> = HashMap::new();
    let mut staged: Vec<L::Chunk> = Vec::new();
    let mut last_report = Instant::now();

    publish(link, &state, 0)?;
    metrics.policy_version = state.updates_done as u64;
    'run: while state.updates_done < config.num_updates() {
        // Collect.
        if link.wait(REPORT_EVERY)? == Wake::Stop {
            break 'run;
        }
        // Every chunk that arrived is checked and held in place (zero-copy, at most a few per
        // actor: iceoryx2's borrow limit, then backpressure, bounds how far actors run ahead).
        while let Some(chunk) = link.receive_chunk()? {
            let header = *chunk.header();
            if let Err(reason) = check_chunk(&header, chunk.payload(), &expected) {
                metrics.chunks_rejected += 1;
                log_line(format_args!(
                    "learner: rejected a chunk from actor {} (pid {}): {reason}",
                    header.actor_id, header.pid
                ));
                continue;
            }
            let next = next_sequence.entry((header.actor_id, header.pid)).or_insert(0);
            metrics.chunks_missing += header.sequence.saturating_sub(*next);
            *next = header.sequence + 1;
            staged.push(chunk);
        }
        // The oldest policy's chunks first, so no actor is starved and fewer go stale; the batch
        // takes whole chunks until it is full, the rest wait for the next update.
        staged.sort_by_key(|c| c.header().policy_version);
        let mut taken = 0;
        for chunk in &staged {
            if batch.samples() >= config.batch_size() {
                break;
            }
            taken += 1;
            let (header, payload) = (chunk.header(), chunk.payload());
            let lag = (state.updates_done as u64).saturating_sub(header.policy_version);
            if lag > config.runtime.max_policy_lag {
                metrics.chunks_stale += 1;
                continue;
            }
            metrics.lag_min = metrics.lag_min.min(lag);
            metrics.lag_max = metrics.lag_max.max(lag);
            metrics.lag_sum += lag;
            metrics.lag_count += 1;
            metrics.chunks_received += 1;
            metrics.bytes_received += std::mem::size_of_val(payload) as u64;
            let layout = RolloutLayout::of_header(header).expect("checked on arrival");
            // The ε of the update that collected the chunk, for the mixture density.
            let eps = variant.then(|| config.eps_at(header.policy_version as usize));
            add_chunk(config, &layout, payload, header.reward_term_sums, eps, &mut batch, &mut episodes);
            merge_moments(&mut state.obs_rms, layout.field(payload, Field::ObsMoments), p.normalize_obs);
            state.global_step += layout.samples() as u64;
            metrics.global_step = state.global_step;
        }
        // Releasing the chunks hands their memory back to the actors.
        staged.drain(..taken);
        if last_report.elapsed() >= REPORT_EVERY {
            link.report(metrics)?;
            reset_lag(metrics);
            last_report = Instant::now();
        }
        if batch.samples() < config.batch_size() {
            continue;
        }

        // Epochs x minibatches.
        let update = state.updates_done;
        let frac = 1.0 - update as f64 / config.num_updates() as f64;
        let learning_rate = if p.anneal_lr { p.learning_rate * frac } else { p.learning_rate };
        let mut stats = EpochStats::default();
        if mode == Mode::Train {
            (state, stats) = M::update(config, state, &batch, learning_rate, &mut rng, device);
        }
        state.updates_done = update + 1;
        metrics.updates += 1;
        metrics.samples_trained += batch.samples() as u64;
        batch.clear();

        // Publish, then log.
        let last = state.updates_done >= config.num_updates();
        publish(link, &state, if last { WEIGHTS_FINAL } else { 0 })?;
        metrics.policy_version = state.updates_done as u64;
        let entropy = shared::nets::gaussian_entropy(state.model.log_std()).into_scalar::<f32>() as f64;
        let log = update_log(&state, learning_rate, &episodes, &stats, entropy);
        metrics.mean_return = log.mean_return.unwrap_or(f64::NAN);
        episodes.start_rollout();
        if on_update(&log, &state).is_break() {
            break 'run;
        }
    }
    summary.completed = state.updates_done >= config.num_updates();
    // Actors stop on the final flag (a stopped run tells them too) after at most the chunk they
    // are writing; those chunks are read and counted, so every chunk sent is accounted for.
    publish(link, &state, WEIGHTS_FINAL)?;
    let metrics = &mut summary.metrics;
    metrics.chunks_unused += staged.len() as u64;
    drop(staged);
    while link.wait(DRAIN_QUIET)? == Wake::Ready {
        while let Some(chunk) = link.receive_chunk()? {
            let header = chunk.header();
            let next = next_sequence.entry((header.actor_id, header.pid)).or_insert(0);
            metrics.chunks_missing += header.sequence.saturating_sub(*next);
            *next = header.sequence + 1;
            metrics.chunks_unused += 1;
        }
    }
    link.report(metrics)?;
    Ok((state, summary))
}

/// Appends one chunk's samples to the batch, with its advantages and returns (and, for the
/// variant PPO, collected with `eps`, its importance weights), and its finished episodes and
/// reward terms to the log.
fn add_chunk(
    config: &TrainConfig,
    layout: &RolloutLayout,
    payload: &[f32],
    term_sums: [f64; 4],
    eps: Option<f64>,
    batch: &mut BatchBuffer,
    episodes: &mut Episodes,
) {
    let p = &config.ppo;
    let field = |f| layout.field(payload, f);
    let dones: Vec<u8> = field(Field::Dones).iter().map(|&d| u8::from(d != 0.0)).collect();
    let values = field(Field::Values);
    let (advantages, returns) =
        gae(field(Field::Rewards), values, &dones, field(Field::NextValues), p.gamma as f32, p.gae_lambda as f32);
    batch.teacher_obs.extend_from_slice(field(Field::TeacherObs));
    batch.depth.extend_from_slice(field(Field::Depth));
    batch.proprio.extend_from_slice(field(Field::Proprio));
    batch.actions.extend_from_slice(field(Field::Actions));
    batch.logp.extend_from_slice(field(Field::LogpBehavior));
    batch.values.extend_from_slice(values);
    batch.values_student.extend_from_slice(field(Field::ValuesStudent));
    batch.advantages.extend_from_slice(&advantages);
    batch.returns.extend_from_slice(&returns);
    if let Some(eps) = eps {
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

/// Why a chunk cannot be trained on, if it cannot: a layout other than the run's, or a number
/// that is not finite.
fn check_chunk(header: &RolloutHeader, payload: &[f32], expected: &RolloutLayout) -> Result<(), String> {
    check_rollout(header, payload.len(), expected).map_err(|e| e.to_string())?;
    let layout = RolloutLayout::of_header(header).expect("checked just above");
    match first_non_finite(&layout, payload) {
        Some(field) => Err(format!("non-finite values in {field:?}")),
        None => Ok(()),
    }
}

/// The first field holding a NaN or infinity where only numbers belong (the episode fields use
/// NaN for "no episode ended here").
fn first_non_finite(layout: &RolloutLayout, payload: &[f32]) -> Option<Field> {
    Field::ALL
        .into_iter()
        .filter(|f| !matches!(f, Field::EpisodeReturns | Field::EpisodeLengths))
        .find(|&f| !layout.field(payload, f).iter().all(|x| x.is_finite()))
}

/// Folds an actor's raw-observation moments (`[count, mean[d], var[d]]`) into the statistics.
fn merge_moments(rms: &mut RunningMeanStd, moments: &[f32], normalize: bool) {
    if !normalize {
        return;
    }
    let d = rms.features();
    let chunk = RunningMeanStd {
        count: f64::from(moments[0]),
        mean: moments[1..1 + d].iter().map(|&x| f64::from(x)).collect(),
        var: moments[1 + d..1 + 2 * d].iter().map(|&x| f64::from(x)).collect(),
    };
    rms.merge(&chunk);
}
