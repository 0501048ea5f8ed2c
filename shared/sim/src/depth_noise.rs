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
        let (sigma_0, sigma_2, jump, dropout) =
            (c.sigma_m as f32, c.sigma_per_m as f32, c.edge_jump_m as f32, c.edge_dropout as f32);
        let beyond = c.dropout_beyond_m.map_or(f32::INFINITY, |m| m as f32);
        let step = c.quantisation_m as f32;
        // Row-major, each pixel reading its right and lower neighbours, which come later and so
        // are still exact when it reads them.
        let height = pixels / width;
        for row in 0..height {
            for col in 0..width {
                let i = row * width + col;
                let exact = image[i];
                let right = if col + 1 < width { image[i + 1] } else { exact };
                let below = if row + 1 < height { image[i + width] } else { exact };
                let z = exact * max;
                let at_edge = ((exact - right).abs() * max > jump) | ((exact - below).abs() * max > jump);
                let missing = (z > beyond) | (at_edge & (uniform[i] < dropout));
                let mut noisy = z + (sigma_0 + sigma_2 * z * z) * normal[i];
                if step > 0.0 {
                    // Rounding a positive number by truncation after adding a half, which vectorises.
                    noisy = ((noisy / step + 0.5) as i32) as f32 * step;
                }
                // The sky (no ray hit, 1) has no depth to be wrong about.
                let depth = if exact >= 1.0 { max } else { noisy.clamp(min, max) };
                image[i] = if missing { 0.0 } else { depth / max };
            }
        }
    }
}
