//! Running statistics for observation normalisation and reward scaling, saved with the model.

use serde::{Deserialize, Serialize};

/// Per-feature running mean and variance (Chan et al.'s parallel update, as CleanRL's wrappers).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunningMeanStd {
    /// Mean of each feature.
    pub mean: Vec<f64>,
    /// Variance of each feature.
    pub var: Vec<f64>,
    /// Samples seen (starts at a small epsilon, as gymnasium's wrapper).
    pub count: f64,
}

/// Normalised features are clipped to ±this.
pub const OBS_CLIP: f32 = 10.0;

impl RunningMeanStd {
    /// Statistics for `features` features, mean 0 and variance 1.
    pub fn new(features: usize) -> RunningMeanStd {
        RunningMeanStd { mean: vec![0.0; features], var: vec![1.0; features], count: 1e-4 }
    }

    /// Statistics of no samples at all, to accumulate a batch's moments from scratch.
    pub fn empty(features: usize) -> RunningMeanStd {
        RunningMeanStd { mean: vec![0.0; features], var: vec![0.0; features], count: 0.0 }
    }

    /// Folds in the statistics of another set of samples (Chan et al.'s parallel merge).
    pub fn merge(&mut self, other: &RunningMeanStd) {
        let total = self.count + other.count;
        if other.count <= 0.0 || total <= 0.0 {
            return;
        }
        for j in 0..self.features() {
            let delta = other.mean[j] - self.mean[j];
            let m2 = self.var[j] * self.count
                + other.var[j] * other.count
                + delta * delta * self.count * other.count / total;
            self.mean[j] += delta * other.count / total;
            self.var[j] = m2 / total;
        }
        self.count = total;
    }

    /// Features per sample.
    pub fn features(&self) -> usize {
        self.mean.len()
    }

    /// Whether every statistic is a finite number.
    pub fn is_finite(&self) -> bool {
        self.mean.iter().chain(&self.var).all(|x| x.is_finite()) && self.count.is_finite()
    }

    /// The scale rewards are divided by when these are the statistics of the discounted return.
    pub fn return_std(&self) -> f32 {
        (self.var[0] + 1e-8).sqrt() as f32
    }

    /// Folds in a batch of samples, row-major `[n, features]`.
    pub fn update(&mut self, batch: &[f32]) {
        let d = self.features();
        let n = batch.len() / d;
        if n == 0 {
            return;
        }
        for j in 0..d {
            let column = batch.iter().skip(j).step_by(d).map(|&x| x as f64);
            let batch_mean = column.clone().sum::<f64>() / n as f64;
            let batch_var = column.map(|x| (x - batch_mean).powi(2)).sum::<f64>() / n as f64;
            let total = self.count + n as f64;
            let delta = batch_mean - self.mean[j];
            let m2 = self.var[j] * self.count + batch_var * n as f64 + delta * delta * self.count * n as f64 / total;
            self.mean[j] += delta * n as f64 / total;
            self.var[j] = m2 / total;
        }
        self.count += n as f64;
    }

    /// Normalises rows of `features` in place, as [`RunningMeanStd::normalise`].
    pub fn normalise_in_place(&self, rows: &mut [f32]) {
        let (mean, scale) = self.shift_and_scale();
        for row in rows.chunks_exact_mut(self.features()) {
            for ((x, m), s) in row.iter_mut().zip(&mean).zip(&scale) {
                *x = ((*x - m) * s).clamp(-OBS_CLIP, OBS_CLIP);
            }
        }
    }

    fn shift_and_scale(&self) -> (Vec<f32>, Vec<f32>) {
        let mean = self.mean.iter().map(|&m| m as f32).collect();
        let scale = self.var.iter().map(|v| (1.0 / (v + 1e-8).sqrt()) as f32).collect();
        (mean, scale)
    }

    /// Writes `(x - mean) / sqrt(var + 1e-8)`, clipped to ±[`OBS_CLIP`], over rows of `features`.
    pub fn normalise(&self, raw: &[f32], out: &mut [f32]) {
        let d = self.features();
        let (mean, scale) = self.shift_and_scale();
        for (row_in, row_out) in raw.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
            for j in 0..d {
                row_out[j] = ((row_in[j] - mean[j]) * scale[j]).clamp(-OBS_CLIP, OBS_CLIP);
            }
        }
    }
}

/// Reward scaling (gymnasium's `NormalizeReward`): rewards divided by the standard deviation of
/// the discounted return. The statistics are not the scaler's: the learner owns them (it merges
/// the moments every actor sends and publishes them with the weights), so every actor and a
/// resumed run scale alike; the scaler keeps only each environment's running return.
#[derive(Debug, Clone, PartialEq)]
pub struct RewardScaler {
    /// The discounted return of each environment's current episode.
    returns: Vec<f64>,
    /// Discount used for the return.
    gamma: f64,
}

impl RewardScaler {
    /// A scaler for `envs` environments.
    pub fn new(envs: usize, gamma: f64) -> RewardScaler {
        RewardScaler { returns: vec![0.0; envs], gamma }
    }

    /// Scales one step's rewards in place by `stats` (the return statistics acted with), adds
    /// the step's returns to `moments` (and to `stats` too if `learn`), and resets the returns
    /// of the episodes `dones` ends.
    pub fn scale(
        &mut self,
        rewards: &mut [f32],
        dones: &[u8],
        stats: &mut RunningMeanStd,
        moments: &mut RunningMeanStd,
        learn: bool,
    ) {
        let returns: Vec<f32> = self
            .returns
            .iter_mut()
            .zip(rewards.iter())
            .map(|(g, &r)| {
                *g = *g * self.gamma + r as f64;
                *g as f32
            })
            .collect();
        moments.update(&returns);
        if learn {
            stats.update(&returns);
        }
        let std = stats.return_std();
        for ((r, g), &done) in rewards.iter_mut().zip(self.returns.iter_mut()).zip(dones) {
            *r /= std;
            if done == 1 {
                *g = 0.0;
            }
        }
    }
}
