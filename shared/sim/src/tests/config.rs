//! Configuration: TOML round trip, and bad values refused with the field and the constraint named.

use crate::{SimConfig, TomlConfig};

/// Parses `toml` and expects an error whose message contains each of `needles`.
fn check_rejected(toml: &str, needles: &[&str]) {
    let err = SimConfig::from_toml_str(toml).expect_err(toml).to_string();
    for needle in needles {
        assert!(err.contains(needle), "error for {toml:?} should mention {needle:?}: {err}");
    }
}

#[test]
fn bad_configs_name_the_field_and_the_constraint() {
    check_rejected("[obstacles]\nradius_min_m = -0.5", &["obstacles.radius_min_m", "must be > 0", "-0.5"]);
    check_rejected("[camera]\nwidth_px = 0", &["camera.width_px", "1..=4096"]);
    check_rejected("[camera]\nheight_px = 0", &["camera.height_px"]);
    check_rejected("[reward]\ndistance_min_m = 5.0\ndistance_max_m = 4.0", &["reward.distance_max_m", "d_u > d_l"]);
    check_rejected("[reward]\ndistance_min_m = 5.0", &["reward.distance_max_m", "must be > reward.distance_min_m"]);
    check_rejected("[quadrotor]\nmass_kg = 0.0", &["quadrotor.mass_kg"]);
    check_rejected("[quadrotor]\nmass_kg = 10.0", &["quadrotor.motor_speed_max_rad_s", "hover"]);
    check_rejected("[camera]\nhfov_deg = 180.0", &["camera.hfov_deg"]);
    check_rejected("[camera]\nmax_range_m = 0.05", &["camera.max_range_m"]);
    check_rejected("[episode]\nmax_steps = 0", &["episode.max_steps"]);
}

#[test]
fn unknown_keys_and_wrong_types_are_refused() {
    check_rejected("[obstacles]\nradius_m = 1.0", &["unknown field", "radius_m"]);
    check_rejected("colour = 3", &["unknown field", "colour"]);
    check_rejected("[camera]\nwidth_px = \"wide\"", &["width_px"]);
}

#[test]
fn default_config_round_trips_through_toml() {
    let config = SimConfig::default();
    let text = toml::to_string(&config).unwrap();
    assert_eq!(SimConfig::from_toml_str(&text).unwrap(), config);
    assert_eq!(SimConfig::from_toml_str("").unwrap(), config, "every field has a default");
}

/// Applies the scenario `toml` to the default config and expects an error naming each of `needles`.
fn check_scenario_rejected(toml: &str, needles: &[&str]) {
    let err =
        crate::Scenario::from_toml_str(toml).and_then(|s| s.apply(&SimConfig::default())).expect_err(toml).to_string();
    for needle in needles {
        assert!(err.contains(needle), "error for scenario {toml:?} should mention {needle:?}: {err}");
    }
}

#[test]
fn a_scenario_changes_the_task_and_nothing_else() {
    let scenario = crate::Scenario::from_toml_str("[obstacles]\ncount = 40\n[target]\nspeed_max_m_s = 3\n").unwrap();
    let changed = scenario.apply(&SimConfig::default()).unwrap();
    let mut expected = SimConfig::default();
    expected.obstacles.count = 40;
    expected.target.speed_max_m_s = 3.0; // an integer stands for a float
    assert_eq!(changed, expected);
}

#[test]
fn a_scenario_may_perturb_the_quadrotor_and_the_depth_sensor() {
    let text = "[quadrotor]\nmass_kg = 0.9\nextra_action_latency_steps = 1\n[camera.noise]\nsigma_m = 0.01\ndropout_beyond_m = 8\n";
    let changed = crate::Scenario::from_toml_str(text).unwrap().apply(&SimConfig::default()).unwrap();
    let mut expected = SimConfig::default();
    expected.quadrotor.mass_kg = 0.9;
    expected.quadrotor.extra_action_latency_steps = 1;
    expected.camera.noise.sigma_m = 0.01;
    expected.camera.noise.dropout_beyond_m = Some(8.0);
    assert_eq!(changed, expected);
}

#[test]
fn bad_scenarios_name_the_field() {
    check_scenario_rejected("[obstacles]\ncont = 40", &["obstacles.cont", "not a key"]);
    check_scenario_rejected("[obstacles]\ncount = \"many\"", &["obstacles.count", "must be integer, not string"]);
    check_scenario_rejected("[obstacles]\nradius_min_m = -1.0", &["obstacles.radius_min_m", "must be > 0"]);
    check_scenario_rejected("[camera]\nwidth_px = 32", &["camera.width_px", "only [camera.noise] can change"]);
    check_scenario_rejected("[reward]\ncollision_penalty = 1.0", &["reward", "cannot be set by a scenario"]);
    check_scenario_rejected("[camera.noise]\nsigma = 0.1", &["camera.noise.sigma", "not a key"]);
    check_scenario_rejected(
        "[camera.noise]\ndropout_beyond_m = \"far\"",
        &["camera.noise.dropout_beyond_m", "its type"],
    );
    check_scenario_rejected("obstacles = 3", &["obstacles", "cannot be set"]);
    check_scenario_rejected("[episode\nmax_steps = 3", &["invalid config"]);
}
