//! The student's fine-tuning after DAgger (`student.fine_tune`): its schedule, logged per update in
//! `curve.csv` and validated with the field named; the state critic's warm start from the
//! teacher's value function; and on the tiny task a fine-tuned student that forgets nothing of
//! what DAgger taught it.

use std::path::Path;

use burn::module::Module;
use burn::tensor::Device;
use nets::config::StudentAlgorithm;
use nets::model::CriticInput;
use nets::policy::{ActorCritic, ObsRows};
use nets::{CnnActorCritic, MlpActorCritic, Stage, TrainConfig};
use orchestrator::run::process::{behavior_for, initial_state};
use sim::TomlConfig;
use sim::obs::{PROPRIO_LEN, TEACHER_LEN};

use crate::learning::{tiny_student_config, trained_teacher};

/// The tiny student as the default recipe trains it (DAgger, ε from 0.5 to 0), handing over to
/// `fine_tune` after `dagger_updates` of its `updates`, its critic reading the state.
fn fine_tune_config(fine_tune: StudentAlgorithm, dagger_updates: usize, updates: usize) -> TrainConfig {
    let mut config = tiny_student_config();
    config.student = nets::config::StudentConfig {
        fine_tune: Some(fine_tune),
        handover_steps: (dagger_updates * config.batch_size()) as u64,
        distill_weight_start: 1.0,
        distill_weight_end: 0.1,
        policy_gradient_ramp_updates: 2,
        anchor_weight: 1.0,
        ..Default::default()
    };
    config.ppo.total_timesteps = (updates * config.batch_size()) as u64;
    config.model.student.critic = CriticInput::State;
    config.model.student.critic_hidden = vec![64, 64];
    config
}

#[test]
fn the_schedule_hands_over_where_it_says_and_ramps_and_anneals_from_there() {
    let config = fine_tune_config(StudentAlgorithm::VariantPpo, 4, 10);
    config.validate().unwrap();
    assert_eq!(config.handover_update(), Some(4));
    let at = |update| {
        (
            config.algorithm_at(update),
            config.eps_at(update),
            config.distill_weight_at(update),
            config.policy_gradient_at(update),
            config.anchor_weight_at(update),
        )
    };
    use StudentAlgorithm::{Dagger, VariantPpo};
    // ε falls over the DAgger phase alone; the policy gradient and the anchor wait for the hand-over.
    assert_eq!(at(0), (Dagger, 0.5, 1.0, 0.0, 0.0));
    assert_eq!(at(3), (Dagger, 0.0, 1.0, 0.0, 0.0));
    assert_eq!(at(4), (VariantPpo, 0.1, 1.0, 0.5, 1.0));
    // The distillation term falls from 1 to 0.1 over the 6 fine-tuning updates.
    assert!((config.distill_weight_at(5) - 0.82).abs() < 1e-12 && config.policy_gradient_at(5) == 1.0);
    assert_eq!(at(9), (VariantPpo, 0.1, 0.1, 1.0, 1.0));
    // Plain PPO executes no teacher action after the hand-over.
    assert_eq!(fine_tune_config(StudentAlgorithm::Ppo, 4, 10).eps_at(6), 0.0);
    // Without a hand-over the run's schedules are as they were: over the whole run.
    let plain = TrainConfig { student: Default::default(), ..config.clone() };
    assert_eq!((plain.handover_update(), plain.policy_gradient_at(5), plain.anchor_weight_at(9)), (None, 0.0, 0.0));
    assert_eq!(plain.eps_at(9), 0.0);
}

#[test]
fn a_bad_schedule_is_refused_with_the_field_named() {
    let check = |edit: &dyn Fn(&mut TrainConfig), field: &str| {
        let mut config = fine_tune_config(StudentAlgorithm::Ppo, 4, 10);
        edit(&mut config);
        let message = config.validate().expect_err(field).to_string();
        assert!(message.contains(field) && !message.contains('\n'), "{field}: {message}");
    };
    check(&|c| c.student.handover_steps = c.ppo.total_timesteps, "student.handover_steps");
    check(&|c| c.student.handover_steps = 10, "student.handover_steps");
    // A budget that is not a whole number of updates leaves no update after a late hand-over.
    check(&|c| c.ppo.total_timesteps = c.student.handover_steps + 10, "student.handover_steps");
    check(&|c| c.student.anchor_weight = -1.0, "student.anchor_weight");
    check(&|c| c.student.fine_tune_eps = 1.5, "student.fine_tune_eps");
    check(&|c| c.student.distill_weight_end = -0.1, "student.distill_weight_end");
    check(&|c| c.student.fine_tune = Some(StudentAlgorithm::Dagger), "student.fine_tune");
    check(&|c| c.student.algorithm = StudentAlgorithm::VariantPpo, "student.fine_tune");
    // From a file, as a user gives it.
    let toml = "[student]\nfine_tune = \"ppo\"\nhandover_steps = 100000000\n";
    let message = TrainConfig::from_toml_str(toml).expect_err("past the budget").to_string();
    assert!(message.contains("student.handover_steps"), "{message}");
    // The distillation term may fall to 0 after a hand-over, not before.
    let mut config = fine_tune_config(StudentAlgorithm::Ppo, 4, 10);
    config.student.distill_weight_end = 0.0;
    config.validate().unwrap();
}

/// The values of `model`'s value function at `states`, 4 rows of the teacher's state.
fn values(model: &impl ActorCritic, states: &[f32], pixels: usize) -> Vec<f32> {
    let (depth, proprio) = (vec![0.5; 4 * pixels], vec![0.0; 4 * PROPRIO_LEN]);
    let obs = ObsRows { state: states, depth: &depth, proprio: &proprio };
    model.decide(obs, 4, &Device::flex()).values
}

#[test]
fn the_state_critic_starts_as_the_teachers_value_function_bit_for_bit() {
    let teacher_dir = trained_teacher(true);
    let config = fine_tune_config(StudentAlgorithm::VariantPpo, 4, 10);
    let device = Device::flex().autodiff();
    let student = initial_state::<CnnActorCritic>(&config, None, Some(teacher_dir), &device).unwrap();
    let (_, teacher) = learner::checkpoint::load::<MlpActorCritic>(teacher_dir, &Device::flex()).unwrap();
    let states: Vec<f32> = (0..4 * TEACHER_LEN).map(|i| (i % 17) as f32 / 8.0 - 1.0).collect();
    let pixels = (config.sim.camera.width_px * config.sim.camera.height_px) as usize;
    let copied = values(&student.model.valid(), &states, pixels);
    assert_eq!(copied, values(&teacher.model, &states, 0), "V_xi, bit for bit");
    // Left off, the critic is drawn fresh; with other widths the copy is refused in one line.
    let mut fresh = config.clone();
    fresh.model.student.critic_from_teacher = false;
    let drawn = initial_state::<CnnActorCritic>(&fresh, None, Some(teacher_dir), &device).unwrap();
    assert_ne!(values(&drawn.model.valid(), &states, pixels), copied);
    let mut other = config.clone();
    other.model.student.critic_hidden = vec![32];
    let message = initial_state::<CnnActorCritic>(&other, None, Some(teacher_dir), &device).err().unwrap().to_string();
    assert!(message.contains("model.student.critic_from_teacher") && !message.contains('\n'), "{message}");
    // The state critic's gradients never reach the depth policy: `critic.rs` trains it on its
    // value loss alone and finds the policy's outputs unchanged bit for bit.
}

/// A fine-tuning run of `config` on the tiny task, with the curve and checkpoints of `quadtrack
/// train` in a directory of its own (removed after); returns the curve's rows by column name.
fn curve_of(config: &TrainConfig, teacher: &Path, name: &str) -> Vec<std::collections::HashMap<String, String>> {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let device = Device::flex().autodiff();
    let state = initial_state::<CnnActorCritic>(config, None, Some(teacher), &device).unwrap();
    let mixing = behavior_for(config, Stage::Student, Some(teacher)).unwrap();
    orchestrator::run::bookkeeping::train_with_progress::<CnnActorCritic, _>(
        config,
        state,
        &dir,
        "student",
        "test",
        orchestrator::watch::console::Display::Lines(1),
        |s, f| Ok(orchestrator::run::serial::train(config, s, mixing, &device, f)?),
    )
    .unwrap();
    let curve = std::fs::read_to_string(dir.join("curve.csv")).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    let mut lines = curve.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    lines.map(|line| header.iter().cloned().zip(line.split(',').map(String::from)).collect()).collect()
}

#[test]
fn a_fine_tuning_run_logs_its_hand_over_and_coefficients_per_update_in_its_curve() {
    let teacher = trained_teacher(true);
    let mut config = fine_tune_config(StudentAlgorithm::VariantPpo, 3, 6);
    config.run.eval_every = 0;
    let rows = curve_of(&config, teacher, "fine-tune-curve");
    let column = |name: &str| rows.iter().map(|row| row[name].clone()).collect::<Vec<_>>();
    assert_eq!(column("fine_tuning"), ["0", "0", "0", "1", "1", "1"]);
    assert_eq!(column("policy_gradient"), ["0", "0", "0", "0.5", "1", "1"]);
    assert_eq!(column("anchor_weight"), ["0", "0", "0", "1", "1", "1"]);
    assert_eq!(column("eps")[3..], ["0.1", "0.1", "0.1"]);
    let weights: Vec<f64> = column("distill_weight").iter().map(|w| w.parse().unwrap()).collect();
    assert!(weights[..4].iter().all(|&w| w == 1.0) && (weights[5] - 0.1).abs() < 1e-9, "{weights:?}");
    // The anchor and the importance weights are the fine-tuning phase's alone.
    let anchor = column("anchor_loss");
    assert!(anchor[..3].iter().all(String::is_empty) && anchor[3..].iter().all(|a| !a.is_empty()), "{anchor:?}");
    assert!(anchor[5].parse::<f64>().unwrap() > 0.0, "the policy has moved from the hand-over's");
    let is_weights = column("is_weight_mean");
    assert!(is_weights[..3].iter().all(String::is_empty) && is_weights[3..].iter().all(|w| !w.is_empty()));
}

#[test]
fn fine_tuning_from_a_dagger_student_keeps_it_near_its_teacher_at_every_evaluation() {
    let teacher = trained_teacher(true);
    let episodes = 32;
    let teacher_return =
        orchestrator::report::eval::evaluate::<MlpActorCritic>(teacher, episodes, true, actor::eval::EVAL_SEED, None)
            .unwrap()
            .mean_return;
    for fine_tune in [StudentAlgorithm::VariantPpo, StudentAlgorithm::Ppo] {
        let mut config = fine_tune_config(fine_tune, 20, 40);
        (config.run.eval_every, config.run.eval_episodes) = (5, episodes);
        let rows = curve_of(&config, teacher, "fine-tune-forgets");
        let evaluations: Vec<(String, f64)> = rows
            .iter()
            .filter(|row| !row["eval_return"].is_empty())
            .map(|row| (row["update"].clone(), row["eval_return"].parse().unwrap()))
            .collect();
        eprintln!("{fine_tune:?}: teacher {teacher_return:.2}, student {evaluations:?}");
        let fine_tuned: Vec<_> =
            evaluations.iter().filter(|(update, _)| update.parse::<usize>().unwrap() >= 20).collect();
        assert_eq!(fine_tuned.len(), 5, "{evaluations:?}");
        // Within 0.3 of the teacher at every evaluation after the hand-over (the DAgger student
        // at the hand-over is within 0.1 of it on this seed).
        for (update, student) in fine_tuned {
            let within = *student >= teacher_return - 0.3;
            assert!(within, "{fine_tune:?} at update {update}: {student:.2} against the teacher's {teacher_return:.2}");
        }
    }
}
