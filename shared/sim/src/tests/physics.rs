//! Quadrotor dynamics: hover, free fall, the rate controller, torque signs, attitude norm.

use crate::math::Vec3;
use crate::quadrotor::{Command, QuadState};
use crate::{SimConfig, SimModel};

use super::default_model;

fn hover_start(model: &SimModel) -> QuadState {
    model.quadrotor.hovering(Vec3::new(0.0, 0.0, 2.0), 0.3, true)
}

fn hover_command(model: &SimModel) -> Command {
    Command { collective_m_s2: model.quadrotor.gravity_m_s2, body_rate_rad_s: Vec3::zeros() }
}

#[test]
fn hover_thrust_holds_altitude_for_ten_seconds() {
    let model = default_model();
    let mut state = hover_start(&model);
    // Through the action map, as a policy would command it.
    let a0 = model.quadrotor.action_for_collective(model.quadrotor.gravity_m_s2);
    let command = model.quadrotor.command_from_action(&[a0, 0.0, 0.0, 0.0]);
    for _ in 0..500 {
        model.quadrotor.step(&mut state, &command);
    }
    let drift = state.position - Vec3::new(0.0, 0.0, 2.0);
    assert!(drift.norm() < 1e-3, "hover drifted by {drift:?}");
    assert!(state.velocity.norm() < 1e-4, "hover velocity {:?}", state.velocity);
}

#[test]
fn free_fall_matches_gravity() {
    let mut config = SimConfig::default();
    config.quadrotor.motor_speed_min_rad_s = 0.0;
    config.quadrotor.spawn_motors_at_hover = false;
    let model = SimModel::new(config).unwrap();
    let mut state = model.quadrotor.hovering(Vec3::new(0.0, 0.0, 100.0), 0.0, false);
    let command = model.quadrotor.command_from_action(&[-1.0, 0.0, 0.0, 0.0]);
    let steps = 100;
    for _ in 0..steps {
        model.quadrotor.step(&mut state, &command);
    }
    let t = steps as f64 * model.control_dt_s();
    let g = model.quadrotor.gravity_m_s2;
    assert!((state.position.z - (100.0 - 0.5 * g * t * t)).abs() < 1e-9, "z = {}", state.position.z);
    assert!((state.velocity.z + g * t).abs() < 1e-9, "vz = {}", state.velocity.z);
}

/// Time for the body rate about `axis` to reach 90% of a step command of `rate` at hover thrust.
fn rise_time_s(model: &SimModel, axis: usize, rate: f64) -> f64 {
    let mut state = hover_start(model);
    let mut command = hover_command(model);
    command.body_rate_rad_s[axis] = rate;
    let dt = model.quadrotor.substep_s;
    for substep in 1..=400 {
        model.quadrotor.substep(&mut state, &command);
        if state.body_rate[axis] / rate >= 0.9 {
            return substep as f64 * dt;
        }
    }
    f64::INFINITY
}

#[test]
fn rate_controller_reaches_commanded_rates_within_150_ms() {
    let model = default_model();
    // (axis, commanded rate): both signs, each axis; the yaw rate stays inside its 2 rad/s limit.
    for (axis, rate) in [(0, 3.0), (0, -3.0), (1, 3.0), (1, -3.0), (2, 1.5), (2, -1.5)] {
        let t = rise_time_s(&model, axis, rate);
        assert!(t <= 0.15, "axis {axis} rate {rate}: 90% after {t} s");
    }
}

#[test]
fn positive_body_rates_turn_the_body_the_right_way() {
    let model = default_model();
    // (axis, which body axis to watch, which world component, expected sign) for a positive rate:
    // roll (x) lifts body y, pitch (y) lowers the nose (body x), yaw (z) swings body x to +y.
    let check = |axis: usize, body_axis: usize, world: usize, sign: f64| {
        let mut state = model.quadrotor.hovering(Vec3::new(0.0, 0.0, 2.0), 0.0, true);
        let mut command = hover_command(&model);
        command.body_rate_rad_s[axis] = 1.0;
        for _ in 0..10 {
            model.quadrotor.step(&mut state, &command);
        }
        let moved = state.rotation().column(body_axis)[world];
        assert!(moved * sign > 0.01, "rate about {axis}: body axis {body_axis} world {world} = {moved}");
    };
    check(0, 1, 2, 1.0);
    check(1, 0, 2, -1.0);
    check(2, 0, 1, 1.0);
}

#[test]
fn mixer_torque_signs_per_axis() {
    let model = default_model();
    // Torque per unit extra thrust on each motor (FR, BL, BR, FL): roll from the left rotors (+y),
    // pitch from the rear rotors (-x), yaw from the BR/FL pair.
    let check = |motor: usize, expected_signs: [f64; 3]| {
        let mut thrust = crate::math::Vec4::zeros();
        thrust[motor] = 1.0;
        let wrench = model.quadrotor.allocation * thrust;
        for (axis, sign) in expected_signs.iter().enumerate() {
            assert!(wrench[axis + 1] * sign > 0.0, "motor {motor} torque axis {axis} = {}", wrench[axis + 1]);
        }
        assert_eq!(wrench[0], 1.0, "collective force of motor {motor}");
    };
    check(0, [-1.0, -1.0, -1.0]);
    check(1, [1.0, 1.0, -1.0]);
    check(2, [-1.0, 1.0, 1.0]);
    check(3, [1.0, -1.0, 1.0]);
}

#[test]
fn attitude_stays_unit_under_aggressive_random_commands() {
    use rand::{Rng, SeedableRng};
    let model = default_model();
    let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
    let mut state = hover_start(&model);
    for _ in 0..2000 {
        let action: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0..=1.0));
        model.quadrotor.step(&mut state, &model.quadrotor.command_from_action(&action));
        assert!((state.attitude.norm() - 1.0).abs() < 1e-12, "|q| = {}", state.attitude.norm());
        assert!(state.body_rate.iter().all(|w| w.is_finite()));
    }
}

#[test]
fn non_finite_actions_count_as_zero() {
    let model = default_model();
    let nan = model.quadrotor.command_from_action(&[f32::NAN, f32::INFINITY, 0.0, -2.0]);
    let expected = model.quadrotor.command_from_action(&[0.0, 0.0, 0.0, -1.0]);
    assert_eq!(nan, expected);
}
