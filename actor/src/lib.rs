//! The actor: runs `envs` simulated tracking episodes at once, chooses actions by batched
//! inference of the learner's newest policy, and writes each chunk of `num_steps` steps straight
//! into a chunk loaned from the transport (shared memory for iceoryx2): the simulator writes its
//! observations and rewards into the chunk's fields, the policy its actions, log-probabilities
//! and values. New weights are taken up between steps.
//!
//! The actor does what the reference trainer does per step for its share of the environments:
//! it normalises observations with the learner's statistics updated by what it sees itself,
//! scales rewards, and adds γ V(final observation) to the rewards of truncated episodes. It sends
//! the raw observations' moments so the learner's statistics cover every actor.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use burn::tensor::{Device, Tensor, TensorData};
use learner::config::{TrainConfig, TrainConfigError};
use learner::normalize::{RewardScaler, RunningMeanStd};
use learner::policy::sample;
use learner::progress::log_line;
use learner::train::{TrainError, hover_action};
use learner::weights::{SnapshotError, apply};
use rand::SeedableRng;
use rand_pcg::Pcg64;
use shared::nets::{ACTION_DIM, MlpActorCritic, NetConfigError};
use shared::obs::TEACHER_LEN;
use shared::transport::{ActorLink, ChunkMut, IpcActorLink, Scope, TransportError, stop_requested};
use shared::wire::{ActorMetrics, LAYOUT_VERSION, RolloutHeader, RolloutLayout, Stage, WEIGHTS_FINAL};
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

/// Reads the config, joins the run's scope over iceoryx2 and acts until the learner finishes or
/// a stop is requested.
pub fn run_process(args: &ActorArgs) -> Result<ActorSummary, ActorError> {
    let text = std::fs::read_to_string(&args.config)
        .map_err(|error| ActorError::ConfigFile { path: args.config.clone(), error })?;
    let config = TrainConfig::from_toml_str(&text)?;
    if args.envs == 0 {
        return Err(ActorError::Arguments("--envs must be at least 1".into()));
    }
    let layout = RolloutLayout::new(Stage::Teacher, config.ppo.num_steps, args.envs, 0);
    let scope = Scope::new(&args.run)?;
    let mut link = IpcActorLink::connect(&scope, args.id, layout.len())?;
    let summary = act(&config, args.id, args.envs, &mut link)?;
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
struct Policy {
    model: MlpActorCritic,
    log_std: Vec<f32>,
    obs_rms: RunningMeanStd,
    version: u64,
}

impl Policy {
    /// The means and values for rows of normalised observations.
    fn forward(&self, obs: &[f32], device: &Device) -> (Vec<f32>, Vec<f32>) {
        let rows = obs.len() / TEACHER_LEN;
        let out = self.model.forward(Tensor::from_data(TensorData::new(obs.to_vec(), [rows, TEACHER_LEN]), device));
        (to_vec(out.mean), to_vec(out.value))
    }
}

fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().expect("float tensors hold f32")
}

/// Takes up the newest weights, if any arrived; returns whether the learner has finished.
fn take_up_weights(
    link: &mut impl ActorLink,
    policy: &mut Option<Policy>,
    template: &MlpActorCritic,
    summary: &mut ActorSummary,
    id: u32,
) -> Result<bool, ActorError> {
    let Some(received) = link.newest_weights()? else { return Ok(false) };
    let finished = received.header.flags & WEIGHTS_FINAL != 0;
    let applied = received.snapshot.map_err(|e| SnapshotError::Mismatch(e.to_string())).and_then(|snapshot| {
        let model = policy.as_ref().map_or_else(|| template.clone(), |p| p.model.clone());
        apply(model, &snapshot, TEACHER_LEN)
    });
    match applied {
        Ok((model, obs_rms)) => {
            let log_std = to_vec(model.log_std.val());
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

/// Replaces the acting policy with newer weights if any arrived, and notes a finished learner.
fn take_up_newer(
    link: &mut impl ActorLink,
    policy: &mut Policy,
    pace: &mut Pace,
    summary: &mut ActorSummary,
    id: u32,
) -> Result<(), ActorError> {
    let mut next = None;
    if take_up_weights(link, &mut next, &policy.model, summary, id)? {
        summary.learner_finished = true;
    }
    if let Some(newer) = next {
        *policy = newer;
        pace.version_arrived();
    }
    Ok(())
}

/// How long an actor may wait for a newer policy before it concludes the learner is short of data.
struct Pace {
    /// How long the last chunk took to collect.
    chunk_time: Duration,
    /// Mean time between new policy versions (exponential moving average).
    update_interval: Duration,
    last_version: Instant,
}

impl Pace {
    fn new() -> Pace {
        Pace { chunk_time: Duration::ZERO, update_interval: Duration::ZERO, last_version: Instant::now() }
    }

    fn version_arrived(&mut self) {
        let interval = self.last_version.elapsed();
        self.update_interval = self.update_interval.mul_f64(0.8) + interval.mul_f64(0.2);
        self.last_version = Instant::now();
    }

    /// Never less than half a second: with many processes on few cores, scheduling alone
    /// delays a version by several update cycles now and then, and that is no dead peer.
    fn patience(&self) -> Duration {
        (2 * self.chunk_time + 4 * self.update_interval).max(Duration::from_millis(500))
    }
}

/// The actor's loop over any transport: waits for the first weights, then publishes chunks until
/// the learner finishes or a stop is requested.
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
    let mut policy: Option<Policy> = None;
    while policy.is_none() {
        if stop_requested() {
            return Ok(summary);
        }
        if take_up_weights(link, &mut policy, &template, &mut summary, id)? {
            summary.learner_finished = true;
            return Ok(summary);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let mut policy = policy.expect("weights arrived");

    let width = n * TEACHER_LEN;
    let mut carry = vec![0.0f32; width];
    let mut final_obs = vec![0.0f32; width];
    let mut terms = vec![RewardTerms::default(); n];
    let (mut terminated, mut truncated, mut dones) = (vec![0u8; n], vec![0u8; n], vec![0u8; n]);
    let mut logp = vec![0.0f32; n];
    let mut scaler = RewardScaler::new(n, p.gamma);
    let (mut episode_return, mut episode_length) = (vec![0.0f64; n], vec![0u32; n]);
    envs.observe(ObsBuffers { teacher: &mut carry, proprio: &mut [], depth: &mut [] })?;
    let mut last_report = Instant::now();

    // Flow control: the learner trains on about `share` chunks per actor per update (one, when
    // the environments are split evenly), so chunk k waits for version base + k / share -
    // run_ahead, which bounds the policy lag of what is sent. If the wait lasts much longer than
    // the learner's usual update cycle, the learner is short of data (a peer died): the actor
    // takes a larger share, up to enough chunks to fill a batch alone, and rebases.
    let ahead = config.runtime.actor_run_ahead;
    let max_share = p.num_envs.div_ceil(n).max(1) as u64;
    let (mut base_version, mut share) = (policy.version, 1u64);
    let mut pace = Pace::new();
    'chunks: while !stop_requested() && !summary.learner_finished {
        let needed = (base_version + summary.metrics.chunks_sent / share).saturating_sub(ahead);
        let waiting = Instant::now();
        while policy.version < needed {
            if waiting.elapsed() > pace.patience() {
                share = (share + 1).min(max_share);
                base_version = (policy.version + ahead).saturating_sub(summary.metrics.chunks_sent / share);
                break;
            }
            take_up_newer(link, &mut policy, &mut pace, &mut summary, id)?;
            if stop_requested() || summary.learner_finished {
                break 'chunks;
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        let collecting = Instant::now();
        let mut chunk = link.loan_chunk(layout.len())?;
        let oldest_version = policy.version;
        let mut moments = RunningMeanStd::empty(TEACHER_LEN);
        let mut term_sums = [0.0f64; 4];
        let f = layout.fields_mut(chunk.payload_mut());
        f.teacher_obs[..width].copy_from_slice(&carry);
        for t in 0..steps {
            // The statistics the actor adds to become the learner's newest too.
            take_up_newer(link, &mut policy, &mut pace, &mut summary, id)?;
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
            let (means, values) = policy.forward(obs_t, &device);
            let at = t * n;
            let actions = &mut f.actions[at * ACTION_DIM..(at + n) * ACTION_DIM];
            sample(&means, &policy.log_std, &mut rng, actions, &mut logp);
            f.logp_behavior[at..at + n].copy_from_slice(&logp);
            f.values[at..at + n].copy_from_slice(&values);
            let next_obs = if t + 1 < steps { &mut later[..width] } else { &mut carry[..] };
            let rewards = &mut f.rewards[at..at + n];
            envs.step(
                actions,
                StepBuffers {
                    obs: ObsBuffers { teacher: next_obs, proprio: &mut [], depth: &mut [] },
                    final_obs: ObsBuffers { teacher: &mut final_obs, proprio: &mut [], depth: &mut [] },
                    reward: rewards,
                    reward_terms: &mut terms,
                    terminated: &mut terminated,
                    truncated: &mut truncated,
                },
            )?;
            for e in 0..n {
                let term = &terms[e];
                for (sum, x) in
                    term_sums.iter_mut().zip([term.visibility, term.safe_distance, term.occlusion, term.collision])
                {
                    *sum += f64::from(x);
                }
                episode_return[e] += f64::from(rewards[e]);
                episode_length[e] += 1;
                dones[e] = terminated[e] | truncated[e];
                f.dones[at + e] = f32::from(dones[e]);
                if dones[e] == 1 {
                    f.episode_returns[at + e] = episode_return[e] as f32;
                    f.episode_lengths[at + e] = episode_length[e] as f32;
                    (episode_return[e], episode_length[e]) = (0.0, 0);
                    summary.metrics.episodes += 1;
                } else {
                    f.episode_returns[at + e] = f32::NAN;
                    f.episode_lengths[at + e] = f32::NAN;
                }
            }
            if p.scale_rewards {
                scaler.scale(rewards, &dones);
            }
            // Bootstrap truncated episodes from the value of their final observation.
            let cut: Vec<usize> = (0..n).filter(|&e| truncated[e] == 1).collect();
            if !cut.is_empty() {
                let mut rows = Vec::with_capacity(cut.len() * TEACHER_LEN);
                for &e in &cut {
                    rows.extend_from_slice(&final_obs[e * TEACHER_LEN..(e + 1) * TEACHER_LEN]);
                }
                if p.normalize_obs {
                    policy.obs_rms.normalise_in_place(&mut rows);
                }
                let (_, final_values) = policy.forward(&rows, &device);
                for (&e, v) in cut.iter().zip(final_values) {
                    rewards[e] += p.gamma as f32 * v;
                }
            }
            summary.metrics.env_steps += n as u64;
        }
        let mut next = carry.clone();
        if p.normalize_obs {
            policy.obs_rms.normalise_in_place(&mut next);
        }
        let (_, next_values) = policy.forward(&next, &device);
        f.next_values.copy_from_slice(&next_values);
        f.obs_moments[0] = moments.count as f32;
        for j in 0..TEACHER_LEN {
            f.obs_moments[1 + j] = moments.mean[j] as f32;
            f.obs_moments[1 + TEACHER_LEN + j] = moments.var[j] as f32;
        }
        *chunk.header_mut() = RolloutHeader {
            layout_version: LAYOUT_VERSION,
            actor_id: id,
            policy_version: oldest_version,
            newest_policy_version: policy.version,
            sequence: summary.metrics.chunks_sent,
            steps: steps as u32,
            envs: n as u32,
            pixels: 0,
            stage: Stage::Teacher as u32,
            reward_term_sums: term_sums,
            pid: std::process::id(),
            flags: 0,
        };
        pace.chunk_time = collecting.elapsed();
        link.send_chunk(chunk)?;
        summary.metrics.chunks_sent += 1;
        summary.metrics.bytes_sent += (layout.len() * size_of::<f32>()) as u64;
        summary.metrics.policy_version = policy.version;
        if last_report.elapsed() >= REPORT_EVERY {
            link.report(&summary.metrics)?;
            last_report = Instant::now();
        }
    }
    summary.metrics.policy_version = policy.version;
    // The final counters, so the orchestrator's totals are exact.
    link.report(&summary.metrics)?;
    Ok(summary)
}
