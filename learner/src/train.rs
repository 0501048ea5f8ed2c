//! The synchronous single-process PPO trainer for the teacher: the reference path for the tests
//! and for the multi-process runtime. One update reads top to bottom as CleanRL's loop: anneal,
//! rollout, bootstrap truncations, GAE, epochs x minibatches, log.

use std::ops::ControlFlow;

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_pcg::Pcg64;
use shared::nets::{ACTION_DIM, MlpActorCritic, NetConfigError, gaussian_entropy, gaussian_log_prob};
use shared::obs::TEACHER_LEN;
use shared::{ObsBuffers, RewardTerms, SimModel, StepBuffers, VecEnv};

use crate::config::TrainConfig;
use crate::gae::gae;
use crate::loss::{LossCoefficients, LossInputs, LossTerms, ppo_loss};
use crate::normalize::{RewardScaler, RunningMeanStd};
use crate::policy::{clip_grad_norm, sample};

/// Everything a run carries from update to update, and what a checkpoint holds.
pub struct RunState<M> {
    /// The network, on the training (autodiff) device.
    pub model: M,
    /// Adam's state.
    pub optimizer: ModuleOptimizer,
    /// Statistics of the normalised observation features: the whole state for the teacher, the
    /// proprioception for the student (the depth image is already in [0, 1]).
    pub obs_rms: RunningMeanStd,
    /// Reward scaling statistics.
    pub reward_scaler: RewardScaler,
    /// Environment steps taken so far, over all environments.
    pub global_step: u64,
    /// Updates done so far.
    pub updates_done: usize,
}

/// A teacher run's state.
pub type TeacherState = RunState<MlpActorCritic>;

/// What one update reports.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct UpdateLog {
    /// Updates done, this one included.
    pub update: usize,
    /// Environment steps so far.
    pub global_step: u64,
    /// Mean undiscounted, unscaled return of the episodes that ended in this rollout.
    pub mean_return: Option<f64>,
    /// Mean length of those episodes, in control steps.
    pub mean_length: Option<f64>,
    /// How many episodes ended in this rollout.
    pub episodes: usize,
    /// Learning rate used.
    pub learning_rate: f64,
    /// Mean policy loss over the minibatches of the last epoch.
    pub policy_loss: f64,
    /// Mean value loss over the minibatches of the last epoch.
    pub value_loss: f64,
    /// Policy entropy.
    pub entropy: f64,
    /// Mean approximate KL over the last epoch.
    pub approx_kl: f64,
    /// Mean clip fraction over the last epoch.
    pub clipfrac: f64,
    /// Mean global gradient norm before clipping.
    pub grad_norm: f64,
    /// Per-step means of the reward terms over the rollout: visibility, safe distance, occlusion, collision.
    pub reward_terms: [f64; 4],
}

/// Why training could not start.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The network config does not fit the observations.
    #[error(transparent)]
    Net(#[from] NetConfigError),
    /// The simulator config is invalid.
    #[error(transparent)]
    Sim(#[from] shared::ConfigError),
    /// A buffer did not fit the batch (a bug, reported rather than panicking).
    #[error(transparent)]
    Buffer(#[from] shared::BufferError),
    /// The variant PPO student stage was started without a teacher.
    #[error("the variant PPO student stage needs a teacher checkpoint")]
    NoTeacher,
}

/// A fresh teacher: initial weights from the run seed, empty statistics.
pub fn init_teacher(config: &TrainConfig, device: &Device) -> Result<TeacherState, TrainError> {
    device.seed(config.run.seed);
    let model = config.model.teacher.init(TEACHER_LEN, &hover_action(config)?, device)?;
    Ok(TeacherState {
        model,
        optimizer: adam(config),
        obs_rms: RunningMeanStd::new(TEACHER_LEN),
        reward_scaler: RewardScaler::new(config.ppo.num_envs, config.ppo.gamma),
        global_step: 0,
        updates_done: 0,
    })
}

/// The action that hovers: the initial policy mean, so early episodes last long enough to learn from.
pub fn hover_action(config: &TrainConfig) -> Result<[f32; ACTION_DIM], TrainError> {
    let sim = SimModel::new(config.sim.clone())?;
    Ok([sim.quadrotor.action_for_collective(sim.quadrotor.gravity_m_s2), 0.0, 0.0, 0.0])
}

/// Adam as the config asks.
pub fn adam(config: &TrainConfig) -> ModuleOptimizer {
    AdamConfig::new().with_epsilon(config.ppo.adam_epsilon as f32).init()
}

pub(crate) fn tensor1(data: Vec<f32>, device: &Device) -> Tensor<1> {
    let n = data.len();
    Tensor::from_data(TensorData::new(data, [n]), device)
}

pub(crate) fn tensor2(data: Vec<f32>, cols: usize, device: &Device) -> Tensor<2> {
    let rows = data.len() / cols;
    Tensor::from_data(TensorData::new(data, [rows, cols]), device)
}

pub(crate) fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().expect("float tensors hold f32")
}

/// Host-side rollout storage, step-major `[num_steps, num_envs, ...]`.
struct Rollout {
    obs: Vec<f32>,
    actions: Vec<f32>,
    logp: Vec<f32>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    dones: Vec<u8>,
}

/// Trains `state` until `config.ppo.total_timesteps`, calling `on_update` after every update;
/// it may stop the run early by returning `ControlFlow::Break`. `device` must have autodiff.
pub fn train_teacher(
    config: &TrainConfig,
    mut state: TeacherState,
    device: &Device,
    mut on_update: impl FnMut(&UpdateLog, &TeacherState) -> ControlFlow<()>,
) -> Result<TeacherState, TrainError> {
    let p = &config.ppo;
    let (n, steps) = (p.num_envs, p.num_steps);
    let model_sim = SimModel::new(config.sim.clone())?;
    let mut envs = VecEnv::new(model_sim, n, config.run.seed);
    let mut rng = Pcg64::seed_from_u64(config.run.seed ^ 0x9e37_79b9_7f4a_7c15 ^ state.updates_done as u64);

    let mut raw_obs = vec![0.0f32; n * TEACHER_LEN];
    let mut final_obs = vec![0.0f32; n * TEACHER_LEN];
    let mut norm_obs = vec![0.0f32; n * TEACHER_LEN];
    let (mut reward, mut terms) = (vec![0.0f32; n], vec![RewardTerms::default(); n]);
    let (mut terminated, mut truncated) = (vec![0u8; n], vec![0u8; n]);
    let mut actions = vec![0.0f32; n * ACTION_DIM];
    let mut logp = vec![0.0f32; n];
    let mut episodes = Episodes::new(n);
    envs.observe(ObsBuffers { teacher: &mut raw_obs, proprio: &mut [], depth: &mut [] })?;
    let mut rollout = Rollout {
        obs: vec![0.0; steps * n * TEACHER_LEN],
        actions: vec![0.0; steps * n * ACTION_DIM],
        logp: vec![0.0; steps * n],
        values: vec![0.0; steps * n],
        rewards: vec![0.0; steps * n],
        dones: vec![0; steps * n],
    };
    let plain = Device::flex();

    for update in state.updates_done..config.num_updates() {
        // Anneal.
        let frac = 1.0 - update as f64 / config.num_updates() as f64;
        let learning_rate = if p.anneal_lr { p.learning_rate * frac } else { p.learning_rate };

        // Rollout with the current weights, on a device without autodiff.
        let policy = state.model.valid();
        let log_std = to_vec(policy.log_std.val());
        let normalise = |rms: &RunningMeanStd, raw: &[f32], out: &mut [f32]| {
            if p.normalize_obs { rms.normalise(raw, out) } else { out.copy_from_slice(raw) }
        };
        episodes.start_rollout();
        for step in 0..steps {
            if p.normalize_obs {
                state.obs_rms.update(&raw_obs);
            }
            normalise(&state.obs_rms, &raw_obs, &mut norm_obs);
            let out = policy.forward(tensor2(norm_obs.clone(), TEACHER_LEN, &plain));
            let (means, values) = (to_vec(out.mean), to_vec(out.value));
            sample(&means, &log_std, &mut rng, &mut actions, &mut logp);
            envs.step(
                &actions,
                StepBuffers {
                    obs: ObsBuffers { teacher: &mut raw_obs, proprio: &mut [], depth: &mut [] },
                    final_obs: ObsBuffers { teacher: &mut final_obs, proprio: &mut [], depth: &mut [] },
                    reward: &mut reward,
                    reward_terms: &mut terms,
                    terminated: &mut terminated,
                    truncated: &mut truncated,
                },
            )?;
            let at = step * n;
            rollout.obs[at * TEACHER_LEN..(at + n) * TEACHER_LEN].copy_from_slice(&norm_obs);
            rollout.actions[at * ACTION_DIM..(at + n) * ACTION_DIM].copy_from_slice(&actions);
            rollout.logp[at..at + n].copy_from_slice(&logp);
            rollout.values[at..at + n].copy_from_slice(&values);
            let mut step_rewards = reward.clone();
            episodes.record(&reward, &terms, &terminated, &truncated, &mut rollout.dones[at..at + n]);
            if p.scale_rewards {
                state.reward_scaler.scale(&mut step_rewards, &rollout.dones[at..at + n]);
            }
            // Bootstrap truncated episodes from the value of their final observation.
            let truncated_envs: Vec<usize> = (0..n).filter(|&e| truncated[e] == 1).collect();
            if !truncated_envs.is_empty() {
                let mut rows = vec![0.0f32; truncated_envs.len() * TEACHER_LEN];
                for (row, &e) in rows.chunks_exact_mut(TEACHER_LEN).zip(&truncated_envs) {
                    normalise(&state.obs_rms, &final_obs[e * TEACHER_LEN..(e + 1) * TEACHER_LEN], row);
                }
                let final_values = to_vec(policy.forward(tensor2(rows, TEACHER_LEN, &plain)).value);
                for (&e, v) in truncated_envs.iter().zip(final_values) {
                    step_rewards[e] += p.gamma as f32 * v;
                }
            }
            rollout.rewards[at..at + n].copy_from_slice(&step_rewards);
            state.global_step += n as u64;
        }
        normalise(&state.obs_rms, &raw_obs, &mut norm_obs);
        let next_values = to_vec(policy.forward(tensor2(norm_obs.clone(), TEACHER_LEN, &plain)).value);

        // Advantages.
        let (advantages, returns) =
            gae(&rollout.rewards, &rollout.values, &rollout.dones, &next_values, p.gamma as f32, p.gae_lambda as f32);

        // Epochs x minibatches.
        let batch = TeacherBatch {
            obs: &rollout.obs,
            actions: &rollout.actions,
            logp: &rollout.logp,
            values: &rollout.values,
            advantages: &advantages,
            returns: &returns,
        };
        let stats;
        (state, stats) = update_teacher(config, state, batch, learning_rate, &mut rng, device);

        // Log.
        state.updates_done = update + 1;
        let entropy = gaussian_entropy(state.model.log_std.val()).into_scalar::<f32>() as f64;
        let log = update_log(&state, learning_rate, &episodes, &stats, entropy);
        if on_update(&log, &state).is_break() {
            break;
        }
    }
    Ok(state)
}

/// One update's training samples, flat and sample-major: what PPO's epochs iterate over.
pub struct TeacherBatch<'a> {
    /// Normalised observations, `[samples, TEACHER_LEN]`.
    pub obs: &'a [f32],
    /// Executed actions, `[samples, ACTION_DIM]`.
    pub actions: &'a [f32],
    /// Log-probabilities of the actions under the policy that acted.
    pub logp: &'a [f32],
    /// Values under the policy that acted.
    pub values: &'a [f32],
    /// GAE advantages.
    pub advantages: &'a [f32],
    /// Returns (advantages + values).
    pub returns: &'a [f32],
}

/// PPO's epochs x minibatches over one batch, on `device` (with autodiff); the minibatch size is the batch's samples divided
/// by `ppo.num_minibatches` (a remainder is left out of each epoch's shuffle).
pub fn update_teacher(
    config: &TrainConfig,
    state: TeacherState,
    batch: TeacherBatch<'_>,
    learning_rate: f64,
    rng: &mut Pcg64,
    device: &Device,
) -> (TeacherState, EpochStats) {
    let coefficients = loss_coefficients(config);
    ppo_epochs(config, state, batch.advantages, learning_rate, rng, |model, mb, advantages| {
        let gather = |src: &[f32], width: usize| gather(src, width, mb);
        let out = model.forward(tensor2(gather(batch.obs, TEACHER_LEN), TEACHER_LEN, device));
        let log_std = model.log_std.val();
        let new_logp = gaussian_log_prob(
            out.mean,
            log_std.clone(),
            tensor2(gather(batch.actions, ACTION_DIM), ACTION_DIM, device),
        );
        ppo_loss(
            &coefficients,
            LossInputs {
                logp: new_logp,
                logp_behavior: tensor1(gather(batch.logp, 1), device),
                advantages: tensor1(advantages, device),
                values: out.value,
                values_old: tensor1(gather(batch.values, 1), device),
                returns: tensor1(gather(batch.returns, 1), device),
                entropy: gaussian_entropy(log_std),
                is_weight: None,
            },
        )
    })
}

/// The loss coefficients of the config.
pub(crate) fn loss_coefficients(config: &TrainConfig) -> LossCoefficients {
    let p = &config.ppo;
    LossCoefficients { clip_coef: p.clip_coef, clip_vloss: p.clip_vloss, ent_coef: p.ent_coef, vf_coef: p.vf_coef }
}

/// Epochs x minibatches of PPO for either network: each epoch shuffles the samples, each
/// minibatch (samples / `ppo.num_minibatches`; a remainder is left out) gets its advantages,
/// normalised if the config says so, and `minibatch_loss` builds the loss of those rows, which
/// one optimiser step then follows. The statistics are the last epoch's.
pub(crate) fn ppo_epochs<M: Module>(
    config: &TrainConfig,
    mut state: RunState<M>,
    advantages: &[f32],
    learning_rate: f64,
    rng: &mut Pcg64,
    minibatch_loss: impl Fn(&M, &[usize], Vec<f32>) -> LossTerms,
) -> (RunState<M>, EpochStats) {
    let p = &config.ppo;
    let samples = advantages.len();
    let minibatch = (samples / p.num_minibatches).max(1);
    let mut indices: Vec<usize> = (0..samples).collect();
    let mut stats = EpochStats::default();
    for _epoch in 0..p.update_epochs {
        indices.shuffle(rng);
        stats = EpochStats::default();
        for mb in indices.chunks_exact(minibatch) {
            let mut mb_adv = gather(advantages, 1, mb);
            if p.norm_adv {
                normalise_in_place(&mut mb_adv);
            }
            let terms = minibatch_loss(&state.model, mb, mb_adv);
            state.model =
                optimise(state.model, &mut state.optimizer, terms, learning_rate, p.max_grad_norm, &mut stats);
        }
    }
    (state, stats)
}

/// Per-environment episode bookkeeping, and what one rollout's episodes and rewards were.
pub(crate) struct Episodes {
    returns: Vec<f64>,
    lengths: Vec<u32>,
    done_returns: Vec<f64>,
    done_lengths: Vec<f64>,
    term_sums: [f64; 4],
    steps: usize,
}

impl Episodes {
    pub(crate) fn new(envs: usize) -> Episodes {
        Episodes {
            returns: vec![0.0; envs],
            lengths: vec![0; envs],
            done_returns: Vec::new(),
            done_lengths: Vec::new(),
            term_sums: [0.0; 4],
            steps: 0,
        }
    }

    /// Forgets the previous rollout's statistics (not the episodes under way).
    pub(crate) fn start_rollout(&mut self) {
        self.done_returns.clear();
        self.done_lengths.clear();
        self.term_sums = [0.0; 4];
        self.steps = 0;
    }

    /// Records an episode that ended elsewhere (in an actor process).
    pub(crate) fn record_finished(&mut self, episode_return: f64, length: f64) {
        self.done_returns.push(episode_return);
        self.done_lengths.push(length);
    }

    /// Adds per-step sums of the reward terms over `steps` steps collected elsewhere.
    pub(crate) fn add_term_sums(&mut self, sums: [f64; 4], steps: usize) {
        for (sum, x) in self.term_sums.iter_mut().zip(sums) {
            *sum += x;
        }
        self.steps += steps;
    }

    /// Records one batch step and writes 1 into `dones` where an episode ended, else 0.
    pub(crate) fn record(
        &mut self,
        reward: &[f32],
        terms: &[RewardTerms],
        terminated: &[u8],
        truncated: &[u8],
        dones: &mut [u8],
    ) {
        for e in 0..reward.len() {
            let t = &terms[e];
            for (sum, x) in self.term_sums.iter_mut().zip([t.visibility, t.safe_distance, t.occlusion, t.collision]) {
                *sum += x as f64;
            }
            self.returns[e] += reward[e] as f64;
            self.lengths[e] += 1;
            self.steps += 1;
            dones[e] = terminated[e] | truncated[e];
            if dones[e] == 1 {
                self.done_returns.push(self.returns[e]);
                self.done_lengths.push(self.lengths[e] as f64);
                (self.returns[e], self.lengths[e]) = (0.0, 0);
            }
        }
    }
}

/// Loss statistics summed over the minibatches of an epoch.
#[derive(Default)]
pub struct EpochStats {
    sums: [f64; 5],
    count: usize,
}

impl EpochStats {
    fn add(&mut self, terms: LossTerms, grad_norm: f64) {
        let values = [
            terms.policy.into_scalar::<f32>() as f64,
            terms.value.into_scalar::<f32>() as f64,
            terms.approx_kl.into_scalar::<f32>() as f64,
            terms.clipfrac.into_scalar::<f32>() as f64,
            grad_norm,
        ];
        for (sum, x) in self.sums.iter_mut().zip(values) {
            *sum += x;
        }
        self.count += 1;
    }

    fn mean(&self, i: usize) -> f64 {
        self.sums[i] / self.count.max(1) as f64
    }
}

/// One optimiser step on `terms.total`: backward, global gradient-norm clip, Adam; the loss
/// statistics go into `stats`.
pub(crate) fn optimise<M: Module>(
    model: M,
    optimizer: &mut ModuleOptimizer,
    terms: LossTerms,
    learning_rate: f64,
    max_grad_norm: f64,
    stats: &mut EpochStats,
) -> M {
    let mut grads = GradientsParams::from_grads(terms.total.backward(), &model);
    let norm = clip_grad_norm(&model, &mut grads, max_grad_norm);
    let model = optimizer.step(learning_rate, model, grads);
    stats.add(terms, norm);
    model
}

/// The rows `indices` of `src`, rows of `width` floats.
pub(crate) fn gather(src: &[f32], width: usize, indices: &[usize]) -> Vec<f32> {
    indices.iter().flat_map(|&i| src[i * width..(i + 1) * width].iter().copied()).collect()
}

/// The log line of an update.
pub(crate) fn update_log<M>(
    state: &RunState<M>,
    learning_rate: f64,
    episodes: &Episodes,
    stats: &EpochStats,
    entropy: f64,
) -> UpdateLog {
    let mean = |xs: &[f64]| (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64);
    UpdateLog {
        update: state.updates_done,
        global_step: state.global_step,
        mean_return: mean(&episodes.done_returns),
        mean_length: mean(&episodes.done_lengths),
        episodes: episodes.done_returns.len(),
        learning_rate,
        policy_loss: stats.mean(0),
        value_loss: stats.mean(1),
        entropy,
        approx_kl: stats.mean(2),
        clipfrac: stats.mean(3),
        grad_norm: stats.mean(4),
        reward_terms: episodes.term_sums.map(|x| x / episodes.steps.max(1) as f64),
    }
}

/// Subtracts the mean and divides by the standard deviation (plus 1e-8).
pub fn normalise_in_place(x: &mut [f32]) {
    let n = x.len() as f64;
    let mean = x.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    let std = var.sqrt() + 1e-8;
    for v in x.iter_mut() {
        *v = ((*v as f64 - mean) / std) as f32;
    }
}
