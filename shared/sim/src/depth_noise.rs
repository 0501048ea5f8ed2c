//! A stereo depth sensor's errors laid over the exact image ([`crate::config::DepthNoiseConfig`]).
//!
//! The renderer spends about a nanosecond a pixel, less than drawing one Gaussian number takes,
//! so the noise does not draw per pixel. It reads two tables made once from a fixed seed, each
//! from an offset drawn anew for every image: standard normal numbers, kept as the coefficient of
//! the noisy depth that carries them (below), and each pixel's edge threshold (the edge jump where
//! a uniform number falls below the dropout chance, else infinity, so that the dropout's draw is
//! folded into the edge test). Every pixel of an image so gets its own independent draw, and an image's noise
//! is a function of the generator it is given (the episode's seed and the step), at the cost of a
//! memory read.
//!
//! The work is done in normalised depth, in place, one pass over each row: a pixel's edge test
//! reads its right neighbour, which the pass has not reached yet. The noisy depth
//! `d + (sigma_0 + sigma_2 d^2) n` at exact depth `d` with the normal draw `n` is the polynomial
//! `(sigma_2 n) d^2 + d + sigma_0 n`. The table holds its quadratic coefficient `sigma_2 n`
//! (where there is one, else the constant `sigma_0 n`), scaled to quantisation steps where depths
//! are quantised; one multiplication gives the constant from it, two fused multiply-adds the
//! noisy depth in the unit it is rounded in. Every operation and every read a pixel costs counts
//! here (the noise's budget is a fifth of the renderer's time), which is why the table is one,
//! not one per coefficient, and why the range test and the edge test are one comparison: a pixel
//! is missing where its depth exceeds the smaller of its right neighbour's plus its edge
//! threshold and the range's end.

use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64;
use wide::f32x8;

use crate::config::CameraConfig;

/// Numbers in each table beyond an image's length: the offsets an image may start from.
pub(crate) const OFFSETS: usize = 1 << 14;

/// The seed the tables are drawn from (any fixed number: the tables are part of the model).
const TABLE_SEED: u64 = 0xdec0_de5e_ed00_0001;

/// The noise model of one camera, with its tables.
#[derive(Debug, Clone)]
pub struct DepthNoise {
    pixel: PixelNoise,
    tables: Tables,
}

/// The tables of draws, each `OFFSETS` entries longer than an image.
#[derive(Debug, Clone)]
struct Tables {
    /// `sigma_2 n` for each normal draw `n` where `sigma_2` is above 0, else `sigma_0 n`, in the
    /// unit depths are rounded in.
    noise: Vec<f32>,
    /// Each pixel's edge threshold, drawn independently of the normal draws.
    edge_threshold: Vec<f32>,
}

/// The model's constants for one pixel, every depth normalised by the camera's range.
#[derive(Debug, Clone)]
struct PixelNoise {
    /// Depths are rounded to multiples of `step` where it is above 0. The noisy depth is
    /// computed in units of `1 / steps_per_unit` (steps, or the range itself where depths are
    /// not rounded).
    step: f32,
    steps_per_unit: f32,
    /// Whether the deviation grows with the depth (`sigma_2` is above 0), and the constant
    /// coefficient over the quadratic one where it does.
    quadratic: bool,
    constant_per_quadratic: f32,
    /// The nearest depth the camera reads.
    min: f32,
    /// Exact depths beyond this are missing (infinity: none are).
    beyond: f32,
    /// What the range's far end needs: [`SKY_SHOWS`], [`CLAMPED`] or [`OPEN`].
    far: u8,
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
        let normal: Vec<f64> = (0..len).map(|_| rng.sample(StandardNormal)).collect();
        let jump = (c.edge_jump_m / range) as f32;
        let edge_threshold =
            (0..len).map(|_| if rng.random::<f64>() < c.edge_dropout { jump } else { f32::INFINITY }).collect();
        let steps_per_unit = if c.quantisation_m > 0.0 { range / c.quantisation_m } else { 1.0 };
        let (sigma_0, sigma_2) = (c.sigma_m / range, c.sigma_per_m * range);
        let quadratic = sigma_2 > 0.0;
        let sigma = if quadratic { sigma_2 } else { sigma_0 };
        let noise = normal.iter().map(|n| (steps_per_unit * sigma * n) as f32).collect();
        let tables = Tables { noise, edge_threshold };
        // Where the range is cut short of its end (normalised 1), the sky is missing, and a noisy
        // depth that is not missing can pass the end only if the largest draw at the furthest
        // depth kept, half a step further for the rounding and a margin for the single-precision
        // arithmetic, does.
        let beyond = c.dropout_beyond_m.map_or(f64::INFINITY, |m| m / range);
        let largest_draw = normal.iter().fold(0.0f64, |largest, n| largest.max(n.abs()));
        let rounding = if c.quantisation_m > 0.0 { 0.5 * c.quantisation_m / range } else { 0.0 };
        let furthest = beyond + (sigma_0 + sigma_2 * beyond * beyond) * largest_draw + rounding + 1e-4;
        let far = if beyond >= 1.0 {
            SKY_SHOWS
        } else if furthest >= 1.0 {
            CLAMPED
        } else {
            OPEN
        };
        let pixel = PixelNoise {
            step: (c.quantisation_m / range) as f32,
            steps_per_unit: steps_per_unit as f32,
            quadratic,
            constant_per_quadratic: if quadratic { (sigma_0 / sigma_2) as f32 } else { 0.0 },
            min: (camera.min_range_m / range) as f32,
            beyond: beyond as f32,
            far,
            missing: c.missing_reads.normalised(),
        };
        Some(DepthNoise { pixel, tables })
    }

    /// Lays the noise over `image`, an exact normalised depth image `width` pixels wide (depth
    /// over the camera's range, 1 where no ray hits), its offsets drawn from `rng`.
    pub fn apply(&self, rng: &mut impl Rng, width: usize, image: &mut [f32]) {
        let draws = self.tables.draws(rng.random_range(0..OFFSETS), rng.random_range(0..OFFSETS), image.len());
        // The loop compiled for each combination of the parts that cost vector instructions where
        // they are on, so that none costs any where it is off: the deviation's growth with depth,
        // the quantisation, keeping the sky (depth 1), which shows unless it is beyond the range,
        // and the clamp to the range's end, which only a noisy depth near it needs (where the sky
        // shows, always).
        let p = &self.pixel;
        match (p.quadratic, p.step > 0.0) {
            (true, true) => p.image_to_far::<true, true>(width, image, draws),
            (true, false) => p.image_to_far::<true, false>(width, image, draws),
            (false, true) => p.image_to_far::<false, true>(width, image, draws),
            (false, false) => p.image_to_far::<false, false>(width, image, draws),
        }
    }
}

impl Tables {
    /// One image's draws of `pixels` pixels: the normal draws from `normal_offset` on, the edge
    /// thresholds from `edge_offset` on.
    fn draws(&self, normal_offset: usize, edge_offset: usize, pixels: usize) -> Draws<'_> {
        Draws {
            noise: &self.noise[normal_offset..][..pixels],
            edge_threshold: &self.edge_threshold[edge_offset..][..pixels],
        }
    }
}

/// Pixels in one vector of the noise's loop.
const LANES: usize = 8;

/// What the range's far end needs, one of three (a `u8` because a const parameter cannot be an
/// enum on stable Rust): the sky shows (depth 1 stays 1, and a noisy depth near 1 is clamped to
/// it), ...
const SKY_SHOWS: u8 = 0;
/// ... the sky is beyond the range and missing, but a noisy depth can still pass 1 and is
/// clamped to it, ...
const CLAMPED: u8 = 1;
/// ... or no noisy depth can pass 1 (the sky is missing too).
const OPEN: u8 = 2;

/// The draws of a run of pixels, one number of each table per pixel.
#[derive(Clone, Copy)]
struct Draws<'a> {
    noise: &'a [f32],
    edge_threshold: &'a [f32],
}

/// The draws of a vector of pixels.
struct VectorDraws {
    noise: f32x8,
    edge_threshold: f32x8,
}

impl<'a> Draws<'a> {
    /// The draws of the vector of pixels from `at` on.
    #[inline(always)]
    fn lanes(self, at: usize) -> VectorDraws {
        VectorDraws { noise: lanes(self.noise, at), edge_threshold: lanes(self.edge_threshold, at) }
    }

    /// The draws of a run narrower than a vector, as one vector filled up with zeros.
    fn padded(self) -> VectorDraws {
        VectorDraws { noise: padded(self.noise, 0), edge_threshold: padded(self.edge_threshold, 0) }
    }
}

/// The vector of `values` from `at` on.
#[inline(always)]
fn lanes(values: &[f32], at: usize) -> f32x8 {
    f32x8::new(values[at..at + LANES].try_into().expect("a slice of LANES numbers"))
}

/// The vector of `values`, fewer than a vector's, each lane's from `shift` further on (the last
/// value where that is past the end), filled up with zeros.
fn padded(values: &[f32], shift: usize) -> f32x8 {
    let mut lanes = [0.0; LANES];
    for (j, lane) in lanes[..values.len()].iter_mut().enumerate() {
        *lane = values[(j + shift).min(values.len() - 1)];
    }
    f32x8::new(lanes)
}

impl PixelNoise {
    /// [`Self::image`] compiled for what the range's far end needs.
    fn image_to_far<const QUADRATIC: bool, const QUANTISED: bool>(
        &self,
        width: usize,
        image: &mut [f32],
        draws: Draws,
    ) {
        match self.far {
            SKY_SHOWS => self.image::<QUADRATIC, QUANTISED, SKY_SHOWS>(width, image, draws),
            CLAMPED => self.image::<QUADRATIC, QUANTISED, CLAMPED>(width, image, draws),
            _ => self.image::<QUADRATIC, QUANTISED, OPEN>(width, image, draws),
        }
    }

    /// Lays the noise over `image`, row by row, with the image's `draws`; `QUADRATIC`:
    /// `quadratic`; `QUANTISED`: `step` is above 0; `FAR`: what the range's end needs.
    ///
    /// Never inlined, so that the loop's code does not depend on its caller's: compiled inside
    /// `apply`, the loop checked its bounds twice per vector, and inlined further into a caller
    /// that keeps many values of its own, it kept its constants on the stack and read six of them
    /// for every vector beside its four reads of the image and the tables.
    #[inline(never)]
    fn image<const QUADRATIC: bool, const QUANTISED: bool, const FAR: u8>(
        &self,
        width: usize,
        image: &mut [f32],
        draws: Draws,
    ) {
        let rows = image.chunks_exact_mut(width);
        let draws_of_rows = draws.noise.chunks_exact(width).zip(draws.edge_threshold.chunks_exact(width));
        for (current, (noise, edge_threshold)) in rows.zip(draws_of_rows) {
            self.row::<QUADRATIC, QUANTISED, FAR>(current, Draws { noise, edge_threshold });
        }
    }

    /// Lays the noise over one row, in place.
    #[inline(always)]
    fn row<const QUADRATIC: bool, const QUANTISED: bool, const FAR: u8>(&self, current: &mut [f32], draws: Draws) {
        let width = current.len();
        if width < LANES {
            return self.short_row::<QUADRATIC, QUANTISED, FAR>(current, draws);
        }
        // The row's last vector first, from the exact depths, kept until the end: its last pixel
        // is its own right neighbour.
        let end = width - LANES;
        let right = f32x8::new(std::array::from_fn(|j| current[(end + 1 + j).min(width - 1)]));
        let last = self.pixels::<QUADRATIC, QUANTISED, FAR>(lanes(current, end), right, draws.lanes(end));
        // Then a vector at a time from the start, read before any of it is written; the last of
        // these may overlap the last vector, whose pixels it gives the same values.
        let mut i = 0;
        while i < end {
            let noisy =
                self.pixels::<QUADRATIC, QUANTISED, FAR>(lanes(current, i), lanes(current, i + 1), draws.lanes(i));
            current[i..i + LANES].copy_from_slice(noisy.as_array());
            i += LANES;
        }
        current[end..].copy_from_slice(last.as_array());
    }

    /// [`Self::row`] for a row narrower than a vector, as one vector filled up with zeros.
    fn short_row<const QUADRATIC: bool, const QUANTISED: bool, const FAR: u8>(
        &self,
        current: &mut [f32],
        draws: Draws,
    ) {
        let noisy = self.pixels::<QUADRATIC, QUANTISED, FAR>(padded(current, 0), padded(current, 1), draws.padded());
        let width = current.len();
        current.copy_from_slice(&noisy.as_array()[..width]);
    }

    /// The noisy depths of a vector of pixels of depths `exact`, whose right neighbours are at
    /// `right`, given their draws. Clamps and selections are single vector instructions (no
    /// image holds a NaN).
    #[inline(always)]
    fn pixels<const QUADRATIC: bool, const QUANTISED: bool, const FAR: u8>(
        &self,
        exact: f32x8,
        right: f32x8,
        draws: VectorDraws,
    ) -> f32x8 {
        let one = f32x8::ONE;
        let steps_per_unit = f32x8::splat(self.steps_per_unit);
        let noisy = if QUADRATIC {
            let constant = draws.noise * f32x8::splat(self.constant_per_quadratic);
            draws.noise.mul_add(exact, steps_per_unit).mul_add(exact, constant)
        } else {
            exact.mul_add(steps_per_unit, draws.noise)
        };
        let stepped = if QUANTISED { noisy.round_ties_even() * f32x8::splat(self.step) } else { noisy };
        let depth = stepped.fast_max(f32x8::splat(self.min));
        let depth = if FAR == OPEN { depth } else { depth.fast_min(one) };
        // The sky (no ray hit, 1) has no depth to be wrong about.
        let depth = if FAR == SKY_SHOWS { exact.simd_ge(one).select(one, depth) } else { depth };
        // Missing: further than the right neighbour by more than the edge threshold, or beyond
        // the range (which the sky, at most 1, never is where it shows).
        let edge = right + draws.edge_threshold;
        let limit = if FAR == SKY_SHOWS { edge } else { edge.fast_min(f32x8::splat(self.beyond)) };
        exact.simd_gt(limit).select(f32x8::splat(self.missing), depth)
    }
}
