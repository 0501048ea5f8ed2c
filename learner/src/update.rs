//! One PPO update for either network: epochs x minibatches over an assembled [`Batch`], each
//! minibatch's loss built by the network's [`Learnable::minibatch_loss`], one optimiser step per
//! minibatch. Also what a run carries ([`RunState`]) and what an update reports ([`UpdateLog`]).

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use nets::model::{NetConfigError, PolicyOutput, gaussian_entropy, gaussian_log_prob};
use nets::normalize::RunningMeanStd;
use nets::policy::{ActorCritic, clip_grad_norm};
use nets::{CnnActorCritic, MlpActorCritic, Stage, TrainConfig};
use rand::seq::SliceRandom;
use rand_pcg::Pcg64;
use sim::ACTION_LEN;
use sim::obs::{PROPRIO_LEN, TEACHER_LEN};

use crate::loss::{AnchorInputs, DistillInputs, LossCoefficients, LossInputs, LossTerms, ppo_loss};

/// Everything a run carries from update to update, and what a checkpoint holds.
pub struct RunState<M> {
    /// The network, on the training (autodiff) device.
    pub model: M,
    /// Adam's state.
    pub optimizer: ModuleOptimizer,
    /// Statistics of the normalised observation features ([`nets::Stage::normalised_features`]).
    pub obs_rms: RunningMeanStd,
    /// Statistics of the discounted return, which rewards are divided by (one feature): merged
    /// from every actor's chunks for the teacher, the teacher's own for the student
    /// ([`nets::Stage::learns_reward_scale`]).
    pub return_rms: RunningMeanStd,
    /// Environment steps taken so far, over all environments.
    pub global_step: u64,
    /// Updates done so far.
    pub updates_done: usize,
}

impl<M: Learnable> RunState<M> {
    /// A fresh run: initial weights from the run seed on `device` (with autodiff), empty
    /// statistics.
    pub fn init(config: &TrainConfig, device: &Device) -> Result<RunState<M>, nets::model::NetConfigError> {
        Ok(RunState {
            model: nets::model::seeded_init(device, config.run.seed, || M::init(config, device))?,
            optimizer: adam(config),
            obs_rms: RunningMeanStd::new(M::STAGE.normalised_features()),
            return_rms: RunningMeanStd::new(1),
            global_step: 0,
            updates_done: 0,
        })
    }
}

/// Adam as the config asks.
pub fn adam(config: &TrainConfig) -> ModuleOptimizer {
    AdamConfig::new().with_epsilon(config.ppo.adam_epsilon as f32).init()
}

/// What one update reports.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct UpdateLog {
    /// Updates done, this one included.
    pub update: usize,
    /// Environment steps so far.
    pub global_step: u64,
    /// Mean undiscounted, unscaled return of the episodes that ended in this batch.
    pub mean_return: Option<f64>,
    /// Mean length of those episodes, in control steps.
    pub mean_length: Option<f64>,
    /// How many episodes ended in this batch.
    pub episodes: usize,
    /// Learning rate used.
    pub learning_rate: f64,
    /// Mean policy loss over the minibatches of the last epoch.
    pub policy_loss: f64,
    /// Mean value loss over the minibatches of the last epoch.
    pub value_loss: f64,
    /// Mean distillation loss (unweighted) over the minibatches of the last epoch; None without
    /// the term.
    pub distill_loss: Option<f64>,
    /// Mean anchor loss (unweighted) over the minibatches of the last epoch; None without the
    /// anchor.
    pub anchor_loss: Option<f64>,
    /// The student's schedule at this update: ε of the chunks collected for it, the weights of
    /// the distillation term, of the policy gradient and of the anchor (None for a teacher).
    pub schedule: Option<Schedule>,
    /// Policy entropy.
    pub entropy: f64,
    /// Mean approximate KL over the last epoch.
    pub approx_kl: f64,
    /// Mean clip fraction over the last epoch.
    pub clipfrac: f64,
    /// Mean global gradient norm before clipping.
    pub grad_norm: f64,
    /// Optimiser steps taken: `ppo.update_epochs` x `ppo.num_minibatches`, fewer where
    /// `ppo.target_kl` stopped the update early.
    pub minibatch_steps: usize,
    /// Per-step means of the reward terms over the batch: visibility, safe distance, occlusion, collision.
    pub reward_terms: [f64; 4],
    /// The variant PPO's importance weights over the batch (None for plain PPO).
    pub is_weight: Option<WeightStats>,
    /// Set when the update was discarded (the parameters and optimiser kept as before), and why.
    pub discarded: Option<NonFinite>,
    /// The learner process that made it: 0 for a run's first, one more for each restart.
    pub generation: u32,
}

/// A student's schedule at one update ([`TrainConfig::eps_at`] and the rest).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Schedule {
    /// Whether the update is past the hand-over to reinforcement learning.
    pub fine_tuning: bool,
    /// ε of the actors collecting for it.
    pub eps: f64,
    /// The distillation term's weight.
    pub distill_weight: f64,
    /// The policy gradient's coefficient.
    pub policy_gradient: f64,
    /// The anchor's weight.
    pub anchor_weight: f64,
}

impl Schedule {
    /// The schedule of `config`'s student at update `update`.
    pub fn at(config: &TrainConfig, update: usize) -> Schedule {
        Schedule {
            fine_tuning: config.fine_tuning_at(update),
            eps: config.eps_at(update),
            distill_weight: config.distill_weight_at(update),
            policy_gradient: config.policy_gradient_at(update),
            anchor_weight: config.anchor_weight_at(update),
        }
    }
}

/// Statistics of a batch's clipped importance weights.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct WeightStats {
    /// Mean weight.
    pub mean: f64,
    /// Largest weight.
    pub max: f64,
    /// Share of the samples whose weight was clipped at `student.is_weight_max`.
    pub clipped: f64,
}

impl WeightStats {
    /// The statistics of `weights` clipped at `clip`, or None for no weights.
    pub fn of(weights: &[f32], clip: f64) -> Option<WeightStats> {
        if weights.is_empty() {
            return None;
        }
        let n = weights.len() as f64;
        let clip = clip as f32;
        Some(WeightStats {
            mean: weights.iter().map(|&w| f64::from(w)).sum::<f64>() / n,
            max: weights.iter().fold(0.0f32, |m, &w| m.max(w)).into(),
            clipped: weights.iter().filter(|&&w| w >= clip).count() as f64 / n,
        })
    }
}

/// One update's training samples, flat and sample-major, assembled from whole chunks; the
/// fields of the other stage stay empty.
#[derive(Default)]
pub struct Batch {
    /// State observations normalised as the teacher's, `[samples, TEACHER_LEN]`: the teacher's
    /// input, and the student's state critic's.
    pub state: Vec<f32>,
    /// Depth images, `[samples, pixels]` (student stage).
    pub depth: Vec<f32>,
    /// Normalised proprioception, `[samples, PROPRIO_LEN]` (student stage).
    pub proprio: Vec<f32>,
    /// Executed actions, `[samples, ACTION_LEN]`.
    pub actions: Vec<f32>,
    /// Log-probabilities of the actions under the policy that acted (π_θk).
    pub logp_behavior: Vec<f32>,
    /// The trained policy's values at collection, for value clipping.
    pub values_old: Vec<f32>,
    /// GAE advantages.
    pub advantages: Vec<f32>,
    /// Returns (advantages + the values they were computed from).
    pub returns: Vec<f32>,
    /// The variant PPO's clipped importance weights (Eq. 6); empty otherwise.
    pub is_weight: Vec<f32>,
    /// The teacher's mean actions, `[samples, ACTION_LEN]`, for the distillation term; empty
    /// without it.
    pub teacher_means: Vec<f32>,
    /// The teacher's log standard deviations, `[samples, ACTION_LEN]`; empty as `teacher_means`.
    pub teacher_log_std: Vec<f32>,
}

impl Batch {
    /// Samples in the batch.
    pub fn samples(&self) -> usize {
        self.advantages.len()
    }

    /// Empties it, keeping its memory.
    pub fn clear(&mut self) {
        for v in [
            &mut self.state,
            &mut self.depth,
            &mut self.proprio,
            &mut self.actions,
            &mut self.logp_behavior,
            &mut self.values_old,
            &mut self.advantages,
            &mut self.returns,
            &mut self.is_weight,
            &mut self.teacher_means,
            &mut self.teacher_log_std,
        ] {
            v.clear();
        }
    }
}

/// What a network makes of a minibatch.
pub struct Evaluated {
    /// The log-densities of the minibatch's actions, `[batch]`.
    pub logp: Tensor<1>,
    /// Its values, `[batch]`.
    pub values: Tensor<1>,
    /// Its mean actions, `[batch, ACTION_LEN]`.
    pub means: Tensor<2>,
}

/// A network the learner trains: how it reads a minibatch of the batch.
pub trait Learnable: ActorCritic {
    /// Its outputs and the log-densities of the minibatch's actions, for rows `mb` of `batch`.
    fn evaluate(&self, batch: &Batch, mb: &[usize], device: &Device) -> Evaluated;

    /// Its state-independent log standard deviation.
    fn log_std(&self) -> Tensor<1>;

    /// A fresh network made ready to learn from `teacher`: a student's state critic becomes a
    /// copy of the teacher's value function where `config` says so; anything else stays.
    fn start_from_teacher(self, teacher: &MlpActorCritic, config: &TrainConfig) -> Result<Self, NetConfigError>;
}

impl Learnable for MlpActorCritic {
    fn evaluate(&self, batch: &Batch, mb: &[usize], device: &Device) -> Evaluated {
        let out = self.forward(tensor2(gather(&batch.state, TEACHER_LEN, mb), TEACHER_LEN, device));
        evaluated(out, self.log_std.val(), batch, mb, device)
    }

    fn log_std(&self) -> Tensor<1> {
        self.log_std.val()
    }

    fn start_from_teacher(self, _teacher: &MlpActorCritic, _config: &TrainConfig) -> Result<Self, NetConfigError> {
        Ok(self)
    }
}

impl Learnable for CnnActorCritic {
    fn evaluate(&self, batch: &Batch, mb: &[usize], device: &Device) -> Evaluated {
        let [height, width] = self.image();
        let depth = gather(&batch.depth, height * width, mb);
        let depth = Tensor::from_data(TensorData::new(depth, [mb.len(), 1, height, width]), device);
        let state = self.reads_state().then(|| tensor2(gather(&batch.state, TEACHER_LEN, mb), TEACHER_LEN, device));
        let out = self.forward(depth, tensor2(gather(&batch.proprio, PROPRIO_LEN, mb), PROPRIO_LEN, device), state);
        evaluated(out, self.log_std.val(), batch, mb, device)
    }

    fn log_std(&self) -> Tensor<1> {
        self.log_std.val()
    }

    fn start_from_teacher(self, teacher: &MlpActorCritic, config: &TrainConfig) -> Result<Self, NetConfigError> {
        if config.model.student.critic_from_teacher { self.with_teacher_critic(teacher) } else { Ok(self) }
    }
}

/// A network's outputs on rows `mb` of `batch`, with the log-densities of their actions.
fn evaluated(out: PolicyOutput, log_std: Tensor<1>, batch: &Batch, mb: &[usize], device: &Device) -> Evaluated {
    let actions = tensor2(gather(&batch.actions, ACTION_LEN, mb), ACTION_LEN, device);
    Evaluated { logp: gaussian_log_prob(out.mean.clone(), log_std, actions), values: out.value, means: out.mean }
}

/// Why an update was discarded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NonFinite {
    /// A minibatch's loss, or a statistic of it, was NaN or infinite.
    Loss,
    /// A minibatch's gradient norm was NaN or infinite.
    Gradient,
    /// The parameters after the update held a NaN or an infinity.
    Parameters,
}

impl std::fmt::Display for NonFinite {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            NonFinite::Loss => "a non-finite loss",
            NonFinite::Gradient => "a non-finite gradient",
            NonFinite::Parameters => "non-finite parameters",
        })
    }
}

/// PPO's epochs x minibatches over one batch, on `device` (with autodiff): each epoch shuffles
/// the samples, each minibatch (samples / `ppo.num_minibatches`; a remainder is left out) gets
/// its advantages, normalised if the config says so, its loss (with the importance weights and
/// the dual clip when the batch has weights) and one optimiser step. With `ppo.target_kl`, the
/// first minibatch whose approximate KL exceeds it ends the update before its step. The
/// statistics are the last epoch's (of the minibatches it stepped). An update that meets a
/// non-finite loss or gradient, or leaves non-finite parameters, is discarded whole: the state
/// comes back with the parameters and the optimiser as they were, and the reason. A fine-tuning
/// student's `anchor` (its policy at the hand-over) gives the anchor term its means, one forward
/// pass over the batch per update.
pub fn ppo_update<M: Learnable>(
    config: &TrainConfig,
    state: RunState<M>,
    batch: &Batch,
    anchor: Option<&M>,
    learning_rate: f64,
    rng: &mut Pcg64,
    device: &Device,
) -> (RunState<M>, Result<EpochStats, NonFinite>) {
    let anchored = anchor.filter(|_| config.anchor_weight_at(state.updates_done) > 0.0);
    let anchor_means = anchored.map_or_else(Vec::new, |anchor| anchor_means(config, anchor, batch, device));
    // Parameters and optimiser state are reference-counted tensors: keeping them is cheap.
    let (model, optimizer) = (state.model.clone(), state.optimizer.clone());
    let (mut state, outcome) = try_update(config, state, batch, &anchor_means, learning_rate, rng, device);
    let outcome = outcome.and_then(|stats| {
        let finite = nets::snapshot::is_finite(&state.model, &state.obs_rms, &state.return_rms);
        if finite { Ok(stats) } else { Err(NonFinite::Parameters) }
    });
    if outcome.is_err() {
        (state.model, state.optimizer) = (model, optimizer);
    }
    (state, outcome)
}

/// `anchor`'s mean actions at every sample of `batch`, a minibatch's worth at a time, outside the
/// autodiff graph.
fn anchor_means<M: Learnable>(config: &TrainConfig, anchor: &M, batch: &Batch, device: &Device) -> Vec<f32> {
    let rows: Vec<usize> = (0..batch.samples()).collect();
    let minibatch = (batch.samples() / config.ppo.num_minibatches).max(1);
    rows.chunks(minibatch)
        .flat_map(|mb| {
            let means = anchor.evaluate(batch, mb, device).means.detach();
            means.into_data().try_into_vec::<f32>().expect("float tensors hold f32")
        })
        .collect()
}

/// The update itself; `anchor_means` are the hand-over policy's means at every sample of the
/// batch (`[samples, ACTION_LEN]`), or empty for no anchor.
fn try_update<M: Learnable>(
    config: &TrainConfig,
    mut state: RunState<M>,
    batch: &Batch,
    anchor_means: &[f32],
    learning_rate: f64,
    rng: &mut Pcg64,
    device: &Device,
) -> (RunState<M>, Result<EpochStats, NonFinite>) {
    let p = &config.ppo;
    // A batch with importance weights is the variant PPO's, whose teacher-executed samples need
    // the dual clip.
    let variant = !batch.is_weight.is_empty();
    let student = M::STAGE == Stage::Student;
    let coefficients = LossCoefficients {
        clip_coef: p.clip_coef,
        dual_clip: if variant { config.student.dual_clip } else { 0.0 },
        clip_vloss: p.clip_vloss,
        ent_coef: p.ent_coef,
        vf_coef: p.vf_coef,
        policy_gradient: if student { config.policy_gradient_at(state.updates_done) } else { 1.0 },
    };
    let anchor_weight = config.anchor_weight_at(state.updates_done);
    // A batch with the teacher's actions is a distilling student's; a weight of 0 (at this
    // update of its schedule) leaves the term out, and the loss as without it.
    let distill_weight = config.distill_weight_at(state.updates_done);
    let distills = !batch.teacher_means.is_empty() && distill_weight > 0.0;
    let samples = batch.samples();
    let minibatch = (samples / p.num_minibatches).max(1);
    let mut indices: Vec<usize> = (0..samples).collect();
    let mut stats = EpochStats::default();
    let (mut steps, mut stopped) = (0, false);
    for _epoch in 0..p.update_epochs {
        indices.shuffle(rng);
        let mut epoch = EpochStats::default();
        for mb in indices.chunks_exact(minibatch) {
            let mut advantages = gather(&batch.advantages, 1, mb);
            if p.norm_adv {
                normalise_in_place(&mut advantages);
            }
            let Evaluated { logp, values, means } = state.model.evaluate(batch, mb, device);
            let anchor = (!anchor_means.is_empty()).then(|| AnchorInputs {
                weight: anchor_weight,
                means: means.clone(),
                anchor_means: tensor2(gather(anchor_means, ACTION_LEN, mb), ACTION_LEN, device),
            });
            let distill = distills.then(|| DistillInputs {
                kind: config.student.distill_loss,
                weight: distill_weight,
                means,
                log_std: state.model.log_std(),
                teacher_means: tensor2(gather(&batch.teacher_means, ACTION_LEN, mb), ACTION_LEN, device),
                teacher_log_std: tensor2(gather(&batch.teacher_log_std, ACTION_LEN, mb), ACTION_LEN, device),
            });
            let terms = ppo_loss(
                &coefficients,
                LossInputs {
                    logp,
                    logp_behavior: tensor1(gather(&batch.logp_behavior, 1, mb), device),
                    advantages: tensor1(advantages, device),
                    values,
                    values_old: tensor1(gather(&batch.values_old, 1, mb), device),
                    returns: tensor1(gather(&batch.returns, 1, mb), device),
                    entropy: gaussian_entropy(state.model.log_std()),
                    is_weight: (!batch.is_weight.is_empty()).then(|| tensor1(gather(&batch.is_weight, 1, mb), device)),
                    distill,
                    anchor,
                },
            );
            stopped =
                p.target_kl.is_some_and(|target| f64::from(terms.approx_kl.clone().into_scalar::<f32>()) > target);
            if stopped {
                break;
            }
            steps += 1;
            let stepped =
                optimise(state.model, &mut state.optimizer, terms, learning_rate, p.max_grad_norm, &mut epoch);
            match stepped {
                Ok(model) => state.model = model,
                Err((model, why)) => {
                    state.model = model;
                    return (state, Err(why));
                }
            }
        }
        // An epoch stopped before its first step leaves the previous epoch's statistics.
        if epoch.count > 0 {
            stats = epoch;
        }
        if stopped {
            break;
        }
    }
    stats.distills = distills;
    stats.anchored = !anchor_means.is_empty();
    stats.steps = steps;
    (state, Ok(stats))
}

/// Loss statistics summed over the minibatches of an epoch.
#[derive(Default)]
pub struct EpochStats {
    sums: [f64; 7],
    count: usize,
    /// Optimiser steps of the whole update.
    steps: usize,
    /// Whether the loss had the distillation term.
    distills: bool,
    /// Whether the loss had the anchor.
    anchored: bool,
}

impl EpochStats {
    /// Adds a minibatch's statistics; false, adding nothing, if one is not finite.
    fn add(&mut self, terms: LossTerms, grad_norm: f64) -> bool {
        let values = [
            terms.policy.into_scalar::<f32>() as f64,
            terms.value.into_scalar::<f32>() as f64,
            terms.approx_kl.into_scalar::<f32>() as f64,
            terms.clipfrac.into_scalar::<f32>() as f64,
            grad_norm,
            terms.distill.into_scalar::<f32>() as f64,
            terms.anchor.into_scalar::<f32>() as f64,
        ];
        if !values.iter().all(|x| x.is_finite()) {
            return false;
        }
        for (sum, x) in self.sums.iter_mut().zip(values) {
            *sum += x;
        }
        self.count += 1;
        true
    }

    fn mean(&self, i: usize) -> f64 {
        self.sums[i] / self.count.max(1) as f64
    }
}

/// One optimiser step on `terms.total`: backward, global gradient-norm clip, Adam; the loss
/// statistics go into `stats`. A non-finite gradient norm stops before the step (Adam's moments
/// would take it up), and a non-finite loss statistic after it; the caller then restores both.
fn optimise<M: Module>(
    model: M,
    optimizer: &mut ModuleOptimizer,
    terms: LossTerms,
    learning_rate: f64,
    max_grad_norm: f64,
    stats: &mut EpochStats,
) -> Result<M, (M, NonFinite)> {
    let mut grads = GradientsParams::from_grads(terms.total.backward(), &model);
    let norm = clip_grad_norm(&model, &mut grads, max_grad_norm);
    if !norm.is_finite() {
        return Err((model, NonFinite::Gradient));
    }
    let model = optimizer.step(learning_rate, model, grads);
    if !stats.add(terms, norm) {
        return Err((model, NonFinite::Loss));
    }
    Ok(model)
}

/// Episodes and reward terms of the chunks that went into one batch.
#[derive(Default)]
pub struct EpisodeLog {
    returns: Vec<f64>,
    lengths: Vec<f64>,
    term_sums: [f64; 4],
    steps: usize,
}

impl EpisodeLog {
    /// Records an episode that ended in an actor.
    pub fn record_finished(&mut self, episode_return: f64, length: f64) {
        self.returns.push(episode_return);
        self.lengths.push(length);
    }

    /// Adds per-step sums of the reward terms over `steps` steps.
    pub fn add_term_sums(&mut self, sums: [f64; 4], steps: usize) {
        for (sum, x) in self.term_sums.iter_mut().zip(sums) {
            *sum += x;
        }
        self.steps += steps;
    }

    /// The log line of an update that trained `state` on these episodes.
    pub fn update_log<M: Learnable>(&self, state: &RunState<M>, learning_rate: f64, stats: &EpochStats) -> UpdateLog {
        let mean = |xs: &[f64]| (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64);
        UpdateLog {
            update: state.updates_done,
            global_step: state.global_step,
            mean_return: mean(&self.returns),
            mean_length: mean(&self.lengths),
            episodes: self.returns.len(),
            learning_rate,
            policy_loss: stats.mean(0),
            value_loss: stats.mean(1),
            distill_loss: stats.distills.then(|| stats.mean(5)),
            anchor_loss: stats.anchored.then(|| stats.mean(6)),
            schedule: None,
            entropy: gaussian_entropy(state.model.log_std()).into_scalar::<f32>() as f64,
            approx_kl: stats.mean(2),
            clipfrac: stats.mean(3),
            grad_norm: stats.mean(4),
            minibatch_steps: stats.steps,
            reward_terms: self.term_sums.map(|x| x / self.steps.max(1) as f64),
            is_weight: None,
            discarded: None,
            generation: 0,
        }
    }
}

fn tensor1(data: Vec<f32>, device: &Device) -> Tensor<1> {
    let n = data.len();
    Tensor::from_data(TensorData::new(data, [n]), device)
}

fn tensor2(data: Vec<f32>, cols: usize, device: &Device) -> Tensor<2> {
    let rows = data.len() / cols;
    Tensor::from_data(TensorData::new(data, [rows, cols]), device)
}

/// The rows `indices` of `src`, rows of `width` floats.
fn gather(src: &[f32], width: usize, indices: &[usize]) -> Vec<f32> {
    indices.iter().flat_map(|&i| src[i * width..(i + 1) * width].iter().copied()).collect()
}

/// Subtracts the mean and divides by the standard deviation (plus 1e-8).
fn normalise_in_place(x: &mut [f32]) {
    let n = x.len() as f64;
    let mean = x.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    let std = var.sqrt() + 1e-8;
    for v in x.iter_mut() {
        *v = ((*v as f64 - mean) / std) as f32;
    }
}
