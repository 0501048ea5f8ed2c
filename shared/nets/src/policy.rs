//! Acting on the host: batched decisions of either network ([`ActorCritic`]), the frozen
//! [`Teacher`], Gaussian sampling and log-densities; and global gradient-norm clipping.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use rand_distr::{Distribution, StandardNormal};
use sim::obs::{PROPRIO_LEN, TEACHER_LEN};

use crate::config::TrainConfig;
use crate::model::{CnnActorCritic, MlpActorCritic, NetConfigError, StudentInputs};
use crate::normalize::RunningMeanStd;
use crate::stage::Stage;

/// ln(2π).
const LN_2PI: f32 = 1.837_877_1;

/// Log-density of `action` under N(mean, exp(log_std)^2), summed over dimensions.
pub fn log_prob(mean: &[f32], log_std: &[f32], action: &[f32]) -> f32 {
    mean.iter()
        .zip(log_std)
        .zip(action)
        .map(|((m, s), a)| {
            let z = (a - m) / s.exp();
            -0.5 * z * z - s - 0.5 * LN_2PI
        })
        .sum()
}

/// Draws one action per row of `means` (`[n, dims]`) into `actions`, and its log-density into
/// `logps`.
pub fn sample(means: &[f32], log_std: &[f32], rng: &mut impl rand::Rng, actions: &mut [f32], logps: &mut [f32]) {
    let dims = log_std.len();
    let stds: Vec<f32> = log_std.iter().map(|s| s.exp()).collect();
    for ((mean, action), logp) in means.chunks_exact(dims).zip(actions.chunks_exact_mut(dims)).zip(logps.iter_mut()) {
        for ((a, m), s) in action.iter_mut().zip(mean).zip(&stds) {
            let noise: f32 = StandardNormal.sample(rng);
            *a = m + s * noise;
        }
        *logp = log_prob(mean, log_std, action);
    }
}

/// Scales all gradients of `module` together so their global L2 norm is at most `max_norm`
/// (burn's own clipping is per tensor); returns the norm before clipping.
pub fn clip_grad_norm(module: &impl Module, grads: &mut GradientsParams, max_norm: f64) -> f64 {
    struct SquaredNorm<'a> {
        grads: &'a GradientsParams,
        total: f64,
    }
    impl ModuleVisitor for SquaredNorm<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.get::<D>(param.id) {
                self.total += g.powf_scalar(2.0).sum().into_scalar::<f32>() as f64;
            }
        }
    }
    struct Scale<'a> {
        grads: &'a mut GradientsParams,
        factor: f64,
    }
    impl ModuleVisitor for Scale<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.remove::<D>(param.id) {
                self.grads.register(param.id, g * self.factor);
            }
        }
    }
    let mut norm = SquaredNorm { grads, total: 0.0 };
    module.visit(&mut norm);
    let norm = norm.total.sqrt();
    if norm > max_norm {
        module.visit(&mut Scale { grads, factor: max_norm / (norm + 1e-6) });
    }
    norm
}

/// One step's observations of a batch of environments, rows of each kind; a kind the network does
/// not read may be empty. The normalised features (the state for the teacher, the
/// proprioception for the student) must already be normalised, and so must the state a student's
/// state critic reads (with the teacher's statistics).
#[derive(Debug, Clone, Copy)]
pub struct ObsRows<'a> {
    /// State observations, `[rows, TEACHER_LEN]`.
    pub state: &'a [f32],
    /// Depth images, `[rows, pixels]`.
    pub depth: &'a [f32],
    /// Proprioception, `[rows, PROPRIO_LEN]`.
    pub proprio: &'a [f32],
}

/// What one batched forward pass gives on the host.
#[derive(Debug, Clone, Default)]
pub struct Decision {
    /// Gaussian means, `[rows, ACTION_LEN]`.
    pub means: Vec<f32>,
    /// Value estimates, `[rows]`.
    pub values: Vec<f32>,
}

/// A network that acts on the host: the teacher's MLP or the student's CNN, each knowing its
/// stage and which observations it reads.
pub trait ActorCritic: Module + Clone {
    /// The stage it is trained in.
    const STAGE: Stage;

    /// Its log standard deviations, `[ACTION_LEN]`, on the host.
    fn log_std_host(&self) -> Vec<f32>;

    /// Means and values for `rows` observations, on `device`.
    fn decide(&self, obs: ObsRows<'_>, rows: usize, device: &Device) -> Decision;

    /// A fresh network for `config` on `device` (the caller seeds the device), its mean
    /// starting at the hover action.
    fn init(config: &TrainConfig, device: &Device) -> Result<Self, NetConfigError>;
}

impl ActorCritic for MlpActorCritic {
    const STAGE: Stage = Stage::Teacher;

    fn log_std_host(&self) -> Vec<f32> {
        to_vec(self.log_std.val())
    }

    fn decide(&self, obs: ObsRows<'_>, rows: usize, device: &Device) -> Decision {
        let out = self.forward(Tensor::from_data(TensorData::new(obs.state.to_vec(), [rows, TEACHER_LEN]), device));
        Decision { means: to_vec(out.mean), values: to_vec(out.value) }
    }

    fn init(config: &TrainConfig, device: &Device) -> Result<Self, NetConfigError> {
        let hover = config.sim_model().map_err(NetConfigError::Sim)?.quadrotor.hover_action();
        config.model.teacher.init(TEACHER_LEN, &hover, device)
    }
}

impl ActorCritic for CnnActorCritic {
    const STAGE: Stage = Stage::Student;

    fn log_std_host(&self) -> Vec<f32> {
        to_vec(self.log_std.val())
    }

    fn decide(&self, obs: ObsRows<'_>, rows: usize, device: &Device) -> Decision {
        let [height, width] = self.image();
        let state = (self.reads_state() && !obs.state.is_empty())
            .then(|| Tensor::from_data(TensorData::new(obs.state.to_vec(), [rows, TEACHER_LEN]), device));
        let out = self.forward(
            Tensor::from_data(TensorData::new(obs.depth.to_vec(), [rows, 1, height, width]), device),
            Tensor::from_data(TensorData::new(obs.proprio.to_vec(), [rows, PROPRIO_LEN]), device),
            state,
        );
        Decision { means: to_vec(out.mean), values: to_vec(out.value) }
    }

    fn init(config: &TrainConfig, device: &Device) -> Result<Self, NetConfigError> {
        let hover = config.sim_model().map_err(NetConfigError::Sim)?.quadrotor.hover_action();
        let camera = &config.sim.camera;
        let inputs = StudentInputs {
            height: camera.height_px as usize,
            width: camera.width_px as usize,
            proprio: PROPRIO_LEN,
            state: TEACHER_LEN,
        };
        config.model.student.init(inputs, &hover, device)
    }
}

/// A float tensor's values on the host.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().expect("float tensors hold f32")
}

/// The frozen teacher the student's variant PPO mixes in: its network (without autodiff) and the
/// observation statistics it was trained with.
#[derive(Debug, Clone)]
pub struct Teacher {
    /// The teacher's network.
    pub model: MlpActorCritic,
    /// The teacher's observation statistics, frozen.
    pub obs_rms: RunningMeanStd,
    /// Whether the teacher normalised its observations.
    pub normalize_obs: bool,
}

impl Teacher {
    /// Its means and values for raw state observations (normalised here as it was trained).
    pub fn decide(&self, raw_state: &[f32], device: &Device) -> Decision {
        let rows = raw_state.len() / TEACHER_LEN;
        let mut state = raw_state.to_vec();
        self.normalise(&mut state);
        self.model.decide(ObsRows { state: &state, depth: &[], proprio: &[] }, rows, device)
    }

    /// Normalises raw state rows in place as the teacher saw them in training: what the
    /// student's state critic reads too.
    pub fn normalise(&self, state: &mut [f32]) {
        if self.normalize_obs {
            self.obs_rms.normalise_in_place(state);
        }
    }
}
