//! Randomised tasks and dynamics (`[sim.randomize]`): every draw off changes nothing, each range
//! is drawn from per episode within its bounds and as the seed says, the drawn quadrotor is the
//! one that flies, latency delays actions by its steps, and a bad range is named.

use rand::SeedableRng;
use sim::config::{RandomizeConfig, SimConfig};
use sim::{Env, SimModel, TomlConfig};

/// Every range of the task on, wide.
fn randomized() -> SimConfig {
    let config = SimConfig {
        randomize: RandomizeConfig {
            obstacle_count: Some([5, 40]),
            obstacle_radius_scale: Some([0.5, 1.2]),
            arena_scale: Some([0.8, 1.2]),
            target_speed_max_m_s: Some([1.0, 3.0]),
            target_accel_max_m_s2: Some([1.0, 3.0]),
            spawn_distance_m: Some([2.0, 4.0]),
            mass_scale: Some([0.8, 1.25]),
            inertia_scale: Some([0.7, 1.4]),
            motor_time_constant_scale: Some([0.5, 2.0]),
            thrust_coefficient_scale: Some([0.85, 1.15]),
            rate_gain_scale: Some([0.6, 1.5]),
            action_latency_steps: Some([0, 2]),
            collision_radius_scale: Some([1.0, 1.5]),
        },
        ..SimConfig::default()
    };
    config.validate().expect("the ranges give valid tasks");
    config
}

#[test]
fn with_every_draw_off_nothing_is_drawn_and_the_task_is_the_configs() {
    let config = SimConfig::default();
    assert!(!config.randomize.any());
    let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
    let before = rng.clone();
    let task = config.randomize.draw(&config, &mut rng);
    assert_eq!(rng, before, "no number is drawn, so every episode is laid out as without the section");
    assert_eq!(task, sim::config::EpisodeTask::nominal(&config));
    let model = SimModel::new(config.clone()).unwrap();
    let mut env = Env::new(&model, 7, 0);
    for _ in 0..20 {
        assert_eq!(env.task(&model), sim::config::EpisodeTask::nominal(&config));
        assert_eq!(env.obstacles.len(), config.obstacles.count as usize);
        env.reset(&model);
    }
}

#[test]
fn each_episode_draws_its_task_within_the_ranges_and_as_its_seed_says() {
    let config = randomized();
    let r = config.randomize.clone();
    let model = SimModel::new(config.clone()).unwrap();
    let (mut env, mut twin, mut other) = (Env::new(&model, 7, 0), Env::new(&model, 7, 0), Env::new(&model, 7, 1));
    let within = |x: f64, [low, high]: [f64; 2]| (low..=high).contains(&x);
    let (mut counts, mut latencies, mut differs) = (Vec::new(), Vec::new(), false);
    let nominal = &config.quadrotor;
    for _ in 0..300 {
        let task = env.task(&model);
        assert_eq!(task, twin.task(&model), "the same environment of the same seed draws the same task");
        differs |= task != other.task(&model);
        counts.push(task.obstacles.count);
        assert!((5..=40).contains(&task.obstacles.count), "{task:?}");
        assert!(env.obstacles.len() <= task.obstacles.count as usize);
        let scale = task.obstacles.radius_max_m / config.obstacles.radius_max_m;
        assert!(within(scale, r.obstacle_radius_scale.unwrap()), "{task:?}");
        assert!(env.obstacles.iter().all(
            |o| o.radius >= task.obstacles.radius_min_m - 1e-12 && o.radius <= task.obstacles.radius_max_m + 1e-12
        ));
        let arena = task.obstacles.arena_size_m[0] / config.obstacles.arena_size_m[0];
        assert!(within(arena, r.arena_scale.unwrap()), "{task:?}");
        assert!(within(task.target.speed_max_m_s, r.target_speed_max_m_s.unwrap()), "{task:?}");
        assert!(within(task.target.accel_max_m_s2, r.target_accel_max_m_s2.unwrap()), "{task:?}");
        assert!(within(task.spawn_distance_m, r.spawn_distance_m.unwrap()), "{task:?}");
        let q = &task.quadrotor;
        assert!(within(q.mass_kg / nominal.mass_kg, r.mass_scale.unwrap()), "{q:?}");
        for axis in 0..3 {
            assert!(within(q.inertia_kg_m2[axis] / nominal.inertia_kg_m2[axis], r.inertia_scale.unwrap()), "{q:?}");
            assert!(within(q.rate_gain_per_s[axis] / nominal.rate_gain_per_s[axis], r.rate_gain_scale.unwrap()));
        }
        let tau = q.motor_time_constant_s / nominal.motor_time_constant_s;
        assert!(within(tau, r.motor_time_constant_scale.unwrap()), "{q:?}");
        let thrust = q.thrust_coefficient_n_s2 / nominal.thrust_coefficient_n_s2;
        assert!(within(thrust, r.thrust_coefficient_scale.unwrap()), "{q:?}");
        let radius = q.collision_radius_m / nominal.collision_radius_m;
        assert!(within(radius, r.collision_radius_scale.unwrap()), "{q:?}");
        latencies.push(task.quadrotor.action_latency_steps());
        // The drawn quadrotor is the one that flies: it spawns with the motor speed at which its
        // own mass and rotors hover.
        let hover = (q.mass_kg * q.gravity_m_s2 / 4.0 / q.thrust_coefficient_n_s2).sqrt();
        assert!(env.quad.motor_speed.iter().all(|&w| (w - hover).abs() < 1e-9), "{:?} against {hover}", env.quad);
        // The tracker starts at the drawn distance from the target, horizontally.
        let offset = env.quad.position - env.target_position(&model);
        assert!((offset.xy().norm() - task.spawn_distance_m).abs() < 1e-9, "{offset:?} against {task:?}");
        env.reset(&model);
        twin.reset(&model);
        other.reset(&model);
    }
    assert!(differs, "another environment draws other tasks");
    assert_eq!((counts.iter().min(), counts.iter().max()), (Some(&5), Some(&40)), "both ends of the count are drawn");
    for latency in 0..=2 {
        assert!(latencies.contains(&latency), "latency {latency} is drawn");
    }
}

#[test]
fn a_bad_range_is_named() {
    let check = crate::assert_refused::<SimConfig>;
    check("[randomize]\nobstacle_count = [10, 5]", "randomize.obstacle_count");
    check("[randomize]\ntarget_speed_max_m_s = [3.0, 1.0]", "randomize.target_speed_max_m_s");
    check("[randomize]\nspawn_distance_m = [-1.0, 2.0]", "randomize.spawn_distance_m");
    check("[randomize]\narena_scale = [1.0, inf]", "randomize.arena_scale");
    // An arena a tenth the size leaves no room for the target's spawn margin.
    check("[randomize]\narena_scale = [0.1, 1.0]", "randomize.arena_scale");
    // A spawn distance outside the reward's distance band is not a task.
    check("[randomize]\nspawn_distance_m = [2.0, 50.0]", "randomize.spawn_distance_m");
    check("[randomize]\nobstacle_counts = [1, 2]", "unknown field");
    check("[randomize]\nmass_scale = [-0.5, 1.0]", "randomize.mass_scale");
    check("[randomize]\ninertia_scale = [1.5, 1.0]", "randomize.inertia_scale");
    // Eight times the mass is more than the rotors lift.
    check("[randomize]\nmass_scale = [1.0, 8.0]", "randomize.mass_scale");
    check("[randomize]\nmass_scale = [1.0, 1.6]\nthrust_coefficient_scale = [0.2, 1.0]", "randomize.mass_scale");
    check("[randomize]\naction_latency_steps = [2, 1]", "randomize.action_latency_steps");
    check("[randomize]\naction_latency_steps = [0, 3]", "randomize.action_latency_steps");
    check("[quadrotor]\nextra_action_latency_steps = 2", "quadrotor.extra_action_latency_steps");
    check("[randomize]\ncollision_radius_scale = [0.0, 1.5]", "randomize.collision_radius_scale");
    // Ten times the radius reaches below the ground at the tracker's spawn height.
    check("[randomize]\ncollision_radius_scale = [1.0, 10.0]", "randomize.collision_radius_scale");
    let ok = SimConfig::from_toml_str("[randomize]\nobstacle_count = [5, 40]\nspawn_distance_m = [2.0, 4.0]").unwrap();
    assert!(ok.randomize.any());
}

/// The tracker's states over `actions` in environment 0 of seed 5 of `config`.
fn trajectory(config: &SimConfig, actions: &[sim::Action]) -> Vec<sim::quadrotor::QuadState> {
    let model = SimModel::new(config.clone()).unwrap();
    let mut env = Env::new(&model, 5, 0);
    actions
        .iter()
        .map(|a| {
            env.step(&model, a);
            env.quad
        })
        .collect()
}

#[test]
fn latency_applies_each_action_as_many_steps_late_and_holds_zero_thrust_before_the_first() {
    let actions: Vec<sim::Action> =
        (0..30).map(|i| [0.2 + 0.02 * (i % 7) as f32, 0.1 * ((i % 5) as f32 - 2.0), 0.05, -0.1]).collect();
    // The command an episode holds before its first action: no thrust, no rate.
    let zero: sim::Action = [-1.0, 0.0, 0.0, 0.0];
    let at_once = |config: &mut SimConfig| config.quadrotor.action_one_step_late = false;
    for latency in 0..=2u32 {
        let mut delayed = SimConfig::default();
        delayed.quadrotor.set_action_latency_steps(latency);
        assert_eq!(
            (delayed.quadrotor.action_one_step_late, delayed.quadrotor.extra_action_latency_steps),
            (latency > 0, latency.saturating_sub(1))
        );
        let mut immediate = SimConfig::default();
        at_once(&mut immediate);
        let shifted: Vec<sim::Action> =
            std::iter::repeat_n(zero, latency as usize).chain(actions.iter().copied()).take(actions.len()).collect();
        assert_eq!(
            trajectory(&delayed, &actions),
            trajectory(&immediate, &shifted),
            "latency {latency}: the same flight as the actions given that many steps later"
        );
    }
    // Drawn, it is the episode's: a drawn latency of 2 against a drawn 0 (the same draws, so the
    // same episode) with the actions given two steps later.
    let drawn = |latency: u32| {
        let mut config = SimConfig::default();
        config.randomize.action_latency_steps = Some([latency, latency]);
        config
    };
    let model = SimModel::new(drawn(2)).unwrap();
    assert_eq!(Env::new(&model, 5, 0).task(&model).quadrotor.action_latency_steps(), 2);
    let shifted: Vec<sim::Action> =
        [zero, zero].into_iter().chain(actions.iter().copied()).take(actions.len()).collect();
    assert_eq!(trajectory(&drawn(2), &actions), trajectory(&drawn(0), &shifted), "a drawn latency of 2");
}

#[test]
fn a_heavier_quadrotor_sinks_on_the_nominal_hover_action_and_a_lighter_one_climbs() {
    let hover = {
        let model = SimModel::new(SimConfig::default()).unwrap();
        model.quadrotor.hover_action()
    };
    let climb_after_a_second = |scale: f64| {
        let mut config = SimConfig::default();
        config.obstacles.count = 0;
        config.randomize.mass_scale = Some([scale, scale]);
        let states = trajectory(&config, &[hover; 50]);
        states.last().unwrap().position.z - states[0].position.z
    };
    let (heavy, nominal, light) = (climb_after_a_second(1.2), climb_after_a_second(1.0), climb_after_a_second(0.8));
    assert!(heavy < nominal - 0.1 && light > nominal + 0.1, "climb: heavy {heavy}, nominal {nominal}, light {light}");
}

#[test]
fn a_drawn_collision_radius_is_the_one_that_collides() {
    let collided = |scale: f64| {
        let mut config = SimConfig::default();
        config.randomize.collision_radius_scale = Some([scale, scale]);
        let model = SimModel::new(config).unwrap();
        let mut env = Env::new(&model, 5, 0);
        // An obstacle whose surface is 0.25 m from the tracker: within a radius of 0.3 m, not 0.2 m.
        let centre = env.quad.position + sim::math::Vec3::new(1.25, 0.0, 0.0);
        env.obstacles = vec![sim::obstacles::Sphere { centre, radius: 1.0 }];
        env.geometry(&model).collided
    };
    assert_eq!((collided(1.0), collided(1.5)), (false, true));
    // No episode starts touching an obstacle, however large the sphere it draws.
    let mut config = SimConfig::default();
    config.episode.spawn_clearance_m = 0.3;
    config.randomize.collision_radius_scale = Some([1.0, 5.0]);
    let model = SimModel::new(config).unwrap();
    let mut env = Env::new(&model, 5, 0);
    for episode in 0..200 {
        assert!(!env.geometry(&model).collided, "episode {episode} starts in a collision: {:?}", env.task(&model));
        env.reset(&model);
    }
}

#[test]
fn every_shipped_training_config_is_valid_and_the_robust_one_draws_the_task_the_quadrotor_and_the_noise() {
    let configs = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut read = 0;
    for dir in [configs.clone(), configs.join("lab")] {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                nets::TrainConfig::read(&path).unwrap_or_else(|e| panic!("{e}"));
                read += 1;
            }
        }
    }
    assert!(read >= 3, "{read} configs");
    let robust = nets::TrainConfig::read(&configs.join("robust.toml")).unwrap();
    let r = &robust.sim.randomize;
    assert!(r.draws_dynamics() && r.obstacle_count.is_some() && r.action_latency_steps.is_some(), "{r:?}");
    assert!(robust.sim.camera.noise.is_on());
    // Apart from its ranges, its sensor, its longer horizon and the previous recipe's schedule
    // and collision penalty, which it keeps, the default task and training.
    assert_eq!(robust.ppo.gamma, 0.995);
    assert_eq!((robust.ppo.update_epochs, robust.ppo.total_timesteps), (5, 20_000_000));
    assert_eq!(robust.sim.reward.extra_collision_penalty, 0.0);
    let defaults = nets::TrainConfig::default();
    let mut nominal = robust.clone();
    nominal.sim.randomize = RandomizeConfig::default();
    nominal.sim.camera.noise = Default::default();
    nominal.ppo.gamma = defaults.ppo.gamma;
    (nominal.ppo.update_epochs, nominal.ppo.total_timesteps) =
        (defaults.ppo.update_epochs, defaults.ppo.total_timesteps);
    nominal.sim.reward.extra_collision_penalty = defaults.sim.reward.extra_collision_penalty;
    assert_eq!(nominal, defaults);
}

#[test]
fn a_policy_trained_with_randomisation_is_evaluated_on_the_nominal_task_with_its_own_sensor() {
    let configs = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let robust = nets::TrainConfig::read(&configs.join("robust.toml")).unwrap();
    let nominal = orchestrator::report::eval::scenario_task(&robust, None).unwrap();
    assert!(!nominal.randomize.any(), "no draw");
    assert_eq!(nominal.camera.noise, robust.sim.camera.noise, "the policy's own sensor");
    let mut exact = nominal.clone();
    exact.camera.noise = Default::default();
    // The robust recipe learns from the paper's collision penalty alone.
    exact.reward.extra_collision_penalty = SimConfig::default().reward.extra_collision_penalty;
    assert_eq!(exact, SimConfig::default());
    let perturbed = configs.join("scenarios/perturbed-dynamics.toml");
    let task = orchestrator::report::eval::scenario_task(&robust, Some(&perturbed)).unwrap();
    assert!(!task.randomize.any() && task.camera.noise.is_on());
    assert_eq!(task.quadrotor.action_latency_steps(), 2);
    assert!((task.quadrotor.mass_kg / SimConfig::default().quadrotor.mass_kg - 1.2).abs() < 1e-12);
}
