//! The PPO objective, its variant with importance weights (paper Eq. 6), the distillation term
//! that pulls the student's action distribution toward its teacher's, and the anchor that holds a
//! fine-tuning student near its policy at the hand-over, on burn tensors.

use burn::tensor::Tensor;
use nets::config::DistillLoss;

/// Coefficients of the loss.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossCoefficients {
    /// Surrogate clipping ε.
    pub clip_coef: f64,
    /// Dual clip c for negative advantages (0: off).
    pub dual_clip: f64,
    /// Clip the value loss around the old values.
    pub clip_vloss: bool,
    /// Entropy bonus coefficient.
    pub ent_coef: f64,
    /// Value loss coefficient.
    pub vf_coef: f64,
    /// The weight of the clipped surrogate and the entropy bonus in the loss: 1 for PPO, 0 for
    /// pure imitation (whose policy learns from the distillation term alone; the two terms are
    /// then left out), in between while a fine-tuning student's policy gradient ramps up.
    pub policy_gradient: f64,
}

/// The student's means and those of its policy at the hand-over, at each sample of a minibatch.
#[derive(Debug, Clone)]
pub struct AnchorInputs {
    /// The anchor's weight in the loss (> 0).
    pub weight: f64,
    /// The student's means under the parameters being optimised, `[batch, ACTION_LEN]`.
    pub means: Tensor<2>,
    /// The hand-over policy's means, `[batch, ACTION_LEN]`, held constant.
    pub anchor_means: Tensor<2>,
}

/// The student's and the teacher's action distributions at each sample of a minibatch, and how
/// much their distance weighs.
#[derive(Debug, Clone)]
pub struct DistillInputs {
    /// How the distance is measured.
    pub kind: DistillLoss,
    /// The term's weight in the loss (> 0; a weight of 0 is no term, `None`).
    pub weight: f64,
    /// The student's means under the parameters being optimised, `[batch, ACTION_LEN]`.
    pub means: Tensor<2>,
    /// The student's state-independent log standard deviation, `[ACTION_LEN]`.
    pub log_std: Tensor<1>,
    /// The teacher's means, `[batch, ACTION_LEN]` (clipped to the action box here).
    pub teacher_means: Tensor<2>,
    /// The teacher's log standard deviations, `[batch, ACTION_LEN]`.
    pub teacher_log_std: Tensor<2>,
}

/// One minibatch's inputs, each `[batch]` unless noted.
#[derive(Debug, Clone)]
pub struct LossInputs {
    /// log π_θ(a|s) under the parameters being optimised.
    pub logp: Tensor<1>,
    /// log π_θk(a|s), the log-probability under the parameters that collected the rollout.
    pub logp_behavior: Tensor<1>,
    /// Advantage estimates (already normalised if wanted).
    pub advantages: Tensor<1>,
    /// V_φ(s) under the parameters being optimised.
    pub values: Tensor<1>,
    /// V(s) at collection time, for value clipping.
    pub values_old: Tensor<1>,
    /// Value targets.
    pub returns: Tensor<1>,
    /// Policy entropy, `[1]`.
    pub entropy: Tensor<1>,
    /// Importance weights π_θk / π_ξ of Eq. 6, held constant; `None` for plain PPO.
    pub is_weight: Option<Tensor<1>>,
    /// The distillation term's inputs; `None` for no term.
    pub distill: Option<DistillInputs>,
    /// The anchor's inputs; `None` for no anchor.
    pub anchor: Option<AnchorInputs>,
}

/// The loss and what is logged about it.
#[derive(Debug, Clone)]
pub struct LossTerms {
    /// What is minimised: the policy gradient's coefficient * (policy loss - ent_coef *
    /// entropy) + vf_coef * value loss + the distillation weight * the distillation loss + the
    /// anchor's weight * the anchor loss, `[1]`.
    pub total: Tensor<1>,
    /// The (weighted) clipped surrogate, negated, `[1]`.
    pub policy: Tensor<1>,
    /// The value loss, `[1]`.
    pub value: Tensor<1>,
    /// Approximate KL(π_θk || π_θ), `((ratio - 1) - log ratio).mean()`, `[1]`.
    pub approx_kl: Tensor<1>,
    /// Fraction of samples whose ratio was clipped, `[1]`.
    pub clipfrac: Tensor<1>,
    /// The distillation loss, unweighted, `[1]` (0 without the term).
    pub distill: Tensor<1>,
    /// The anchor loss, unweighted, `[1]` (0 without the anchor).
    pub anchor: Tensor<1>,
}

/// Largest log-ratio the loss exponentiates: e^20 = 4.9e8 is far past any clip, and f32's exp
/// overflows at about 88, which would turn the loss and every gradient into NaN.
const MAX_LOG_RATIO: f64 = 20.0;

/// The clipped surrogate L of Eq. 2 per sample (to be maximised), times the importance weight.
///
/// `ratio = π_θ / π_θk`; `L = min(ratio A, clip(ratio, 1 - ε, 1 + ε) A)`, and with a dual clip c,
/// `max(L, c A)` where A < 0. Without it nothing bounds L for a negative advantage: it is
/// `ratio A` once the ratio passes 1 + ε, and the variant PPO's teacher-executed actions, which
/// the student found unlikely when it collected them (log π_θk far below log π_θ after a few
/// minibatches), make ratios of e^10 and more.
pub fn ppo_loss(c: &LossCoefficients, x: LossInputs) -> LossTerms {
    let log_ratio = (x.logp - x.logp_behavior).clamp(-MAX_LOG_RATIO, MAX_LOG_RATIO);
    let ratio = log_ratio.clone().exp();
    let unclipped = ratio.clone() * x.advantages.clone();
    let clipped = ratio.clone().clamp(1.0 - c.clip_coef, 1.0 + c.clip_coef) * x.advantages.clone();
    let mut surrogate = unclipped.min_pair(clipped);
    if c.dual_clip > 0.0 {
        let negative = x.advantages.clone().lower_elem(0.0);
        let floor = x.advantages.mul_scalar(c.dual_clip);
        surrogate = surrogate.clone().mask_where(negative, surrogate.max_pair(floor));
    }
    if let Some(w) = x.is_weight {
        surrogate = surrogate * w.detach();
    }
    let policy = -surrogate.mean();
    let value = if c.clip_vloss {
        let unclipped = (x.values.clone() - x.returns.clone()).powf_scalar(2.0);
        let v_clipped = x.values_old.clone() + (x.values - x.values_old).clamp(-c.clip_coef, c.clip_coef);
        let clipped = (v_clipped - x.returns).powf_scalar(2.0);
        unclipped.max_pair(clipped).mean() * 0.5
    } else {
        (x.values - x.returns).powf_scalar(2.0).mean() * 0.5
    };
    let mut total = if c.policy_gradient > 0.0 {
        (policy.clone() - x.entropy * c.ent_coef) * c.policy_gradient + value.clone() * c.vf_coef
    } else {
        value.clone() * c.vf_coef
    };
    let distill = match x.distill {
        Some(d) => {
            let weight = d.weight;
            let distill = distill_loss(d);
            total = total + distill.clone() * weight;
            distill
        }
        None => value.zeros_like(),
    };
    let anchor = match x.anchor {
        Some(a) => {
            let anchor = (a.means - a.anchor_means.detach()).powf_scalar(2.0).sum_dim(1).mean();
            total = total + anchor.clone() * a.weight;
            anchor
        }
        None => value.zeros_like(),
    };
    let approx_kl = ((ratio.clone() - 1.0) - log_ratio).mean().detach();
    let clipfrac = (ratio - 1.0).abs().greater_elem(c.clip_coef).float().mean().detach();
    LossTerms { total, policy, value, approx_kl, clipfrac, distill, anchor }
}

/// The distance of the student's action distribution from the teacher's, summed over the action
/// dimensions and averaged over the samples. The teacher's means are clipped to the box [-1, 1]
/// that the simulator clamps actions to: past it a mean changes nothing the quadrotor does, and a
/// student pulled there would only learn to saturate (rl_games found the same).
pub fn distill_loss(d: DistillInputs) -> Tensor<1> {
    let teacher_means = d.teacher_means.clamp(-1.0, 1.0);
    let log_std = d.log_std.unsqueeze_dim::<2>(0);
    let per_dimension = match d.kind {
        DistillLoss::Mse => (d.means - teacher_means).powf_scalar(2.0) + (log_std - d.teacher_log_std).powf_scalar(2.0),
        // KL(N(μ_ξ, σ_ξ²) ‖ N(μ_θ, σ_θ²)) = log σ_θ/σ_ξ + (σ_ξ² + (μ_ξ - μ_θ)²) / (2 σ_θ²) - 1/2.
        DistillLoss::Kl => {
            let teacher_var = (d.teacher_log_std.clone() * 2.0).exp();
            let var = (log_std.clone() * 2.0).exp();
            (log_std - d.teacher_log_std) + (teacher_var + (teacher_means - d.means).powf_scalar(2.0)) / (var * 2.0)
                - 0.5
        }
    };
    per_dimension.sum_dim(1).mean()
}
