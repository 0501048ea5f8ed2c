//! The student stage: the depth-based CNN policy trained with the paper's variant PPO
//! (Algorithm 1) under a frozen teacher, or with standard PPO as the paper's baseline.
//!
//! Per step, each environment executes the teacher's action with probability ε, else the
//! student's. Stored per sample: the student's behaviour log-probability `logp_behavior`
//! (π_θk(a|s)), the teacher's `logp_teacher` (π_ξ(a|s)) and the teacher's value V_ξ(s).
//! Advantages come from V_ξ (line 10); the policy maximises the importance-weighted clipped
//! surrogate of Eq. 6 with `is_weight` = π_θk / π_ξ held constant and clipped; V_φ is fitted to
//! the returns (Eq. 7).

use std::ops::ControlFlow;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use shared::nets::{ACTION_DIM, CnnActorCritic, MlpActorCritic, gaussian_entropy, gaussian_log_prob};
use shared::obs::{PROPRIO_LEN, TEACHER_LEN};
use shared::{ObsBuffers, RewardTerms, SimModel, StepBuffers, VecEnv};

use crate::config::{BehaviorDensity, StudentAlgorithm, TrainConfig};
use crate::gae::gae;
use crate::loss::{LossInputs, ppo_loss};
use crate::normalize::{RewardScaler, RunningMeanStd};
use crate::policy::{log_prob, sample};
use crate::train::{
    Episodes, EpochStats, RunState, TrainError, UpdateLog, adam, gather, hover_action, loss_coefficients, ppo_epochs,
    tensor1, tensor2, to_vec, update_log,
};

/// A student run's state.
pub type StudentState = RunState<CnnActorCritic>;

/// The frozen teacher: its network (without autodiff) and the observation statistics it was
/// trained with.
pub struct Teacher {
    /// The teacher's network.
    pub model: MlpActorCritic,
    /// The teacher's observation statistics, frozen.
    pub obs_rms: RunningMeanStd,
    /// Whether the teacher normalised its observations.
    pub normalize_obs: bool,
}

/// The student's network for `config`'s camera.
pub fn init_network(config: &TrainConfig, device: &Device) -> Result<CnnActorCritic, TrainError> {
    let camera = &config.sim.camera;
    let bias = hover_action(config)?;
    Ok(config.model.student.init(camera.height_px as usize, camera.width_px as usize, PROPRIO_LEN, &bias, device)?)
}

/// A fresh student: initial weights from the run seed, empty statistics.
pub fn init_student(config: &TrainConfig, device: &Device) -> Result<StudentState, TrainError> {
    device.seed(config.run.seed);
    Ok(RunState {
        model: init_network(config, device)?,
        optimizer: adam(config),
        obs_rms: RunningMeanStd::new(PROPRIO_LEN),
        reward_scaler: RewardScaler::new(config.ppo.num_envs, config.ppo.gamma),
        global_step: 0,
        updates_done: 0,
    })
}

/// Host-side rollout storage, step-major.
struct Rollout {
    depth: Vec<f32>,
    proprio: Vec<f32>,
    actions: Vec<f32>,
    logp_behavior: Vec<f32>,
    logp_teacher: Vec<f32>,
    values: Vec<f32>,
    values_student: Vec<f32>,
    rewards: Vec<f32>,
    dones: Vec<u8>,
}

/// One update's student samples, flat and sample-major.
pub struct StudentBatch<'a> {
    /// Depth images, `[samples, pixels]`.
    pub depth: &'a [f32],
    /// Normalised proprioception, `[samples, PROPRIO_LEN]`.
    pub proprio: &'a [f32],
    /// Executed actions, `[samples, ACTION_DIM]`.
    pub actions: &'a [f32],
    /// The student's behaviour log-probabilities (π_θk).
    pub logp_behavior: &'a [f32],
    /// The student's own values at collection (for value clipping).
    pub values_student: &'a [f32],
    /// Advantages (from V_ξ in the variant PPO).
    pub advantages: &'a [f32],
    /// Returns.
    pub returns: &'a [f32],
    /// The clipped importance weights of Eq. 6; `None` for the PPO baseline.
    pub is_weight: Option<&'a [f32]>,
}

/// The clipped importance weight of one sample (Eq. 6; the weight is held constant): π_θk / π_ξ,
/// or π_θk over the true behaviour density with [`BehaviorDensity::Mixture`].
pub fn is_weight(config: &TrainConfig, eps: f64, logp_behavior: f32, logp_teacher: f32) -> f32 {
    let s = &config.student;
    let w = match s.behavior_density {
        BehaviorDensity::Teacher => ((logp_behavior - logp_teacher) as f64).exp(),
        BehaviorDensity::Mixture => {
            let (pb, pt) = ((logp_behavior as f64).exp(), (logp_teacher as f64).exp());
            pb / (eps * pt + (1.0 - eps) * pb).max(f64::MIN_POSITIVE)
        }
    };
    w.min(s.is_weight_max) as f32
}

/// PPO's (or the variant PPO's) epochs x minibatches over one student batch, on `device` (with
/// autodiff); the minibatch size is the batch's samples divided by `ppo.num_minibatches`.
pub fn update_student(
    config: &TrainConfig,
    state: StudentState,
    batch: StudentBatch<'_>,
    learning_rate: f64,
    rng: &mut Pcg64,
    device: &Device,
) -> (StudentState, EpochStats) {
    let (height, width) = (config.sim.camera.height_px as usize, config.sim.camera.width_px as usize);
    let pixels = height * width;
    let coefficients = loss_coefficients(config);
    ppo_epochs(config, state, batch.advantages, learning_rate, rng, |model, mb, advantages| {
        let gather = |src: &[f32], width: usize| gather(src, width, mb);
        let depth =
            Tensor::from_data(TensorData::new(gather(batch.depth, pixels), [mb.len(), 1, height, width]), device);
        let out = model.forward(depth, tensor2(gather(batch.proprio, PROPRIO_LEN), PROPRIO_LEN, device));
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
                logp_behavior: tensor1(gather(batch.logp_behavior, 1), device),
                advantages: tensor1(advantages, device),
                values: out.value,
                values_old: tensor1(gather(batch.values_student, 1), device),
                returns: tensor1(gather(batch.returns, 1), device),
                entropy: gaussian_entropy(log_std),
                is_weight: batch.is_weight.map(|w| tensor1(gather(w, 1), device)),
            },
        )
    })
}

/// Trains the student; `teacher` is required for [`StudentAlgorithm::VariantPpo`].
pub fn train_student(
    config: &TrainConfig,
    mut state: StudentState,
    teacher: Option<&Teacher>,
    device: &Device,
    mut on_update: impl FnMut(&UpdateLog, &StudentState) -> ControlFlow<()>,
) -> Result<StudentState, TrainError> {
    let p = &config.ppo;
    let s = &config.student;
    let variant = s.algorithm == StudentAlgorithm::VariantPpo;
    let teacher = if variant { Some(teacher.ok_or(TrainError::NoTeacher)?) } else { None };
    let (n, steps) = (p.num_envs, p.num_steps);
    let sim = SimModel::new(config.sim.clone())?;
    let pixels = sim.camera.pixels();
    let (height, width) = (sim.camera.height, sim.camera.width);
    let mut envs = VecEnv::new(sim, n, config.run.seed);
    let mut rng = Pcg64::seed_from_u64(config.run.seed ^ 0x5bd1_e995 ^ state.updates_done as u64);
    let plain = Device::flex();

    let teacher_len = if variant { n * TEACHER_LEN } else { 0 };
    let (mut teacher_obs, mut final_teacher) = (vec![0.0f32; teacher_len], vec![0.0f32; teacher_len]);
    let (mut proprio, mut final_proprio) = (vec![0.0f32; n * PROPRIO_LEN], vec![0.0f32; n * PROPRIO_LEN]);
    let (mut depth, mut final_depth) = (vec![0.0f32; n * pixels], vec![0.0f32; n * pixels]);
    let mut teacher_norm = vec![0.0f32; teacher_len];
    let mut proprio_norm = vec![0.0f32; n * PROPRIO_LEN];
    let (mut reward, mut terms) = (vec![0.0f32; n], vec![RewardTerms::default(); n]);
    let (mut terminated, mut truncated) = (vec![0u8; n], vec![0u8; n]);
    let (mut actions, mut logp_s) = (vec![0.0f32; n * ACTION_DIM], vec![0.0f32; n]);
    let (mut teacher_actions, mut logp_scratch) = (vec![0.0f32; n * ACTION_DIM], vec![0.0f32; n]);
    let mut episodes = Episodes::new(n);
    envs.observe(ObsBuffers { teacher: &mut teacher_obs, proprio: &mut proprio, depth: &mut depth })?;
    let mut r = Rollout {
        depth: vec![0.0; steps * n * pixels],
        proprio: vec![0.0; steps * n * PROPRIO_LEN],
        actions: vec![0.0; steps * n * ACTION_DIM],
        logp_behavior: vec![0.0; steps * n],
        logp_teacher: vec![0.0; steps * n],
        values: vec![0.0; steps * n],
        values_student: vec![0.0; steps * n],
        rewards: vec![0.0; steps * n],
        dones: vec![0; steps * n],
    };
    let teacher_log_std = teacher.map(|t| to_vec(t.model.log_std.val())).unwrap_or_default();
    let normalise_teacher = |raw: &[f32], out: &mut [f32]| {
        if let Some(t) = teacher {
            if t.normalize_obs { t.obs_rms.normalise(raw, out) } else { out.copy_from_slice(raw) }
        }
    };
    let normalise_proprio = |rms: &RunningMeanStd, raw: &[f32], out: &mut [f32]| {
        if p.normalize_obs { rms.normalise(raw, out) } else { out.copy_from_slice(raw) }
    };
    let student_forward = |model: &CnnActorCritic, depth: &[f32], proprio: &[f32], rows: usize, device: &Device| {
        model.forward(
            Tensor::from_data(TensorData::new(depth.to_vec(), [rows, 1, height, width]), device),
            tensor2(proprio.to_vec(), PROPRIO_LEN, device),
        )
    };

    for update in state.updates_done..config.num_updates() {
        let frac = 1.0 - update as f64 / config.num_updates() as f64;
        let learning_rate = if p.anneal_lr { p.learning_rate * frac } else { p.learning_rate };
        let eps = if variant { config.eps_at(update) } else { 0.0 };

        let policy = state.model.valid();
        let log_std = to_vec(policy.log_std.val());
        episodes.start_rollout();
        for step in 0..steps {
            if p.normalize_obs {
                state.obs_rms.update(&proprio);
            }
            normalise_proprio(&state.obs_rms, &proprio, &mut proprio_norm);
            let out = student_forward(&policy, &depth, &proprio_norm, n, &plain);
            let (means, values_s) = (to_vec(out.mean), to_vec(out.value));
            sample(&means, &log_std, &mut rng, &mut actions, &mut logp_s);
            let at = step * n;
            if let Some(t) = teacher {
                normalise_teacher(&teacher_obs, &mut teacher_norm);
                let out = t.model.forward(tensor2(teacher_norm.clone(), TEACHER_LEN, &plain));
                let (t_means, t_values) = (to_vec(out.mean), to_vec(out.value));
                sample(&t_means, &teacher_log_std, &mut rng, &mut teacher_actions, &mut logp_scratch);
                for e in 0..n {
                    let use_teacher = rng.random::<f64>() < eps;
                    let a = e * ACTION_DIM..(e + 1) * ACTION_DIM;
                    if use_teacher {
                        actions[a.clone()].copy_from_slice(&teacher_actions[a.clone()]);
                    }
                    r.logp_behavior[at + e] = log_prob(&means[a.clone()], &log_std, &actions[a.clone()]);
                    r.logp_teacher[at + e] = log_prob(&t_means[a.clone()], &teacher_log_std, &actions[a]);
                }
                r.values[at..at + n].copy_from_slice(&t_values);
            } else {
                r.logp_behavior[at..at + n].copy_from_slice(&logp_s);
                r.values[at..at + n].copy_from_slice(&values_s);
            }
            r.values_student[at..at + n].copy_from_slice(&values_s);
            r.depth[at * pixels..(at + n) * pixels].copy_from_slice(&depth);
            r.proprio[at * PROPRIO_LEN..(at + n) * PROPRIO_LEN].copy_from_slice(&proprio_norm);
            r.actions[at * ACTION_DIM..(at + n) * ACTION_DIM].copy_from_slice(&actions);
            envs.step(
                &actions,
                StepBuffers {
                    obs: ObsBuffers { teacher: &mut teacher_obs, proprio: &mut proprio, depth: &mut depth },
                    final_obs: ObsBuffers {
                        teacher: &mut final_teacher,
                        proprio: &mut final_proprio,
                        depth: &mut final_depth,
                    },
                    reward: &mut reward,
                    reward_terms: &mut terms,
                    terminated: &mut terminated,
                    truncated: &mut truncated,
                },
            )?;
            let mut step_rewards = reward.clone();
            episodes.record(&reward, &terms, &terminated, &truncated, &mut r.dones[at..at + n]);
            if p.scale_rewards {
                state.reward_scaler.scale(&mut step_rewards, &r.dones[at..at + n]);
            }
            let cut: Vec<usize> = (0..n).filter(|&e| truncated[e] == 1).collect();
            if !cut.is_empty() {
                let final_values = match teacher {
                    Some(t) => {
                        let mut rows = vec![0.0f32; cut.len() * TEACHER_LEN];
                        for (row, &e) in rows.chunks_exact_mut(TEACHER_LEN).zip(&cut) {
                            normalise_teacher(&final_teacher[e * TEACHER_LEN..(e + 1) * TEACHER_LEN], row);
                        }
                        to_vec(t.model.forward(tensor2(rows, TEACHER_LEN, &plain)).value)
                    }
                    None => {
                        let mut d = Vec::with_capacity(cut.len() * pixels);
                        let mut q = vec![0.0f32; cut.len() * PROPRIO_LEN];
                        for (row, &e) in q.chunks_exact_mut(PROPRIO_LEN).zip(&cut) {
                            d.extend_from_slice(&final_depth[e * pixels..(e + 1) * pixels]);
                            normalise_proprio(
                                &state.obs_rms,
                                &final_proprio[e * PROPRIO_LEN..(e + 1) * PROPRIO_LEN],
                                row,
                            );
                        }
                        to_vec(student_forward(&policy, &d, &q, cut.len(), &plain).value)
                    }
                };
                for (&e, v) in cut.iter().zip(final_values) {
                    step_rewards[e] += p.gamma as f32 * v;
                }
            }
            r.rewards[at..at + n].copy_from_slice(&step_rewards);
            state.global_step += n as u64;
        }
        let next_values = match teacher {
            Some(t) => {
                normalise_teacher(&teacher_obs, &mut teacher_norm);
                to_vec(t.model.forward(tensor2(teacher_norm.clone(), TEACHER_LEN, &plain)).value)
            }
            None => {
                normalise_proprio(&state.obs_rms, &proprio, &mut proprio_norm);
                to_vec(student_forward(&policy, &depth, &proprio_norm, n, &plain).value)
            }
        };

        // Advantages from the value function of the stage (line 10), importance weights.
        let (advantages, returns) =
            gae(&r.rewards, &r.values, &r.dones, &next_values, p.gamma as f32, p.gae_lambda as f32);
        let is_weight: Vec<f32> = r
            .logp_behavior
            .iter()
            .zip(&r.logp_teacher)
            .map(|(&lb, &lt)| if variant { is_weight(config, eps, lb, lt) } else { 1.0 })
            .collect();

        // Epochs x minibatches.
        let batch = StudentBatch {
            depth: &r.depth,
            proprio: &r.proprio,
            actions: &r.actions,
            logp_behavior: &r.logp_behavior,
            values_student: &r.values_student,
            advantages: &advantages,
            returns: &returns,
            is_weight: variant.then_some(&is_weight[..]),
        };
        let stats;
        (state, stats) = update_student(config, state, batch, learning_rate, &mut rng, device);

        state.updates_done = update + 1;
        let entropy = gaussian_entropy(state.model.log_std.val()).into_scalar::<f32>() as f64;
        let log = update_log(&state, learning_rate, &episodes, &stats, entropy);
        if on_update(&log, &state).is_break() {
            break;
        }
    }
    Ok(state)
}
