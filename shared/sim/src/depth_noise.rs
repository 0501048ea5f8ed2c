//! A stereo depth sensor's errors laid over the exact image ([`crate::config::DepthNoiseConfig`]).
//!
//! The renderer spends about a nanosecond a pixel, less than drawing one Gaussian number takes,
//! so the noise does not draw per pixel. It reads two tables made once from a fixed seed, each
//! from an offset drawn anew for every image: standard normal numbers, and each pixel's edge
//! threshold (the edge jump where a uniform number falls below the dropout chance, else
//! infinity, so that the dropout's draw is folded into the edge test). Every pixel of an image so
//! gets its own independent draw, and an image's noise is a function of the generator it is given
//! (the episode's seed and the step), at the cost of a memory read.
//!
//! The work is done in normalised depth, in place, one pass over the image: a pixel's edge test
//! reads its right and lower neighbours, which the pass has not reached yet.

use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64;
use wide::f32x8;

use crate::config::CameraConfig;

/// Numbers in each table beyond an image's length: the offsets an image may start from.
const OFFSETS: usize = 1 << 14;

/// The seed the tables are drawn from (any fixed number: the tables are part of the model).
const TABLE_SEED: u64 = 0xdec0_de5e_ed00_0001;

/// The noise model of one camera, with its tables.
#[derive(Debug, Clone)]
pub struct DepthNoise {
    pixel: PixelNoise,
    normal: Vec<f32>,
    edge_threshold: Vec<f32>,
}

/// The model's constants for one pixel, every depth normalised by the camera's range.
#[derive(Debug, Clone)]
struct PixelNoise {
    /// The deviation is `sigma_0 + sigma_2 * d^2` at normalised depth `d`.
    sigma_0: f32,
    sigma_2: f32,
    /// Depths are rounded to multiples of `step` (where it is above 0), `steps_per_unit` of them
    /// to the range.
    step: f32,
    steps_per_unit: f32,
    /// The nearest depth the camera reads.
    min: f32,
    /// Exact depths beyond this are missing (infinity: none are).
    beyond: f32,
    /// What a missing pixel reads.
    missing: f32,
}

impl DepthNoise {
    /// The model of `camera`'s noise, or None where every part of it is off; `camera` must have
    /// been validated.
    pub fn new(camera: &CameraConfig) -> Option<DepthNoise> {
        let c = &camera.noise;
        if !c.is_on() {
            return None;
        }
        let range = camera.max_range_m;
        let len = OFFSETS + (camera.width_px * camera.height_px) as usize;
        let mut rng = Pcg64::seed_from_u64(TABLE_SEED);
        let normal = (0..len).map(|_| rng.sample::<f32, _>(StandardNormal)).collect();
        let jump = (c.edge_jump_m / range) as f32;
        let edge_threshold =
            (0..len).map(|_| if rng.random::<f64>() < c.edge_dropout { jump } else { f32::INFINITY }).collect();
        let pixel = PixelNoise {
            sigma_0: (c.sigma_m / range) as f32,
            sigma_2: (c.sigma_per_m * range) as f32,
            step: (c.quantisation_m / range) as f32,
            steps_per_unit: if c.quantisation_m > 0.0 { (range / c.quantisation_m) as f32 } else { 0.0 },
            min: (camera.min_range_m / range) as f32,
            beyond: c.dropout_beyond_m.map_or(f32::INFINITY, |m| (m / range) as f32),
            missing: c.missing_reads.normalised(),
        };
        Some(DepthNoise { pixel, normal, edge_threshold })
    }

    /// Lays the noise over `image`, an exact normalised depth image `width` pixels wide (depth
    /// over the camera's range, 1 where no ray hits), its offsets drawn from `rng`.
    pub fn apply(&self, rng: &mut impl Rng, width: usize, image: &mut [f32]) {
        let pixels = image.len();
        let normal = &self.normal[rng.random_range(0..OFFSETS)..][..pixels];
        let threshold = &self.edge_threshold[rng.random_range(0..OFFSETS)..][..pixels];
        // The loop compiled for each combination of the two parts that cost vector instructions
        // where they are on, so that neither costs any where it is off: the quantisation, and
        // keeping the sky (depth 1), which shows unless it is beyond the range.
        let p = &self.pixel;
        match (p.step > 0.0, p.beyond >= 1.0) {
            (false, false) => p.image::<false, false>(width, image, normal, threshold),
            (false, true) => p.image::<false, true>(width, image, normal, threshold),
            (true, false) => p.image::<true, false>(width, image, normal, threshold),
            (true, true) => p.image::<true, true>(width, image, normal, threshold),
        }
    }
}

/// Pixels in one vector of the noise's loop.
const LANES: usize = 8;

/// The vector of `values` from `at` on.
#[inline(always)]
fn lanes(values: &[f32], at: usize) -> f32x8 {
    f32x8::new(values[at..at + LANES].try_into().expect("a slice of LANES numbers"))
}

impl PixelNoise {
    /// Lays the noise over `image`, row by row, with the draws `normal` and `threshold`;
    /// `QUANTISED`: `step` is above 0; `SKY_SHOWS`: the sky is not beyond `beyond`.
    fn image<const QUANTISED: bool, const SKY_SHOWS: bool>(
        &self,
        width: usize,
        image: &mut [f32],
        normal: &[f32],
        threshold: &[f32],
    ) {
        let height = image.len() / width;
        for row in 0..height {
            let (upto, after) = image.split_at_mut((row + 1) * width);
            let current = &mut upto[row * width..];
            let (normal, threshold) = (&normal[row * width..][..width], &threshold[row * width..][..width]);
            self.row::<QUANTISED, SKY_SHOWS>(current, after.get(..width), normal, threshold);
        }
    }

    /// Lays the noise over one row, in place; `below` is the next row, still exact (none for the
    /// last row, whose pixels have no lower neighbour).
    #[inline(always)]
    fn row<const QUANTISED: bool, const SKY_SHOWS: bool>(
        &self,
        current: &mut [f32],
        below: Option<&[f32]>,
        normal: &[f32],
        threshold: &[f32],
    ) {
        let width = current.len();
        if width < LANES {
            return self.short_row::<QUANTISED, SKY_SHOWS>(current, below, normal, threshold);
        }
        // The row's last vector first, from the exact depths, kept until the end: its last pixel
        // is its own right neighbour.
        let end = width - LANES;
        let exact = lanes(current, end);
        let right = f32x8::new(std::array::from_fn(|j| current[(end + 1 + j).min(width - 1)]));
        let below_end = below.map_or(exact, |below| lanes(below, end));
        let last =
            self.pixels::<QUANTISED, SKY_SHOWS>(exact, right, below_end, lanes(normal, end), lanes(threshold, end));
        // Then a vector at a time from the start, read before any of it is written; the last of
        // these may overlap the last vector, whose pixels it gives the same values.
        let mut i = 0;
        while i < end {
            let exact = lanes(current, i);
            let below = below.map_or(exact, |below| lanes(below, i));
            let noisy = self.pixels::<QUANTISED, SKY_SHOWS>(
                exact,
                lanes(current, i + 1),
                below,
                lanes(normal, i),
                lanes(threshold, i),
            );
            current[i..i + LANES].copy_from_slice(noisy.as_array());
            i += LANES;
        }
        current[end..].copy_from_slice(last.as_array());
    }

    /// [`Self::row`] for a row narrower than a vector, as one vector filled up with zeros.
    fn short_row<const QUANTISED: bool, const SKY_SHOWS: bool>(
        &self,
        current: &mut [f32],
        below: Option<&[f32]>,
        normal: &[f32],
        threshold: &[f32],
    ) {
        let width = current.len();
        let padded = |values: &[f32], shift: usize| {
            let mut lanes = [0.0; LANES];
            for (j, lane) in lanes[..width].iter_mut().enumerate() {
                *lane = values[(j + shift).min(width - 1)];
            }
            f32x8::new(lanes)
        };
        let exact = padded(current, 0);
        let below = below.map_or(exact, |below| padded(below, 0));
        let noisy = self.pixels::<QUANTISED, SKY_SHOWS>(
            exact,
            padded(current, 1),
            below,
            padded(normal, 0),
            padded(threshold, 0),
        );
        current.copy_from_slice(&noisy.as_array()[..width]);
    }

    /// The noisy depths of a vector of pixels of depths `exact`, whose right and lower neighbours
    /// are at `right` and `below`, given their draws. Clamps and selections are single vector
    /// instructions (no image holds a NaN).
    #[inline(always)]
    fn pixels<const QUANTISED: bool, const SKY_SHOWS: bool>(
        &self,
        exact: f32x8,
        right: f32x8,
        below: f32x8,
        normal: f32x8,
        edge_threshold: f32x8,
    ) -> f32x8 {
        let one = f32x8::ONE;
        let sigma = (exact * exact).mul_add(f32x8::splat(self.sigma_2), f32x8::splat(self.sigma_0));
        let noisy = sigma.mul_add(normal, exact);
        let stepped = if QUANTISED {
            (noisy * f32x8::splat(self.steps_per_unit)).round_ties_even() * f32x8::splat(self.step)
        } else {
            noisy
        };
        let depth = stepped.fast_max(f32x8::splat(self.min)).fast_min(one);
        // The sky (no ray hit, 1) has no depth to be wrong about.
        let depth = if SKY_SHOWS { exact.simd_ge(one).select(one, depth) } else { depth };
        let jump = (exact - right).abs().fast_max((exact - below).abs());
        let missing = exact.simd_gt(f32x8::splat(self.beyond)) | jump.simd_gt(edge_threshold);
        missing.select(f32x8::splat(self.missing), depth)
    }
}
