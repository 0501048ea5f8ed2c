//! The reward, Eq. 8-13, on hand-computed cases.

use crate::config::RewardConfig;
use crate::math::Real;
use crate::reward::{self, StepGeometry};
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

fn close(got: f64, want: f64) -> bool {
    (got - want).abs() < 1e-6
}

#[test]
fn horizontal_term_eq_10() {
    // alpha = 90 degrees: -0.2 (e^{|gamma| - pi/4} - e^{-pi/4}).
    let check = |gamma: f64, want: f64| {
        let got = reward::horizontal(0.2, gamma, FRAC_PI_2);
        assert!(close(got, want), "gamma {gamma}: {got} != {want}");
    };
    check(0.0, 0.0);
    check(FRAC_PI_4, -0.2 * (1.0 - 0.455_938_127_765_996));
    check(-FRAC_PI_4, -0.2 * (1.0 - 0.455_938_127_765_996));
    check(PI, -0.2 * (10.550_724_074_197_761 - 0.455_938_127_765_996));
}

#[test]
fn vertical_term_eq_11() {
    let beta = 1.2;
    let check = |psi: f64, want: f64| {
        let got = reward::vertical(0.2, psi, beta);
        assert!(close(got, want), "psi {psi}: {got} != {want}");
    };
    check(0.0, 0.0);
    check(0.59, 0.0);
    check(0.6, -0.2);
    check(-0.7, -0.2 * 0.1f64.exp());
}

fn geometry() -> StepGeometry {
    StepGeometry {
        gamma_rad: 0.0,
        psi_rad: 0.0,
        distance_m: 2.0,
        occluded: false,
        collided: false,
        clearance_m: Real::INFINITY,
    }
}

#[test]
fn total_reward_and_termination_by_case() {
    let config = RewardConfig::default();
    // (geometry, expected total, expected terminal)
    let check = |g: StepGeometry, total: f32, terminal: bool| {
        let terms = reward::reward(&config, FRAC_PI_2, 1.2, &g);
        assert!((terms.total() - total).abs() < 1e-5, "{g:?}: total {} != {total} ({terms:?})", terms.total());
        assert_eq!(reward::terminates(&config, &g), terminal, "{g:?}");
    };
    check(geometry(), 0.0, false);
    check(StepGeometry { distance_m: 1.0, ..geometry() }, 0.0, false);
    check(StepGeometry { distance_m: 4.0, ..geometry() }, 0.0, false);
    check(StepGeometry { distance_m: 0.99, ..geometry() }, -10.0, true);
    check(StepGeometry { distance_m: 4.01, ..geometry() }, -10.0, true);
    check(StepGeometry { occluded: true, ..geometry() }, -0.5, false);
    check(StepGeometry { collided: true, ..geometry() }, -10.0, true);
    check(StepGeometry { collided: true, distance_m: 5.0, ..geometry() }, -20.0, true);
    let h = reward::horizontal(0.2, 1.0, FRAC_PI_2) as f32;
    check(StepGeometry { gamma_rad: 1.0, psi_rad: 0.7, ..geometry() }, h - 0.2 * 0.1f32.exp(), false);
}

#[test]
fn visibility_weight_scales_only_visibility() {
    let config = RewardConfig { visibility_weight: 0.1, ..RewardConfig::default() };
    let g = StepGeometry { gamma_rad: PI, occluded: true, ..geometry() };
    let terms = reward::reward(&config, FRAC_PI_2, 1.2, &g);
    let h = reward::horizontal(0.2, PI, FRAC_PI_2);
    assert!((terms.horizontal as f64 - h).abs() < 1e-6);
    assert!((terms.visibility as f64 - 0.1 * h).abs() < 1e-6);
    assert!((terms.total() - (0.1 * h as f32 - 0.5)).abs() < 1e-5);
}

#[test]
fn shaping_is_learning_only() {
    let unshaped = RewardConfig { extra_collision_penalty: 0.0, ..RewardConfig::default() };
    let shaped = RewardConfig { clearance_m: 0.5, clearance_penalty: 0.2, ..RewardConfig::default() };
    // (clearance, collided) -> the shaping term: the clearance cost, linear from -0.2 at contact
    // to 0 at 0.5 m, and the default extra collision penalty of 20.
    let cases: [(Real, bool, f32); 5] =
        [(Real::INFINITY, false, 0.0), (0.5, false, 0.0), (0.25, false, -0.1), (0.0, false, -0.2), (-0.1, true, -20.2)];
    for (clearance_m, collided, want) in cases {
        let g = StepGeometry { clearance_m, collided, ..geometry() };
        let plain = reward::reward(&unshaped, FRAC_PI_2, 1.2, &g);
        let terms = reward::reward(&shaped, FRAC_PI_2, 1.2, &g);
        assert_eq!(plain.shaping, 0.0, "without the shaping's fields nothing is shaped");
        assert!((terms.shaping - want).abs() < 1e-6, "clearance {clearance_m}: shaping {} != {want}", terms.shaping);
        assert_eq!(terms.total(), plain.total(), "R of Eq. 8 does not see the shaping");
        assert!((terms.learning_signal() - (plain.total() + want)).abs() < 1e-5);
    }
}
