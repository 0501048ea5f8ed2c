//! Spherical obstacles: random placement per episode, and the geometric queries of the reward
//! (collision with spheres and ground, occlusion of the line of sight, the closest obstacles).

use crate::config::ObstacleConfig;
use crate::math::{Real, Vec3};

/// A sphere in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sphere {
    /// Centre in the world frame.
    pub centre: Vec3,
    /// Radius.
    pub radius: Real,
}

/// Draws tried per obstacle before the arena counts as too crowded for it.
const PLACEMENT_ATTEMPTS: u32 = 1000;

/// Fills `out` with `config.count` random spheres, none within `clearance_m` (beyond its radius)
/// of the segment from `spawn_a` to `spawn_b`, where the target and the tracker start.
///
/// A sphere that finds no free place in [`PLACEMENT_ATTEMPTS`] draws is left out, so a crowded
/// arena gets fewer obstacles rather than a blocked spawn.
pub fn generate(
    config: &ObstacleConfig,
    spawn_a: &Vec3,
    spawn_b: &Vec3,
    clearance_m: Real,
    rng: &mut impl rand::Rng,
    out: &mut Vec<Sphere>,
) {
    out.clear();
    let [size_x, size_y] = config.arena_size_m;
    let (z_lo, z_hi) = (config.centre_height_min_m, config.centre_height_max_m);
    for _ in 0..config.count {
        for _ in 0..PLACEMENT_ATTEMPTS {
            let centre = Vec3::new(
                (rng.random::<Real>() - 0.5) * size_x,
                (rng.random::<Real>() - 0.5) * size_y,
                z_lo + rng.random::<Real>() * (z_hi - z_lo),
            );
            let radius = config.radius_min_m + rng.random::<Real>() * (config.radius_max_m - config.radius_min_m);
            let keep_out = radius + clearance_m;
            if point_segment_distance_sq(&centre, spawn_a, spawn_b) >= keep_out * keep_out {
                out.push(Sphere { centre, radius });
                break;
            }
        }
    }
}

/// Squared distance from `point` to the segment from `a` to `b`.
pub fn point_segment_distance_sq(point: &Vec3, a: &Vec3, b: &Vec3) -> Real {
    let ab = b - a;
    let len_sq = ab.norm_squared();
    let t = if len_sq > 0.0 { ((point - a).dot(&ab) / len_sq).clamp(0.0, 1.0) } else { 0.0 };
    (a + ab * t - point).norm_squared()
}

/// True when a sphere of `radius` at `position` touches an obstacle or the ground (z = 0).
pub fn collides(position: &Vec3, radius: Real, obstacles: &[Sphere]) -> bool {
    position.z < radius
        || obstacles.iter().any(|s| {
            let reach = s.radius + radius;
            (position - s.centre).norm_squared() < reach * reach
        })
}

/// Distance from a sphere of `radius` at `position` to the nearest obstacle surface or the ground
/// (z = 0); negative once it touches one.
pub fn clearance(position: &Vec3, radius: Real, obstacles: &[Sphere]) -> Real {
    obstacles.iter().map(|s| (position - s.centre).norm() - s.radius - radius).fold(position.z - radius, Real::min)
}

/// True when an obstacle, its radius grown by `margin_m`, occludes the line of sight from `camera`
/// to `target`: it intersects the segment between them and the point of the line closest to its
/// centre lies in front of the camera, on the target's side (paper Fig. 4).
pub fn occluded(camera: &Vec3, target: &Vec3, obstacles: &[Sphere], margin_m: Real) -> bool {
    let sight = target - camera;
    let len_sq = sight.norm_squared();
    obstacles.iter().any(|s| {
        let reach = s.radius + margin_m;
        let along = (s.centre - camera).dot(&sight);
        along > 0.0 && point_segment_distance_sq(&s.centre, camera, target) < reach * reach && len_sq > 0.0
    })
}

/// Writes into `out` the indices of the `out.len()` obstacles nearest to `position` by surface
/// distance (centre distance minus radius), nearest first; returns how many slots were filled.
///
/// An insertion sort into the small fixed output: no allocation, and O(obstacles x slots).
pub fn nearest(position: &Vec3, obstacles: &[Sphere], out: &mut [(Real, u32)]) -> usize {
    let mut filled = 0;
    for (index, s) in obstacles.iter().enumerate() {
        let distance = (s.centre - position).norm() - s.radius;
        if filled < out.len() {
            filled += 1;
        } else if distance >= out[filled - 1].0 {
            continue;
        }
        let mut slot = filled - 1;
        while slot > 0 && out[slot - 1].0 > distance {
            out[slot] = out[slot - 1];
            slot -= 1;
        }
        out[slot] = (distance, index as u32);
    }
    filled
}
