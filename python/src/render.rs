//! The frames of Gymnasium's `rgb_array` render mode, drawn from the simulator's own state: the
//! scene from above, centred on the quadrotor and north up, with the obstacles, the target and
//! its distance band, both recent trails and the quadrotor's heading. Nothing here runs unless a
//! render mode was asked for.

use std::collections::VecDeque;

use sim::{Env, SimModel};

/// Control steps of trail kept per environment (2 s at the default 50 Hz).
pub const TRAIL_STEPS: usize = 100;

/// The sides a frame may have, in pixels.
pub const SIDE_PX: std::ops::RangeInclusive<usize> = 16..=4096;

/// Metres of the scene across a frame's shorter side.
const METRES_ACROSS: f64 = 12.0;

type Rgb = [u8; 3];
const GROUND: Rgb = [238, 236, 226];
const GRID: Rgb = [222, 220, 208];
const OBSTACLE: Rgb = [128, 128, 128];
const BAND: Rgb = [120, 180, 120];
const TARGET: Rgb = [40, 90, 220];
const TARGET_TRAIL: Rgb = [150, 175, 240];
const TRACKER: Rgb = [215, 40, 40];
const TRACKER_TRAIL: Rgb = [240, 160, 160];
const HEADING: Rgb = [110, 0, 0];

/// Where one environment's tracker and target have been, oldest first, in the world's
/// horizontal plane.
#[derive(Debug, Clone, Default)]
pub struct Trail {
    tracker: VecDeque<[f64; 2]>,
    target: VecDeque<[f64; 2]>,
}

impl Trail {
    /// Adds the environment's current positions, dropping those older than [`TRAIL_STEPS`].
    pub fn push(&mut self, model: &SimModel, env: &Env) {
        let target = env.target_position(model);
        for (trail, point) in
            [(&mut self.tracker, [env.quad.position.x, env.quad.position.y]), (&mut self.target, [target.x, target.y])]
        {
            if trail.len() == TRAIL_STEPS {
                trail.pop_front();
            }
            trail.push_back(point);
        }
    }

    /// Forgets the trail (a new episode starts).
    pub fn clear(&mut self) {
        self.tracker.clear();
        self.target.clear();
    }
}

/// An RGB frame being drawn: row-major, 3 bytes a pixel, and the map from the world's
/// horizontal plane onto it.
struct Canvas<'a> {
    pixels: &'a mut [u8],
    height: usize,
    width: usize,
    centre: [f64; 2],
    px_per_m: f64,
}

impl Canvas<'_> {
    /// The pixel (column, row) of a world point, as reals.
    fn to_px(&self, point: [f64; 2]) -> (f64, f64) {
        let column = 0.5 * self.width as f64 + (point[0] - self.centre[0]) * self.px_per_m;
        let row = 0.5 * self.height as f64 - (point[1] - self.centre[1]) * self.px_per_m;
        (column, row)
    }

    fn fill(&mut self, colour: Rgb) {
        self.pixels.chunks_exact_mut(3).for_each(|pixel| pixel.copy_from_slice(&colour));
    }

    /// Colours every pixel whose centre lies within `outer` metres of `centre` and beyond
    /// `inner` (0 for a disc).
    fn ring(&mut self, centre: [f64; 2], inner: f64, outer: f64, colour: Rgb) {
        let (cx, cy) = self.to_px(centre);
        let (inner_px, outer_px) = (inner * self.px_per_m, outer * self.px_per_m);
        let rows =
            (cy - outer_px).floor().max(0.0) as usize..((cy + outer_px).ceil().max(0.0) as usize).min(self.height);
        let columns =
            (cx - outer_px).floor().max(0.0) as usize..((cx + outer_px).ceil().max(0.0) as usize).min(self.width);
        for row in rows {
            for column in columns.clone() {
                let (dx, dy) = (column as f64 + 0.5 - cx, row as f64 + 0.5 - cy);
                let distance_sq = dx * dx + dy * dy;
                if distance_sq <= outer_px * outer_px && distance_sq >= inner_px * inner_px {
                    let at = 3 * (row * self.width + column);
                    self.pixels[at..at + 3].copy_from_slice(&colour);
                }
            }
        }
    }

    /// A segment `thickness` metres wide, drawn as discs along it.
    fn segment(&mut self, from: [f64; 2], to: [f64; 2], thickness: f64, colour: Rgb) {
        let length_px = ((to[0] - from[0]).hypot(to[1] - from[1]) * self.px_per_m).ceil().max(1.0);
        let steps = length_px as usize;
        for step in 0..=steps {
            let t = step as f64 / steps as f64;
            let point = [from[0] + t * (to[0] - from[0]), from[1] + t * (to[1] - from[1])];
            self.ring(point, 0.0, 0.5 * thickness, colour);
        }
    }

    /// Grid lines every metre, aligned with the world's axes.
    fn grid(&mut self) {
        let half = [0.5 * self.width as f64 / self.px_per_m, 0.5 * self.height as f64 / self.px_per_m];
        for axis in 0..2 {
            let (low, high) = (self.centre[axis] - half[axis], self.centre[axis] + half[axis]);
            for line in (low.ceil() as i64)..=(high.floor() as i64) {
                let (from, to) = if axis == 0 {
                    ([line as f64, self.centre[1] - half[1]], [line as f64, self.centre[1] + half[1]])
                } else {
                    ([self.centre[0] - half[0], line as f64], [self.centre[0] + half[0], line as f64])
                };
                self.segment(from, to, 1.5 / self.px_per_m, GRID);
            }
        }
    }
}

/// Draws environment `env` of `model` into `pixels` (`height x width x 3` bytes): the ground and
/// its metre grid, the obstacles (their horizontal extent), the target's distance band, both
/// trails, the target, the tracker and a line along its camera's axis.
pub fn draw(model: &SimModel, env: &Env, trail: &Trail, height: usize, width: usize, pixels: &mut [u8]) {
    let position = env.quad.position;
    let px_per_m = height.min(width) as f64 / METRES_ACROSS;
    let mut canvas = Canvas { pixels, height, width, centre: [position.x, position.y], px_per_m };
    canvas.fill(GROUND);
    canvas.grid();
    for obstacle in &env.obstacles {
        canvas.ring([obstacle.centre.x, obstacle.centre.y], 0.0, obstacle.radius, OBSTACLE);
    }
    let target = env.target_position(model);
    let target = [target.x, target.y];
    let band = &model.config.reward;
    let line = 1.5 / px_per_m;
    for radius in [band.distance_min_m, band.distance_max_m] {
        canvas.ring(target, radius - 0.5 * line, radius + 0.5 * line, BAND);
    }
    let dot = 2.0 / px_per_m;
    for (points, colour) in [(&trail.target, TARGET_TRAIL), (&trail.tracker, TRACKER_TRAIL)] {
        for &point in points {
            canvas.ring(point, 0.0, dot, colour);
        }
    }
    canvas.ring(target, 0.0, model.config.target.radius_m, TARGET);
    let axis = env.quad.rotation().column(0).into_owned();
    let heading = [position.x + 0.8 * axis.x, position.y + 0.8 * axis.y];
    canvas.segment([position.x, position.y], heading, 3.0 / px_per_m, HEADING);
    canvas.ring([position.x, position.y], 0.0, model.config.quadrotor.collision_radius_m, TRACKER);
}
