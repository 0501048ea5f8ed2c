//! Gaussian action sampling on the host, and global gradient-norm clipping.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::Tensor;
use rand_distr::{Distribution, StandardNormal};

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
