//! Randomised tasks (`[sim.randomize]`): every draw off changes nothing, each range is drawn
//! from per episode within its bounds and as the seed says, and a bad range is named.

use rand::SeedableRng;
use sim::config::{RandomizeConfig, SimConfig};
use sim::{Env, SimModel, TomlConfig};

/// Every range of the task on, wide.
fn randomized() -> SimConfig {
    let mut config = SimConfig::default();
    config.randomize = RandomizeConfig {
        obstacle_count: Some([5, 40]),
        obstacle_radius_scale: Some([0.5, 1.2]),
        arena_scale: Some([0.8, 1.2]),
        target_speed_max_m_s: Some([1.0, 3.0]),
        target_accel_max_m_s2: Some([1.0, 3.0]),
        spawn_distance_m: Some([2.0, 4.0]),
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
    let (mut counts, mut differs) = (Vec::new(), false);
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
        // The tracker starts at the drawn distance from the target, horizontally.
        let offset = env.quad.position - env.target_position(&model);
        assert!((offset.xy().norm() - task.spawn_distance_m).abs() < 1e-9, "{offset:?} against {task:?}");
        env.reset(&model);
        twin.reset(&model);
        other.reset(&model);
    }
    assert!(differs, "another environment draws other tasks");
    assert_eq!((counts.iter().min(), counts.iter().max()), (Some(&5), Some(&40)), "both ends of the count are drawn");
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
    let ok = SimConfig::from_toml_str("[randomize]\nobstacle_count = [5, 40]\nspawn_distance_m = [2.0, 4.0]").unwrap();
    assert!(ok.randomize.any());
}
