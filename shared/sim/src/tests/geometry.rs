//! Occlusion, collision, obstacle placement and the target's obstacle avoidance.

use crate::math::Vec3;
use crate::obstacles::{self, Sphere};
use crate::{Env, SimConfig, SimModel};

use super::default_model;

fn sphere(x: f64, y: f64, z: f64, radius: f64) -> Sphere {
    Sphere { centre: Vec3::new(x, y, z), radius }
}

#[test]
fn occlusion_cases() {
    // Camera at the origin, target 4 m ahead on x; obstacles of radius 0.5, margin 0.3.
    let camera = Vec3::zeros();
    let target = Vec3::new(4.0, 0.0, 0.0);
    let check = |obstacle: Sphere, margin: f64, expected: bool| {
        assert_eq!(
            obstacles::occluded(&camera, &target, &[obstacle], margin),
            expected,
            "{obstacle:?} margin {margin}"
        );
    };
    check(sphere(2.0, 0.0, 0.0, 0.5), 0.3, true); // on the line of sight
    check(sphere(2.0, 0.7, 0.0, 0.5), 0.3, true); // clear of the line, but not of the inflated radius
    check(sphere(2.0, 0.7, 0.0, 0.5), 0.0, false); // the same without inflation
    check(sphere(2.0, 0.9, 0.0, 0.5), 0.3, false); // clear of the inflated radius too
    check(sphere(-0.6, 0.0, 0.0, 0.5), 0.3, false); // behind the camera, inflated radius reaching it
    check(sphere(4.6, 0.0, 0.0, 0.5), 0.3, true); // beyond the target, inflated radius enveloping it
    check(sphere(5.5, 0.0, 0.0, 0.5), 0.3, false); // beyond the target, clear of it
}

#[test]
fn collision_cases() {
    let obstacles = [sphere(0.0, 0.0, 2.0, 1.0)];
    let check = |position: Vec3, expected: bool| {
        assert_eq!(obstacles::collides(&position, 0.2, &obstacles), expected, "{position:?}");
    };
    check(Vec3::new(0.0, 0.0, 3.19), true); // within radius + 0.2 of the sphere
    check(Vec3::new(0.0, 0.0, 3.21), false);
    check(Vec3::new(5.0, 0.0, 0.19), true); // ground
    check(Vec3::new(5.0, 0.0, 0.21), false);
    check(Vec3::new(0.0, 0.0, -1.0), true); // under the ground
}

#[test]
fn clearance_is_the_gap_to_the_nearest_surface_and_negative_on_contact() {
    let obstacles = [sphere(0.0, 0.0, 2.0, 1.0), sphere(10.0, 0.0, 5.0, 0.5)];
    let check = |position: Vec3, expected: f64| {
        let got = obstacles::clearance(&position, 0.2, &obstacles);
        assert!((got - expected).abs() < 1e-12, "{position:?}: {got} != {expected}");
        assert_eq!(got < 0.0, obstacles::collides(&position, 0.2, &obstacles), "{position:?}");
    };
    check(Vec3::new(0.0, 0.0, 3.5), 0.3); // above the first sphere
    check(Vec3::new(0.0, 0.0, 3.1), -0.1); // inside its reach
    check(Vec3::new(5.0, 0.0, 0.7), 0.5); // the ground is nearest
    check(Vec3::new(10.0, 0.0, 6.0), 0.3); // the second sphere, above the first's reach
}

#[test]
fn obstacles_respect_the_config_and_keep_spawns_clear() {
    let model = default_model();
    let c = &model.config;
    for episode_seed in 0..200u64 {
        let env = Env::new(&model, episode_seed, 0);
        assert_eq!(env.obstacles.len(), c.obstacles.count as usize);
        let target = env.target_position(&model);
        let tracker = env.quad.position;
        assert!(((target - tracker).xy().norm() - c.episode.spawn_distance_m).abs() < 1e-9);
        for s in &env.obstacles {
            assert!((c.obstacles.radius_min_m..=c.obstacles.radius_max_m).contains(&s.radius));
            assert!(s.centre.x.abs() <= 15.0 && s.centre.y.abs() <= 15.0, "{s:?}");
            assert!((0.0..=3.0).contains(&s.centre.z));
            let d = obstacles::point_segment_distance_sq(&s.centre, &target, &tracker).sqrt();
            assert!(
                d >= s.radius + c.episode.spawn_clearance_m,
                "seed {episode_seed}: {s:?} at {d} m from the spawn segment"
            );
        }
        let g = env.geometry(&model);
        assert!(!g.collided && !g.occluded, "seed {episode_seed}: spawn {g:?}");
        assert!(g.gamma_rad.abs() < 1e-9, "the tracker spawns facing the target");
    }
}

#[test]
fn same_seed_same_episode() {
    let model = default_model();
    let a = Env::new(&model, 42, 3);
    let b = Env::new(&model, 42, 3);
    let c = Env::new(&model, 42, 4);
    assert_eq!(a.obstacles, b.obstacles);
    assert_eq!(a.quad, b.quad);
    assert_ne!(a.obstacles, c.obstacles);
}

#[test]
fn target_never_touches_an_obstacle_and_respects_its_limits() {
    // A crowded arena makes avoidance matter; the tracker's actions are irrelevant to the target.
    let mut config = SimConfig::default();
    config.obstacles.count = 60;
    config.obstacles.arena_size_m = [20.0, 20.0];
    config.episode.spawn_clearance_m = 0.5;
    let model = SimModel::new(config).unwrap();
    let t = &model.config.target;
    let mut goals_reached = 0;
    for seed in 0..40u64 {
        let mut env = Env::new(&model, seed, 0);
        let mut goal = env.target.goal;
        let mut velocity = env.target.velocity;
        for _ in 0..1500 {
            env.step(&model, &[0.0; 4]);
            let p = env.target_position(&model);
            for s in &env.obstacles {
                assert!((p - s.centre).norm() > s.radius + t.radius_m, "seed {seed}: target at {p:?} touches {s:?}");
            }
            let accel = (env.target.velocity - velocity) / model.control_dt_s();
            assert!(accel.iter().all(|a| a.abs() <= t.accel_max_m_s2 + 1e-9), "{accel:?}");
            assert!(env.target.velocity.iter().all(|v| v.abs() <= t.speed_max_m_s + 1e-12));
            velocity = env.target.velocity;
            if env.target.goal != goal {
                goals_reached += 1;
                goal = env.target.goal;
            }
        }
    }
    assert!(goals_reached > 40, "the target should keep moving from goal to goal, reached {goals_reached}");
}
