//! `quadtrack bench learner`: burn's training and inference throughput for both networks, at the
//! reference shapes (the same as the PyTorch peer script's, `--peer`) and at the project's
//! defaults, on one and two threads, on the flex backend the project uses (with its kernels) and,
//! for the reference shapes, on burn's other CPU backend that builds here, ndarray (burn's own
//! operations), in builds with the `ndarray` feature; with `--vs-pytorch`, the PyTorch peer in the
//! same run. Each figure is also given in GFLOP/s (from the network's own count of its
//! multiply-adds, [`nets::model::ForwardMacs`]) and as a share of this CPU's FMA peak on as many
//! threads, measured by [`super::peak`] in the same run.

use std::hint::black_box;
use std::path::Path;
use std::time::{Duration, Instant};

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use learner::loss::{DistillInputs, LossCoefficients, LossInputs, ppo_loss};
use nets::config::DistillLoss;
use nets::model::{
    Activation, CnnActorCritic, CnnConfig, ForwardMacs, MlpActorCritic, MlpConfig, PolicyOutput, StudentInputs,
    gaussian_entropy, gaussian_log_prob,
};
use nets::policy::{clip_grad_norm, sample};
use serde::Serialize;
use sim::ACTION_LEN;
use sim::obs::{PROPRIO_LEN, TEACHER_LEN};

use crate::machine::Machine;

/// One measured figure: what, on how many threads, how fast.
#[derive(Debug, Clone, Serialize)]
pub struct Figure {
    /// What was measured, as the PyTorch peer names it where it has the same shape.
    pub name: String,
    /// Threads burn ran on.
    pub threads: usize,
    /// Samples per second on flex, the backend the project uses.
    pub samples_per_s: f64,
    /// Samples per second on burn's ndarray backend, for the reference shapes.
    pub ndarray_samples_per_s: Option<f64>,
    /// The PyTorch peer's figure for the same shape and thread count, when it was run.
    pub pytorch_samples_per_s: Option<f64>,
    /// FLOPs of one sample: of a training step (forward, weight and input gradients) or of a
    /// forward pass, from the network's multiply-adds.
    pub flops_per_sample: u64,
    /// `samples_per_s` as GFLOP/s.
    pub gflops: f64,
    /// `gflops` over the FMA peak of as many threads, measured in the same run.
    pub peak_share: f64,
}

/// The figures `quadtrack bench learner` reports.
#[derive(Debug, Clone, Serialize)]
pub struct LearnerReport {
    /// Where it ran.
    pub machine: Machine,
    /// Training samples per second of the default teacher (PPO step on minibatches of 4096), 1 thread.
    pub teacher_train_samples_per_s: f64,
    /// Training samples per second of the default student (minibatches of 256), 1 thread.
    pub student_train_samples_per_s: f64,
    /// The same with the distillation term in the loss (MSE toward a teacher's means and
    /// log-stds), 1 thread, measured beside it.
    pub student_distill_train_samples_per_s: f64,
    /// Batch-1 inference of the default teacher, with sampling, per second, 1 thread.
    pub teacher_infer_per_s_batch1: f64,
    /// Batch-1 inference of the default student, with sampling, per second, 1 thread.
    pub student_infer_per_s_batch1: f64,
    /// GFLOP/s of fused multiply-adds on the widest vectors, on 1 and on 2 threads at once:
    /// this CPU's peak.
    pub fma_peak_gflops: [f64; 2],
    /// The vectors the peak was measured with.
    pub fma_peak_vector: String,
    /// FLOPs of one sample's training step of the default teacher.
    pub teacher_train_flops_per_sample: u64,
    /// Every figure, reference shapes included.
    pub figures: Vec<Figure>,
}

/// A network the benchmark can drive either way.
// One network lives for a whole benchmark case, so the variants' sizes cost nothing.
#[allow(clippy::large_enum_variant)]
enum Net {
    Mlp(MlpActorCritic),
    Cnn(CnnActorCritic),
}

/// Input shapes of one benchmark case.
#[derive(Clone, Copy)]
struct Shape {
    /// Features of an MLP input, or 0 for a CNN.
    features: usize,
    /// Image height and width of a CNN input.
    image: [usize; 2],
    /// Proprioceptive features beside a CNN's image.
    proprio: usize,
}

impl Shape {
    fn per_sample(&self) -> usize {
        self.features + self.image[0] * self.image[1] + self.proprio
    }
}

impl Net {
    fn forward(&self, x: &[f32], rows: usize, shape: Shape, device: &Device) -> PolicyOutput {
        match self {
            Net::Mlp(m) => m.forward(Tensor::from_data(TensorData::new(x.to_vec(), [rows, shape.features]), device)),
            Net::Cnn(m) => {
                let [h, w] = shape.image;
                let (image, proprio) = split_cnn_input(x, rows, h * w, shape.proprio);
                let depth = Tensor::from_data(TensorData::new(image, [rows, 1, h, w]), device);
                let proprio = Tensor::from_data(TensorData::new(proprio, [rows, shape.proprio]), device);
                m.forward(depth, proprio, None)
            }
        }
    }

    fn forward_macs(&self) -> ForwardMacs {
        match self {
            Net::Mlp(m) => m.forward_macs(),
            Net::Cnn(m) => m.forward_macs(),
        }
    }

    fn log_std(&self) -> Tensor<1> {
        match self {
            Net::Mlp(m) => m.log_std.val(),
            Net::Cnn(m) => m.log_std.val(),
        }
    }

    fn valid(&self) -> Net {
        match self {
            Net::Mlp(m) => Net::Mlp(m.valid()),
            Net::Cnn(m) => Net::Cnn(m.valid()),
        }
    }

    fn step(self, optimizer: &mut ModuleOptimizer, grads: burn::tensor::Gradients) -> Net {
        match self {
            Net::Mlp(m) => {
                let mut g = GradientsParams::from_grads(grads, &m);
                clip_grad_norm(&m, &mut g, 0.5);
                Net::Mlp(optimizer.step(3e-4, m, g))
            }
            Net::Cnn(m) => {
                let mut g = GradientsParams::from_grads(grads, &m);
                clip_grad_norm(&m, &mut g, 0.5);
                Net::Cnn(optimizer.step(3e-4, m, g))
            }
        }
    }
}

fn split_cnn_input(x: &[f32], rows: usize, pixels: usize, proprio: usize) -> (Vec<f32>, Vec<f32>) {
    let mut image = Vec::with_capacity(rows * pixels);
    let mut extra = Vec::with_capacity(rows * proprio);
    for row in x.chunks_exact(pixels + proprio) {
        image.extend_from_slice(&row[..pixels]);
        extra.extend_from_slice(&row[pixels..]);
    }
    (image, extra)
}

/// Deterministic pseudo-random inputs in [-1, 1] (the peer's `rv`).
fn uniform(n: usize, seed: u64) -> Vec<f32> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
}

fn tensor1(v: Vec<f32>, device: &Device) -> Tensor<1> {
    let n = v.len();
    Tensor::from_data(TensorData::new(v, [n]), device)
}

/// Whether a training step's loss has the distillation term.
#[derive(Clone, Copy, PartialEq)]
enum Term {
    /// PPO's loss alone.
    Ppo,
    /// With the distillation term.
    Distill,
}

/// Training samples per second: forward, PPO loss (with `term`), backward, global clip, Adam, on
/// `minibatch`.
fn train_rate(
    make: &dyn Fn(&Device) -> Net,
    shape: Shape,
    minibatch: usize,
    term: Term,
    on: &Device,
    budget: Duration,
) -> f64 {
    let device = on.clone().autodiff();
    let mut net = Some(make(&device));
    let mut optimizer = AdamConfig::new().with_epsilon(1e-5).init();
    let x = uniform(minibatch * shape.per_sample(), 1);
    let actions = uniform(minibatch * ACTION_LEN, 2);
    let old_logp: Vec<f32> = uniform(minibatch, 3).iter().map(|v| v - 4.0).collect();
    let (adv, ret) = (uniform(minibatch, 4), uniform(minibatch, 5));
    let teacher_means = uniform(minibatch * ACTION_LEN, 8);
    let coefficients = LossCoefficients {
        clip_coef: 0.2,
        dual_clip: 0.0,
        clip_vloss: false,
        ent_coef: 0.0,
        vf_coef: 0.5,
        policy_gradient: 1.0,
    };
    best_rate(budget, minibatch as u64, || {
        let current = net.take().expect("the network is put back after every step");
        let out = current.forward(&x, minibatch, shape, &device);
        let log_std = current.log_std();
        let a = Tensor::from_data(TensorData::new(actions.clone(), [minibatch, ACTION_LEN]), &device);
        let distill = (term == Term::Distill).then(|| DistillInputs {
            kind: DistillLoss::Mse,
            weight: 1.0,
            means: out.mean.clone(),
            log_std: log_std.clone(),
            teacher_means: Tensor::from_data(TensorData::new(teacher_means.clone(), [minibatch, ACTION_LEN]), &device),
            teacher_log_std: Tensor::from_data(
                TensorData::new(vec![-1.5f32; minibatch * ACTION_LEN], [minibatch, ACTION_LEN]),
                &device,
            ),
        });
        let terms = ppo_loss(
            &coefficients,
            LossInputs {
                logp: gaussian_log_prob(out.mean, log_std.clone(), a),
                logp_behavior: tensor1(old_logp.clone(), &device),
                advantages: tensor1(adv.clone(), &device),
                values: out.value.clone(),
                values_old: out.value.detach(),
                returns: tensor1(ret.clone(), &device),
                entropy: gaussian_entropy(log_std),
                is_weight: None,
                distill,
                anchor: None,
            },
        );
        let grads = terms.total.backward();
        black_box(terms.policy.into_scalar::<f32>());
        net = Some(current.step(&mut optimizer, grads));
    })
}

/// Training samples per second of the student network `config` on a `[height, width]` camera,
/// in minibatches of `minibatch`, on the threads of the current rayon pool: the learner's bound.
pub(super) fn student_train_rate(config: &CnnConfig, image: [usize; 2], minibatch: usize, budget: Duration) -> f64 {
    let shape = Shape { features: 0, image, proprio: PROPRIO_LEN };
    train_rate(&cnn(config.clone(), image, PROPRIO_LEN), shape, minibatch, Term::Ppo, &Device::flex(), budget)
}

/// Inference per second at `batch`, with host-side sampling as an actor does it.
fn infer_rate(make: &dyn Fn(&Device) -> Net, shape: Shape, batch: usize, on: &Device, budget: Duration) -> f64 {
    use rand::SeedableRng;
    let device = on.clone();
    let net = make(&device.clone().autodiff()).valid();
    let x = uniform(batch * shape.per_sample(), 6);
    let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
    let log_std = net.log_std().into_data().try_to_vec::<f32>().expect("f32");
    let (mut actions, mut logp) = (vec![0.0; batch * ACTION_LEN], vec![0.0; batch]);
    best_rate(budget, batch as u64, || {
        let out = net.forward(&x, batch, shape, &device);
        let means = out.mean.into_data().try_to_vec::<f32>().expect("f32");
        let values = out.value.into_data().try_to_vec::<f32>().expect("f32");
        sample(&means, &log_std, &mut rng, &mut actions, &mut logp);
        black_box((&actions, &logp, values));
    })
}

fn best_rate(budget: Duration, items: u64, mut work: impl FnMut()) -> f64 {
    work();
    (0..3)
        .map(|_| {
            let start = Instant::now();
            let mut done = 0;
            while start.elapsed() < budget || done == 0 {
                work();
                done += items;
            }
            done as f64 / start.elapsed().as_secs_f64()
        })
        .fold(0.0, f64::max)
}

fn mlp(config: MlpConfig, input: usize) -> impl Fn(&Device) -> Net {
    move |device| Net::Mlp(config.init(input, &[0.0; ACTION_LEN], device).expect("benchmark MLP fits"))
}

fn cnn(config: CnnConfig, image: [usize; 2], proprio: usize) -> impl Fn(&Device) -> Net {
    move |device| {
        let inputs = StudentInputs { height: image[0], width: image[1], proprio, state: TEACHER_LEN };
        Net::Cnn(config.init(inputs, &[0.0; ACTION_LEN], device).expect("benchmark CNN fits"))
    }
}

/// A measurement on a device within a time budget, in samples per second.
type RateOn<'a> = dyn Fn(&Device, Duration) -> f64 + 'a;

/// A reference figure: its name, the network it builds, what it measures of it, and how.
type Case<'a> = (&'a str, &'a dyn Fn(&Device) -> Net, Pass, &'a RateOn<'a>);

/// What a figure measures of its network: a training step or a forward pass.
#[derive(Clone, Copy)]
enum Pass {
    Train,
    Infer,
}

/// FLOPs of one sample of `pass` through the network `make` builds.
fn flops(make: &dyn Fn(&Device) -> Net, pass: Pass) -> u64 {
    let macs = make(&Device::flex()).forward_macs();
    match pass {
        Pass::Train => macs.training_flops(),
        Pass::Infer => macs.inference_flops(),
    }
}

/// burn's ndarray backend (deprecated since burn 0.22; burn's own operations), timed as the
/// baseline flex was chosen over, when this build has it (the `ndarray` feature).
fn ndarray_device() -> Option<Device> {
    #[cfg(feature = "ndarray")]
    #[allow(deprecated)]
    return Some(Device::ndarray());
    #[cfg(not(feature = "ndarray"))]
    None
}

/// The PyTorch side of the comparison.
#[derive(Debug, Clone, Copy)]
pub struct Peer<'a> {
    /// The interpreter, of an environment with torch.
    pub python: &'a Path,
    /// `pytorch_peer.py`.
    pub script: &'a Path,
}

/// Runs every measurement; `quick` shortens them; `peer` is the PyTorch side to compare with.
pub fn run(quick: bool, peer: Option<Peer<'_>>) -> anyhow::Result<LearnerReport> {
    let budget = if quick { Duration::from_millis(50) } else { Duration::from_millis(700) };
    let reference_mlp = mlp(
        MlpConfig { hidden: vec![256, 256], activation: Activation::Tanh, initial_log_std: 0.0, critic_hidden: None },
        64,
    );
    let reference_cnn = cnn(CnnConfig { hidden: vec![], initial_log_std: 0.0, ..CnnConfig::default() }, [64, 64], 0);
    let default_mlp = mlp(MlpConfig::default(), TEACHER_LEN);
    let default_cnn = cnn(CnnConfig::default(), [48, 64], PROPRIO_LEN);
    let mlp_shape = |features| Shape { features, image: [0, 0], proprio: 0 };
    let cnn_shape = |image, proprio| Shape { features: 0, image, proprio };

    let (flex, ndarray) = (Device::flex(), ndarray_device());
    let mut figures = Vec::new();
    let mut defaults = [0.0f64; 5];
    let mut fma_peak_gflops = [0.0f64; 2];
    // The FMA peak, 6 figures on 1 and 2 threads, and the 5 of the default networks.
    let view = crate::watch::console::View::new("bench learner", 19, "figures", 0);
    for threads in [1, 2] {
        let peak = super::peak::fma_flops(threads, budget) / 1e9;
        fma_peak_gflops[threads - 1] = peak;
        view.advance();
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
        pool.install(|| {
            let mut push = |name: &str, flops_per_sample: u64, rate: f64, ndarray_rate: Option<f64>| {
                let gflops = rate * flops_per_sample as f64 / 1e9;
                figures.push(Figure {
                    name: name.into(),
                    threads,
                    samples_per_s: rate,
                    ndarray_samples_per_s: ndarray_rate,
                    pytorch_samples_per_s: None,
                    flops_per_sample,
                    gflops,
                    peak_share: gflops / peak,
                });
                view.advance();
            };
            let (mlp, cnn) = (mlp_shape(64), cnn_shape([64, 64], 0));
            let (train, infer) = (Pass::Train, Pass::Infer);
            let reference: [Case<'_>; 6] = [
                ("mlp train mb4096", &reference_mlp, train, &|on, b| {
                    train_rate(&reference_mlp, mlp, 4096, Term::Ppo, on, b)
                }),
                ("mlp infer bs64", &reference_mlp, infer, &|on, b| infer_rate(&reference_mlp, mlp, 64, on, b)),
                ("mlp infer bs1", &reference_mlp, infer, &|on, b| infer_rate(&reference_mlp, mlp, 1, on, b)),
                ("cnn train mb256", &reference_cnn, train, &|on, b| {
                    train_rate(&reference_cnn, cnn, 256, Term::Ppo, on, b)
                }),
                ("cnn infer bs1", &reference_cnn, infer, &|on, b| infer_rate(&reference_cnn, cnn, 1, on, b)),
                ("cnn infer bs16", &reference_cnn, infer, &|on, b| infer_rate(&reference_cnn, cnn, 16, on, b)),
            ];
            for (name, net, pass, rate) in reference {
                // A repetition runs at least one step: ndarray's CNN training step takes seconds.
                let ndarray_rate = ndarray.as_ref().map(|ndarray| rate(ndarray, budget));
                push(name, flops(net, pass), rate(&flex, budget), ndarray_rate);
            }
            if threads == 1 {
                let (teacher, student) = (mlp_shape(TEACHER_LEN), cnn_shape([48, 64], PROPRIO_LEN));
                defaults = [
                    train_rate(&default_mlp, teacher, 4096, Term::Ppo, &flex, budget),
                    train_rate(&default_cnn, student, 256, Term::Ppo, &flex, budget),
                    infer_rate(&default_mlp, teacher, 1, &flex, budget),
                    infer_rate(&default_cnn, student, 1, &flex, budget),
                    train_rate(&default_cnn, student, 256, Term::Distill, &flex, budget),
                ];
                let (teacher_train, student_train) = (flops(&default_mlp, train), flops(&default_cnn, train));
                push("teacher (default) train mb4096", teacher_train, defaults[0], None);
                push("student (default) train mb256", student_train, defaults[1], None);
                push("student (default) train mb256 + distillation", student_train, defaults[4], None);
                push("teacher (default) infer bs1", flops(&default_mlp, infer), defaults[2], None);
                push("student (default) infer bs1", flops(&default_cnn, infer), defaults[3], None);
            }
        });
    }
    if let Some(peer) = peer {
        for which in ["mlp", "cnn"] {
            for threads in [1, 2] {
                for (name, rate) in run_peer(peer, which, threads, quick)? {
                    if let Some(f) = figures.iter_mut().find(|f| f.name == name && f.threads == threads) {
                        f.pytorch_samples_per_s = Some(rate);
                    }
                }
            }
        }
    }
    Ok(LearnerReport {
        machine: Machine::current(),
        teacher_train_samples_per_s: defaults[0],
        student_train_samples_per_s: defaults[1],
        student_distill_train_samples_per_s: defaults[4],
        teacher_infer_per_s_batch1: defaults[2],
        student_infer_per_s_batch1: defaults[3],
        fma_peak_gflops,
        fma_peak_vector: super::peak::vector().to_string(),
        teacher_train_flops_per_sample: flops(&default_mlp, Pass::Train),
        figures,
    })
}

/// Runs the PyTorch peer and parses its `RESULT <name> <ms> ms/iter <rate> samples/s` lines.
fn run_peer(peer: Peer<'_>, which: &str, threads: usize, quick: bool) -> anyhow::Result<Vec<(String, f64)>> {
    let iters = if quick { "3" } else { "20" };
    let output = std::process::Command::new(peer.python)
        .arg(peer.script)
        .args([which, &threads.to_string(), iters])
        .output()
        .map_err(|e| anyhow::anyhow!("cannot run {} {}: {e}", peer.python.display(), peer.script.display()))?;
    if !output.status.success() {
        anyhow::bail!(
            "the PyTorch peer failed (is torch installed for {}? pass --python): {}",
            peer.python.display(),
            String::from_utf8_lossy(&output.stderr).lines().last().unwrap_or("")
        );
    }
    let text = String::from_utf8_lossy(&output.stdout);
    Ok(text
        .lines()
        .filter_map(|line| {
            let rest = line.strip_prefix("RESULT ")?;
            let (name, numbers) = rest.split_once("  ").map(|(n, r)| (n.trim(), r)).unwrap_or((rest, ""));
            let fields: Vec<&str> = numbers.split_whitespace().collect();
            let rate = fields.iter().position(|f| *f == "samples/s").and_then(|i| fields.get(i - 1))?.parse().ok()?;
            Some((name.to_string(), rate))
        })
        .collect())
}

impl LearnerReport {
    /// Lower bounds on the wall clock of a teacher's arithmetic over `steps` environment steps
    /// trained `epochs` times each, on 2 threads: at the FMA peak, and at the measured training
    /// rate of one thread (minibatches of 4096) on each of two.
    pub fn teacher_bound_s(&self, steps: u64, epochs: usize) -> (f64, f64) {
        let passes = steps as f64 * epochs as f64;
        let at_peak = passes * self.teacher_train_flops_per_sample as f64 / (self.fma_peak_gflops[1] * 1e9);
        (at_peak, passes / (2.0 * self.teacher_train_samples_per_s))
    }

    /// The report as a table with burn on both backends, PyTorch and the ratios side by side.
    pub fn table(&self) -> String {
        let mut out = format!(
            "quadtrack bench learner on {}\nsamples/s, best of 3; flex = burn's flex backend with the project's kernels, \
             ndarray = burn's ndarray backend;\nx torch, x ndarray = flex / PyTorch, flex / ndarray at the same thread \
             count; GFLOP/s from each network's multiply-adds, peak = flex's share of the FMA peak on as many threads\n\n",
            self.machine
        );
        out += &format!(
            "FMA peak (f32 fused multiply-adds, {}): {:.1} GFLOP/s on 1 thread, {:.1} on 2\n\n",
            self.fma_peak_vector, self.fma_peak_gflops[0], self.fma_peak_gflops[1]
        );
        if self.figures.iter().all(|f| f.ndarray_samples_per_s.is_none()) {
            out += "(ndarray is not in this build: build with `--features ndarray` to time it)\n\n";
        }
        out += &format!(
            "{:<46} {:>7} {:>10} {:>8} {:>6} {:>10} {:>10} {:>8} {:>10}\n",
            "figure", "threads", "flex", "GFLOP/s", "peak", "ndarray", "pytorch", "x torch", "x ndarray"
        );
        let rate = |r: Option<f64>| r.map_or("-".to_string(), |r| format!("{r:.0}"));
        let ratio = |flex: f64, other: Option<f64>| other.map_or("-".to_string(), |o| format!("{:.2}", flex / o));
        for f in &self.figures {
            out += &format!(
                "{:<46} {:>7} {:>10.0} {:>8.1} {:>5.0}% {:>10} {:>10} {:>8} {:>10}\n",
                f.name,
                f.threads,
                f.samples_per_s,
                f.gflops,
                100.0 * f.peak_share,
                rate(f.ndarray_samples_per_s),
                rate(f.pytorch_samples_per_s),
                ratio(f.samples_per_s, f.pytorch_samples_per_s),
                ratio(f.samples_per_s, f.ndarray_samples_per_s),
            );
        }
        let ppo = nets::config::PpoConfig::default();
        let (at_peak, at_rate) = self.teacher_bound_s(ppo.total_timesteps, ppo.update_epochs);
        out += &format!(
            "\nthe default teacher's arithmetic ({} steps x {} epochs, {} FLOPs a sample) on 2 threads: \
             at least {at_peak:.0} s at the FMA peak, {at_rate:.0} s at the measured 1-thread rate on each\n",
            ppo.total_timesteps, ppo.update_epochs, self.teacher_train_flops_per_sample
        );
        out
    }
}
