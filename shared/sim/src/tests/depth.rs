//! The fast depth renderer against the parry3d reference, and a few scenes computed by hand.

use crate::camera::CameraPose;
use crate::math::{Mat3, Vec3};
use crate::obstacles::Sphere;
use crate::render_reference::render_parry;
use crate::{Env, SimModel};

use super::default_model;

/// Tolerance on a normalised depth (1e-4 of 10 m is 1 mm): f32 against f64 arithmetic.
const DEPTH_TOLERANCE: f32 = 1e-4;
/// Pixels allowed beyond it: rays grazing a silhouette can flip between hit and miss.
const MAX_MISMATCH_FRACTION: f64 = 0.002;

fn render_both(model: &SimModel, pose: &CameraPose, obstacles: &[Sphere], target: &Sphere) -> (Vec<f32>, Vec<f32>) {
    let mut fast = vec![0.0; model.camera.pixels()];
    let mut reference = vec![0.0; model.camera.pixels()];
    model.camera.render(pose, obstacles, target, &mut fast);
    render_parry(&model.camera, pose, obstacles, target, &mut reference);
    (fast, reference)
}

#[test]
fn fast_renderer_matches_parry_ray_casts() {
    use rand::{Rng, SeedableRng};
    let model = default_model();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
    let (mut mismatched, mut total, mut hits) = (0usize, 0usize, 0usize);
    for seed in 0..60u64 {
        let env = Env::new(&model, seed, 0);
        // Random attitudes and positions around the spawn, so spheres land everywhere on screen.
        let euler: [f64; 3] = std::array::from_fn(|_| rng.random_range(-0.8..0.8));
        let rotation = *nalgebra::Rotation3::from_euler_angles(euler[0], euler[1], euler[2] * 4.0).matrix();
        let offset = Vec3::new(rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0), rng.random_range(-1.0..2.0));
        let pose = CameraPose::from_body(env.quad.position + offset, &rotation);
        let target = Sphere { centre: env.target_position(&model), radius: 0.3 };
        let (fast, reference) = render_both(&model, &pose, &env.obstacles, &target);
        for (f, r) in fast.iter().zip(&reference) {
            total += 1;
            hits += (*r < 1.0) as usize;
            mismatched += ((f - r).abs() > DEPTH_TOLERANCE) as usize;
        }
    }
    let fraction = mismatched as f64 / total as f64;
    assert!(fraction <= MAX_MISMATCH_FRACTION, "{mismatched} of {total} pixels differ by more than {DEPTH_TOLERANCE}");
    assert!(hits > total / 4, "the scenes should mostly show something ({hits} of {total} pixels hit)");
}

/// A camera at `position` looking along world +x, level.
fn level_pose(position: Vec3) -> CameraPose {
    CameraPose::from_body(position, &Mat3::identity())
}

#[test]
fn sphere_straight_ahead_reads_its_near_surface() {
    let model = default_model();
    let pose = level_pose(Vec3::new(0.0, 0.0, 50.0)); // too high to see the ground
    let ball = Sphere { centre: Vec3::new(5.0, 0.0, 50.0), radius: 1.0 };
    let far = Sphere { centre: Vec3::new(-100.0, 0.0, 0.0), radius: 0.1 };
    let (fast, reference) = render_both(&model, &pose, &[ball], &far);
    let (w, h) = (model.camera.width, model.camera.height);
    let centre = fast[(h / 2) * w + w / 2];
    assert!((centre - 0.4).abs() < 2e-3, "depth at the image centre {centre}, expected about 4 m / 10 m");
    assert_eq!(fast[0], 1.0, "a corner sees nothing");
    assert!((fast[(h / 2) * w + w / 2] - reference[(h / 2) * w + w / 2]).abs() < DEPTH_TOLERANCE);
}

#[test]
fn ground_depth_along_the_optical_axis() {
    let model = default_model();
    let pose = level_pose(Vec3::new(0.0, 0.0, 1.0));
    let none = Sphere { centre: Vec3::new(-100.0, 0.0, 0.0), radius: 0.1 };
    let (fast, _) = render_both(&model, &pose, &[], &none);
    let camera = &model.camera;
    for row in 0..camera.height {
        let yn = camera.row_yn[row] as f64;
        // A level camera 1 m up sees the ground at depth 1 / y_n below the horizon (y down).
        let expected = if yn > 0.0 { camera.normalise((1.0 / yn) as f32) } else { 1.0 };
        let got = fast[row * camera.width + 7];
        assert!((got - expected).abs() < 1e-5, "row {row}: {got} != {expected}");
    }
}

#[test]
fn target_is_visible_and_occludes_what_is_behind_it() {
    let model = default_model();
    let pose = level_pose(Vec3::new(0.0, 0.0, 50.0));
    let target = Sphere { centre: Vec3::new(2.0, 0.0, 50.0), radius: 0.3 };
    let wall = Sphere { centre: Vec3::new(9.0, 0.0, 50.0), radius: 3.0 };
    let (fast, _) = render_both(&model, &pose, &[wall], &target);
    let (w, h) = (model.camera.width, model.camera.height);
    let centre = fast[(h / 2) * w + w / 2];
    assert!((centre - 0.17).abs() < 2e-3, "the target 1.7 m away is in front: {centre}");
    let beside = fast[(h / 2) * w + w / 2 + 8];
    assert!((0.55..0.7).contains(&beside), "the wall beside the target: {beside}");
}
