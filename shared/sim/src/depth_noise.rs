//! A stereo depth sensor's errors laid over the exact image ([`DepthNoiseConfig`]).
//!
//! The renderer spends one to two nanoseconds a pixel, less than drawing one Gaussian number
//! takes, so the noise does not draw per pixel: it reads two tables, standard normal and uniform
//! numbers drawn once from a fixed seed, each from an offset drawn anew for every image. Every
//! pixel of an image so gets its own independent draw, and an image's noise is a function of the
//! generator it is given (the episode's seed and the step), at the cost of a memory read.

use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64;

use crate::config::{CameraConfig, DepthNoiseConfig};

/// Numbers in each table beyond an image's length: the offsets an image may start from.
const OFFSETS: usize = 1 << 14;

/// The seed the tables are drawn from (any fixed number: the tables are part of the model).
const TABLE_SEED: u64 = 0xdec0_de5e_ed00_0001;

/// The widest image the noise takes (the camera's own limit).
const MAX_WIDTH: usize = 4096;

/// The noise model of one camera, with its tables.
#[derive(Debug, Clone)]
pub struct DepthNoise {
    config: DepthNoiseConfig,
    min_range_m: f32,
    max_range_m: f32,
    normal: Vec<f32>,
    uniform: Vec<f32>,
}

impl DepthNoise {
    /// The model of `camera`'s noise, or None where every part of it is off; `camera` must have
    /// been validated.
    pub fn new(camera: &CameraConfig) -> Option<DepthNoise> {
        if !camera.noise.is_on() {
            return None;
        }
        let len = OFFSETS + (camera.width_px * camera.height_px) as usize;
        let mut rng = Pcg64::seed_from_u64(TABLE_SEED);
        let normal = (0..len).map(|_| rng.sample::<f32, _>(StandardNormal)).collect();
        let uniform = (0..len).map(|_| rng.random::<f32>()).collect();
        Some(DepthNoise {
            config: camera.noise.clone(),
            min_range_m: camera.min_range_m as f32,
            max_range_m: camera.max_range_m as f32,
            normal,
            uniform,
        })
    }

    /// Lays the noise over `image`, an exact normalised depth image `width` pixels wide (depth
    /// over the camera's range, 1 where no ray hits), its offsets drawn from `rng`.
    pub fn apply(&self, rng: &mut impl Rng, width: usize, image: &mut [f32]) {
        let pixels = image.len();
        let normal = &self.normal[rng.random_range(0..OFFSETS)..][..pixels];
        let uniform = &self.uniform[rng.random_range(0..OFFSETS)..][..pixels];
        let c = &self.config;
        let (min, max) = (self.min_range_m, self.max_range_m);
        let (sigma_0, sigma_2, dropout) = (c.sigma_m as f32, c.sigma_per_m as f32, c.edge_dropout as f32);
        // An edge is a jump in normalised depth of more than this.
        let jump = c.edge_jump_m as f32 / max;
        let beyond = c.dropout_beyond_m.map_or(f32::INFINITY, |m| m as f32);
        let step = c.quantisation_m as f32;
        let inverse_step = if step > 0.0 { 1.0 / step } else { 0.0 };
        let inverse_max = 1.0 / max;
        let mut edge = [false; MAX_WIDTH];
        let edge = &mut edge[..width];
        let height = pixels / width;
        for row in 0..height {
            // This row's edges first, from the exact depths of the row and of the one below (which
            // this loop has not reached yet); then the row's pixels, each on its own.
            let (upto, after) = image.split_at_mut((row + 1) * width);
            let current = &mut upto[row * width..][..width];
            for (e, pair) in edge.iter_mut().zip(current.windows(2)) {
                *e = (pair[0] - pair[1]).abs() > jump;
            }
            edge[width - 1] = false;
            if let Some(below) = after.get(..width) {
                for ((e, d), b) in edge.iter_mut().zip(current.iter()).zip(below) {
                    *e |= (d - b).abs() > jump;
                }
            }
            // Indexed over slices of one length, without branches, clamped by comparisons (which
            // compile to single min/max instructions, where `clamp` keeps its check of the bounds
            // in the loop and `f32::max` a fix-up for NaN), and multiplied rather than divided, so
            // that the loop compiles to fast vector code.
            let (normal, uniform) = (&normal[row * width..][..width], &uniform[row * width..][..width]);
            let edge = &edge[..width];
            for i in 0..width {
                let exact = current[i];
                let z = exact * max;
                let noisy = z + (sigma_0 + sigma_2 * z * z) * normal[i];
                let stepped = if step > 0.0 { (noisy * inverse_step).round_ties_even() * step } else { noisy };
                // The sky (no ray hit, 1) has no depth to be wrong about.
                let above_min = if stepped > min { stepped } else { min };
                let depth = if exact >= 1.0 {
                    max
                } else if above_min < max {
                    above_min
                } else {
                    max
                };
                let missing = (z > beyond) | (edge[i] & (uniform[i] < dropout));
                current[i] = if missing { 0.0 } else { depth * inverse_max };
            }
        }
    }
}
