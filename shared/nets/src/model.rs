//! The policies' networks in burn: the teacher's MLP actor-critic and the student's CNN of the
//! paper's Fig. 5, each a Gaussian policy with a state-independent log-std and a value head.
//!
//! Actors run them as well as the learner. Sampling and log-probabilities
//! are about the *unsquashed* Gaussian: the environment clamps actions to [-1, 1] as part of its
//! dynamics, so the density the learner corrects with is the density the sample was drawn from.

use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use sim::ACTION_LEN;

/// Hidden-layer nonlinearity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// tanh, CleanRL's default for continuous control.
    Tanh,
    /// max(0, x).
    Relu,
}

impl Activation {
    fn apply<const D: usize>(self, x: Tensor<D>) -> Tensor<D> {
        match self {
            Activation::Tanh => crate::kernels::tanh(x),
            Activation::Relu => relu(x),
        }
    }
}

/// The teacher's network: an MLP trunk on the state with a policy-mean head, and a value head on
/// the same trunk or on an MLP of its own.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MlpConfig {
    /// Widths of the hidden layers of the policy's trunk.
    pub hidden: Vec<usize>,
    /// Nonlinearity after each hidden layer.
    pub activation: Activation,
    /// Initial log standard deviation of every action dimension.
    pub initial_log_std: f64,
    /// Widths of the hidden layers of a critic MLP of its own on the state, so that the value
    /// loss shapes no feature the policy reads; unset (the default), the value head shares the
    /// policy's trunk.
    pub critic_hidden: Option<Vec<usize>>,
}

impl Default for MlpConfig {
    fn default() -> Self {
        MlpConfig { hidden: vec![256, 256], activation: Activation::Relu, initial_log_std: -1.0, critic_hidden: None }
    }
}

/// The student's network (paper Fig. 5): a CNN from the depth image to a latent vector,
/// concatenated with the proprioception, then fully connected layers to the policy and value heads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CnnConfig {
    /// Convolutions as (output channels, kernel, stride), valid padding, ReLU after each.
    pub conv: Vec<[usize; 3]>,
    /// Width of the latent vector the image is reduced to (a linear layer after the convolutions).
    pub latent: usize,
    /// Widths of the fully connected layers after the concatenation.
    pub hidden: Vec<usize>,
    /// Nonlinearity of the fully connected layers.
    pub activation: Activation,
    /// Initial log standard deviation of every action dimension.
    pub initial_log_std: f64,
    /// What the value head reads: the depth image through the policy's trunk (Fig. 5), or the
    /// privileged state, as the teacher's does (an asymmetric critic).
    pub critic: CriticInput,
    /// Widths of the hidden layers of the state critic's own MLP (unused with `critic = "depth"`).
    pub critic_hidden: Vec<usize>,
    /// Start a fresh run's state critic as a copy of the teacher's value function (its trunk
    /// and value head), so that it starts at V_ξ; the widths and activation must be the
    /// teacher's. Unused with `critic = "depth"`.
    pub critic_from_teacher: bool,
}

impl Default for CnnConfig {
    fn default() -> Self {
        CnnConfig {
            conv: vec![[32, 8, 4], [64, 4, 2], [64, 3, 1]],
            latent: 256,
            hidden: vec![256],
            activation: Activation::Relu,
            initial_log_std: -1.0,
            critic: CriticInput::Depth,
            critic_hidden: vec![256, 256],
            critic_from_teacher: true,
        }
    }
}

/// What the student's value head reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CriticInput {
    /// The policy's own trunk on the depth image and proprioception (paper Fig. 5).
    Depth,
    /// An MLP of its own on the teacher's state observation, normalised with the teacher's
    /// statistics (an asymmetric actor-critic: the value is needed only in training, where the
    /// state is known). The policy still reads only the depth image and proprioception.
    State,
}

/// Multiply-adds of one sample's pass through a network's matrix products and convolutions (the
/// work of its biases, activations and heads' elementwise operations is not counted): what
/// `bench learner` counts FLOPs from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ForwardMacs {
    /// Every layer's, per sample.
    pub total: u64,
    /// Those of the layers that read the network's inputs, whose input gradients a training
    /// step does not need.
    pub input_layers: u64,
}

impl ForwardMacs {
    /// FLOPs of one sample's forward pass: two per multiply-add.
    pub fn inference_flops(self) -> u64 {
        2 * self.total
    }

    /// FLOPs of one sample's training step: the forward pass, each layer's weight gradient and
    /// every layer's input gradient but the input layers' (three matrix products per layer, as
    /// the usual count has it, less what nobody needs).
    pub fn training_flops(self) -> u64 {
        2 * (3 * self.total - self.input_layers)
    }
}

/// The output size of a valid-padding convolution along one axis of `size` pixels.
fn conv_output(size: usize, kernel: usize, stride: usize) -> usize {
    (size - kernel) / stride + 1
}

/// Multiply-adds of a linear layer per sample: its weight is `[d_input, d_output]`.
fn linear_macs(layer: &Linear) -> u64 {
    layer.weight.val().dims().iter().product::<usize>() as u64
}

/// A chain of linear layers: every layer's multiply-adds, and the first's.
fn chain_macs<'a>(layers: impl IntoIterator<Item = &'a Linear>) -> ForwardMacs {
    let mut macs = ForwardMacs::default();
    for (i, layer) in layers.into_iter().enumerate() {
        let m = linear_macs(layer);
        macs.total += m;
        if i == 0 {
            macs.input_layers = m;
        }
    }
    macs
}

/// Why a network config does not fit its input.
#[derive(Debug, thiserror::Error)]
pub enum NetConfigError {
    /// The convolutions shrink the image to nothing.
    #[error("the convolutions {conv:?} do not fit a {height} x {width} image")]
    ImageTooSmall {
        /// Image height.
        height: usize,
        /// Image width.
        width: usize,
        /// The convolutions.
        conv: Vec<[usize; 3]>,
    },
    /// A width, channel count, kernel or stride is zero.
    #[error("network config `{0}` has a zero size")]
    ZeroSize(&'static str),
    /// The simulator config the network is built for is invalid.
    #[error(transparent)]
    Sim(sim::ConfigError),
    /// The teacher's value function cannot be copied into the student's state critic.
    #[error(
        "model.student.critic_from_teacher: the student's state critic ({student}) is not the teacher's value function ({teacher}); set model.student.critic_hidden and activation to the teacher's, or critic_from_teacher = false"
    )]
    CriticMismatch {
        /// The state critic's layer shapes and activation.
        student: String,
        /// The teacher's.
        teacher: String,
    },
}

/// Runs `init`, which draws initial weights from burn's random number generator, right after
/// seeding that generator with `seed`, with no other initialisation in this process in between.
/// Burn's generator is global: without the lock, two threads initialising networks at once (the
/// tests, an actor's template beside a learner's network) would interleave their draws, and a
/// run would no longer be a function of its seed. Burn draws a parameter's weights lazily, when
/// it is first read, so every parameter is read here, inside the lock: otherwise the draws would
/// happen at the first forward pass, after another thread may have seeded the generator anew.
pub fn seeded_init<M: Module, E>(device: &Device, seed: u64, init: impl FnOnce() -> Result<M, E>) -> Result<M, E> {
    /// Reads every float parameter, which draws the weights of those not drawn yet.
    struct DrawWeights;
    impl burn::module::ModuleVisitor for DrawWeights {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            param.val();
        }
    }
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = LOCK.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    device.seed(seed);
    let module = init()?;
    module.visit(&mut DrawWeights);
    Ok(module)
}

/// The policy-mean head: orthogonal init with a small gain, and `bias` as its bias so the initial
/// policy is centred on a chosen action (the hover thrust, rather than three times gravity).
fn policy_head(d_in: usize, bias: &[f32; ACTION_LEN], device: &Device) -> Linear {
    let mut layer = linear(d_in, ACTION_LEN, 0.01, device);
    layer.bias = Some(Param::from_tensor(Tensor::from_floats(*bias, device)));
    layer
}

/// Orthogonal init with `gain` and a zero bias, as CleanRL's `layer_init`.
fn linear(d_in: usize, d_out: usize, gain: f64, device: &Device) -> Linear {
    let mut layer = LinearConfig::new(d_in, d_out).with_initializer(Initializer::Orthogonal { gain }).init(device);
    layer.bias = Some(Param::from_tensor(Tensor::zeros([d_out], device)));
    layer
}

/// `layer` applied to `x` through [`crate::kernels::linear`]; every layer here has a bias.
fn dense(layer: &Linear, x: Tensor<2>) -> Tensor<2> {
    let bias = layer.bias.as_ref().expect("the networks' linear layers have a bias").val();
    crate::kernels::linear(x, layer.weight.val(), bias)
}

/// The output of a forward pass.
#[derive(Debug, Clone)]
pub struct PolicyOutput {
    /// Gaussian means, `[batch, ACTION_LEN]`.
    pub mean: Tensor<2>,
    /// Value estimates, `[batch]`.
    pub value: Tensor<1>,
}

/// The teacher's actor-critic.
#[derive(Module, Debug)]
pub struct MlpActorCritic {
    trunk: Vec<Linear>,
    policy_head: Linear,
    /// The value head, on the critic's own trunk if it has one, else on the policy's.
    value_head: Linear,
    /// State-independent log standard deviation, `[ACTION_LEN]`.
    pub log_std: Param<Tensor<1>>,
    /// The critic's own trunk (`critic_hidden`); drawn after everything else, so that a network
    /// without it draws the weights it did before the option existed.
    critic_trunk: Option<Vec<Linear>>,
    #[module(skip)]
    activation: Activation,
}

impl MlpConfig {
    /// Builds the network for `input` features on `device`, its initial mean action `mean_bias`.
    pub fn init(
        &self,
        input: usize,
        mean_bias: &[f32; ACTION_LEN],
        device: &Device,
    ) -> Result<MlpActorCritic, NetConfigError> {
        if input == 0 || self.hidden.contains(&0) {
            return Err(NetConfigError::ZeroSize("mlp.hidden"));
        }
        if self.critic_hidden.as_ref().is_some_and(|widths| widths.contains(&0)) {
            return Err(NetConfigError::ZeroSize("mlp.critic_hidden"));
        }
        let trunk = |hidden: &[usize]| -> (Vec<Linear>, usize) {
            let mut widths = vec![input];
            widths.extend(hidden);
            let layers = widths.windows(2).map(|w| linear(w[0], w[1], std::f64::consts::SQRT_2, device)).collect();
            (layers, *widths.last().expect("input width"))
        };
        let (policy_trunk, policy_width) = trunk(&self.hidden);
        let value_width =
            self.critic_hidden.as_ref().map_or(policy_width, |hidden| hidden.last().copied().unwrap_or(input));
        Ok(MlpActorCritic {
            trunk: policy_trunk,
            policy_head: policy_head(policy_width, mean_bias, device),
            value_head: linear(value_width, 1, 1.0, device),
            log_std: Param::from_tensor(Tensor::full([ACTION_LEN], self.initial_log_std, device)),
            critic_trunk: self.critic_hidden.as_ref().map(|hidden| trunk(hidden).0),
            activation: self.activation,
        })
    }
}

impl MlpActorCritic {
    /// # Shapes
    /// - `obs`: `[batch, input]`
    pub fn forward(&self, obs: Tensor<2>) -> PolicyOutput {
        let critic_features = self.critic_trunk.as_ref().map(|trunk| self.through(trunk, obs.clone()));
        let policy_features = self.through(&self.trunk, obs);
        let value_features = critic_features.unwrap_or_else(|| policy_features.clone());
        PolicyOutput {
            mean: dense(&self.policy_head, policy_features),
            value: dense(&self.value_head, value_features).squeeze_dim(1),
        }
    }

    /// The value function's layers: the critic's own trunk (or the policy's, which it then
    /// shares) and the value head, with the trunk's activation.
    pub fn value_layers(&self) -> (&[Linear], &Linear, Activation) {
        (self.critic_trunk.as_deref().unwrap_or(&self.trunk), &self.value_head, self.activation)
    }

    /// Multiply-adds of one sample's pass: the policy's trunk and head, the value head, and the
    /// critic's own trunk if it has one.
    pub fn forward_macs(&self) -> ForwardMacs {
        let policy = chain_macs(self.trunk.iter().chain([&self.policy_head]));
        let critic = self.critic_trunk.as_ref().map_or(ForwardMacs::default(), chain_macs);
        ForwardMacs {
            total: policy.total + critic.total + linear_macs(&self.value_head),
            input_layers: policy.input_layers + critic.input_layers,
        }
    }

    fn through(&self, trunk: &[Linear], mut h: Tensor<2>) -> Tensor<2> {
        for layer in trunk {
            h = self.activation.apply(dense(layer, h));
        }
        h
    }
}

/// The student's actor-critic.
#[derive(Module, Debug)]
pub struct CnnActorCritic {
    conv: Vec<Conv2d>,
    latent: Linear,
    hidden: Vec<Linear>,
    policy_head: Linear,
    /// The value head on the trunk; None with a state critic.
    value_head: Option<Linear>,
    /// The asymmetric critic on the state; None with `critic = "depth"`.
    state_critic: Option<StateCritic>,
    /// State-independent log standard deviation, `[ACTION_LEN]`.
    pub log_std: Param<Tensor<1>>,
    #[module(skip)]
    activation: Activation,
    /// The depth image's `[height, width]`.
    #[module(skip)]
    image: [usize; 2],
}

/// The student's asymmetric critic: an MLP from the state to the value.
#[derive(Module, Debug)]
pub struct StateCritic {
    trunk: Vec<Linear>,
    head: Linear,
    #[module(skip)]
    activation: Activation,
}

impl StateCritic {
    fn new(input: usize, hidden: &[usize], activation: Activation, device: &Device) -> StateCritic {
        let mut widths = vec![input];
        widths.extend(hidden);
        let last = *widths.last().expect("input width");
        StateCritic {
            trunk: widths.windows(2).map(|w| linear(w[0], w[1], std::f64::consts::SQRT_2, device)).collect(),
            head: linear(last, 1, 1.0, device),
            activation,
        }
    }

    fn forward(&self, state: Tensor<2>) -> Tensor<1> {
        let mut h = state;
        for layer in &self.trunk {
            h = self.activation.apply(dense(layer, h));
        }
        dense(&self.head, h).squeeze_dim(1)
    }
}

/// The sizes a student network is built for.
#[derive(Debug, Clone, Copy)]
pub struct StudentInputs {
    /// Depth image height, pixels.
    pub height: usize,
    /// Depth image width, pixels.
    pub width: usize,
    /// Proprioception features beside the image.
    pub proprio: usize,
    /// State features a state critic reads.
    pub state: usize,
}

impl CnnConfig {
    /// Builds the network for `inputs`, its initial mean action `mean_bias`.
    pub fn init(
        &self,
        inputs: StudentInputs,
        mean_bias: &[f32; ACTION_LEN],
        device: &Device,
    ) -> Result<CnnActorCritic, NetConfigError> {
        let StudentInputs { height, width, proprio, state } = inputs;
        if self.latent == 0 || self.hidden.contains(&0) || self.conv.iter().flatten().any(|&x| x == 0) {
            return Err(NetConfigError::ZeroSize("cnn"));
        }
        if self.critic == CriticInput::State && (state == 0 || self.critic_hidden.contains(&0)) {
            return Err(NetConfigError::ZeroSize("cnn.critic_hidden"));
        }
        let sqrt2 = std::f64::consts::SQRT_2;
        let (mut h, mut w, mut channels) = (height, width, 1);
        let mut conv = Vec::new();
        for &[out, kernel, stride] in &self.conv {
            if h < kernel || w < kernel {
                return Err(NetConfigError::ImageTooSmall { height, width, conv: self.conv.clone() });
            }
            let mut layer = Conv2dConfig::new([channels, out], [kernel, kernel])
                .with_stride([stride, stride])
                .with_initializer(Initializer::Orthogonal { gain: sqrt2 })
                .init(device);
            layer.bias = Some(Param::from_tensor(Tensor::zeros([out], device)));
            conv.push(layer);
            (h, w, channels) = (conv_output(h, kernel, stride), conv_output(w, kernel, stride), out);
        }
        let flat = h * w * channels;
        let mut widths = vec![self.latent + proprio];
        widths.extend(&self.hidden);
        let last = *widths.last().expect("latent width");
        Ok(CnnActorCritic {
            conv,
            latent: linear(flat, self.latent, sqrt2, device),
            hidden: widths.windows(2).map(|w| linear(w[0], w[1], sqrt2, device)).collect(),
            policy_head: policy_head(last, mean_bias, device),
            value_head: (self.critic == CriticInput::Depth).then(|| linear(last, 1, 1.0, device)),
            state_critic: (self.critic == CriticInput::State)
                .then(|| StateCritic::new(state, &self.critic_hidden, self.activation, device)),
            log_std: Param::from_tensor(Tensor::full([ACTION_LEN], self.initial_log_std, device)),
            activation: self.activation,
            image: [height, width],
        })
    }
}

impl CnnActorCritic {
    /// The depth image's `[height, width]`.
    pub fn image(&self) -> [usize; 2] {
        self.image
    }

    /// This network with its state critic made a copy of `teacher`'s value function (trunk and
    /// head, bit for bit), so that it starts as V_ξ; refused where the shapes or the activation
    /// differ. A network without a state critic comes back as it was.
    pub fn with_teacher_critic(mut self, teacher: &MlpActorCritic) -> Result<CnnActorCritic, NetConfigError> {
        let Some(critic) = &self.state_critic else { return Ok(self) };
        let (trunk, head, activation) = teacher.value_layers();
        let shapes = |layers: &mut dyn Iterator<Item = &Linear>, activation: Activation| {
            let dims: Vec<String> = layers.map(|l| format!("{:?}", l.weight.dims())).collect();
            format!("{} {activation:?}", dims.join(" "))
        };
        let student = shapes(&mut critic.trunk.iter().chain([&critic.head]), critic.activation);
        let teacher = shapes(&mut trunk.iter().chain([head]), activation);
        if student != teacher {
            return Err(NetConfigError::CriticMismatch { student, teacher });
        }
        self.state_critic = Some(StateCritic { trunk: trunk.to_vec(), head: head.clone(), activation });
        Ok(self)
    }

    /// Whether its value head reads the state (an asymmetric critic).
    pub fn reads_state(&self) -> bool {
        self.state_critic.is_some()
    }

    /// Multiply-adds of one sample's pass: each convolution's (its weight's size times the
    /// positions of its output), the linear layers', and the state critic's if it has one. The
    /// first convolution is the one that reads the input.
    pub fn forward_macs(&self) -> ForwardMacs {
        let [mut h, mut w] = self.image;
        let mut macs = ForwardMacs::default();
        for (i, layer) in self.conv.iter().enumerate() {
            let dims = layer.weight.val().dims();
            let kernel = dims[2];
            let stride = layer.stride[0];
            (h, w) = (conv_output(h, kernel, stride), conv_output(w, kernel, stride));
            let m = dims.iter().product::<usize>() as u64 * (h * w) as u64;
            macs.total += m;
            if i == 0 {
                macs.input_layers = m;
            }
        }
        let heads = self.hidden.iter().chain([&self.latent, &self.policy_head]).chain(self.value_head.as_ref());
        macs.total += heads.map(linear_macs).sum::<u64>();
        if let Some(critic) = &self.state_critic {
            let critic = chain_macs(critic.trunk.iter().chain([&critic.head]));
            macs.total += critic.total;
            macs.input_layers += critic.input_layers;
        }
        macs
    }

    /// # Shapes
    /// - `depth`: `[batch, 1, height, width]`
    /// - `proprio`: `[batch, proprio]` (may have zero columns)
    /// - `state`: `[batch, state]` for a state critic. Without it (evaluation, which reads no
    ///   values) a state critic's values are zero.
    pub fn forward(&self, depth: Tensor<4>, proprio: Tensor<2>, state: Option<Tensor<2>>) -> PolicyOutput {
        let mut out = self.forward_policy(depth, proprio);
        if let Some(critic) = &self.state_critic {
            out.value = match state {
                Some(state) => critic.forward(state),
                None => out.value.zeros_like(),
            };
        }
        out
    }

    /// The policy and, with a depth critic, the value; a state critic's values are left zero.
    fn forward_policy(&self, depth: Tensor<4>, proprio: Tensor<2>) -> PolicyOutput {
        let batch = depth.dims()[0];
        // Inference on several threads runs one half of the batch per thread, so that the
        // threads meet once per pass rather than at every operation: waking a rayon thread costs
        // tens of microseconds, as much as one operation on a small batch takes. (Training keeps
        // one pass: the autodiff graph is one per step.)
        if !depth.device().is_autodiff() && rayon::current_num_threads() > 1 && batch >= 2 {
            let half = batch / 2;
            let (depth_a, depth_b) = (depth.clone().narrow(0, 0, half), depth.narrow(0, half, batch - half));
            let (proprio_a, proprio_b) = (proprio.clone().narrow(0, 0, half), proprio.narrow(0, half, batch - half));
            let (a, b) =
                rayon::join(|| self.forward_one_pass(depth_a, proprio_a), || self.forward_one_pass(depth_b, proprio_b));
            return PolicyOutput {
                mean: Tensor::cat(vec![a.mean, b.mean], 0),
                value: Tensor::cat(vec![a.value, b.value], 0),
            };
        }
        self.forward_one_pass(depth, proprio)
    }

    fn forward_one_pass(&self, depth: Tensor<4>, proprio: Tensor<2>) -> PolicyOutput {
        let mut x = depth;
        for layer in &self.conv {
            let bias = layer.bias.as_ref().expect("the student's convolutions have a bias").val();
            x = crate::kernels::conv2d_relu(x, layer.weight.val(), bias, layer.stride[0]);
        }
        let latent = relu(dense(&self.latent, x.flatten(1, 3)));
        let mut h = if proprio.dims()[1] == 0 { latent } else { Tensor::cat(vec![latent, proprio], 1) };
        for layer in &self.hidden {
            h = self.activation.apply(dense(layer, h));
        }
        let value = match &self.value_head {
            Some(head) => dense(head, h.clone()).squeeze_dim(1),
            None => Tensor::zeros([h.dims()[0]], &h.device()),
        };
        PolicyOutput { mean: dense(&self.policy_head, h), value }
    }
}

/// ln(2π).
const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Log-density of `actions` under N(mean, exp(log_std)^2), summed over action dimensions.
///
/// # Shapes
/// - `mean`, `actions`: `[batch, ACTION_LEN]`; `log_std`: `[ACTION_LEN]`; result `[batch]`
pub fn gaussian_log_prob(mean: Tensor<2>, log_std: Tensor<1>, actions: Tensor<2>) -> Tensor<1> {
    let dims = mean.dims()[1];
    let log_std = log_std.unsqueeze_dim::<2>(0);
    let z = (actions - mean) / log_std.clone().exp();
    (z.powf_scalar(2.0) * -0.5 - log_std).sum_dim(1).squeeze_dim(1) - 0.5 * LN_2PI * dims as f64
}

/// Entropy of the diagonal Gaussian with `log_std` (the same for every sample).
pub fn gaussian_entropy(log_std: Tensor<1>) -> Tensor<1> {
    let dims = log_std.dims()[0];
    log_std.sum() + 0.5 * (1.0 + LN_2PI) * dims as f64
}
