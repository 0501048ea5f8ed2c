//! The student's asymmetric critic (`model.student.critic = "state"`): a value head of its own
//! on the privileged state. Its value loss trains it and nothing of the policy, the surrogate
//! trains the policy and nothing of it, and a student with it trains end to end on the tiny
//! task, the actors writing the state it reads into the chunks. The teacher's critic of its own
//! (`model.teacher.critic_hidden`) keeps the same separation.

use std::ops::ControlFlow;

use actor::OnPolicy;
use burn::module::Module;
use burn::tensor::Device;
use learner::RunState;
use learner::checkpoint::{load, save};
use learner::update::{Batch, ppo_update};
use nets::config::StudentAlgorithm;
use nets::model::CriticInput;
use nets::policy::{ActorCritic, ObsRows};
use nets::{CnnActorCritic, MlpActorCritic, Stage, TrainConfig};
use orchestrator::run::process::{behavior_for, initial_state};
use rand::SeedableRng;
use sim::obs::{PROPRIO_LEN, TEACHER_LEN};
use sim::{ACTION_LEN, TomlConfig};

use crate::learning::{tiny_config, tiny_student_config, trained_teacher};

/// Deterministic numbers in [-0.5, 0.5), different for each `salt`.
fn numbers(n: usize, salt: u64) -> Vec<f32> {
    (0..n as u64)
        .map(|i| ((i.wrapping_mul(2_654_435_761) ^ salt.wrapping_mul(40_503)) % 1000) as f32 / 1000.0 - 0.5)
        .collect()
}

fn pixels(config: &TrainConfig) -> usize {
    (config.sim.camera.width_px * config.sim.camera.height_px) as usize
}

/// A teacher batch of `n` samples whose returns differ from the values, so both losses pull.
fn teacher_batch(n: usize) -> Batch {
    Batch {
        state: numbers(n * TEACHER_LEN, 1),
        actions: numbers(n * ACTION_LEN, 4),
        logp_behavior: vec![-3.0; n],
        values_old: vec![0.0; n],
        advantages: numbers(n, 5),
        returns: numbers(n, 6).into_iter().map(|x| 2.0 * x + 1.0).collect(),
        ..Default::default()
    }
}

/// The same samples with a student's depth images and proprioception.
fn student_batch(config: &TrainConfig, n: usize) -> Batch {
    Batch {
        depth: numbers(n * pixels(config), 2).into_iter().map(|x| x + 0.5).collect(),
        proprio: numbers(n * PROPRIO_LEN, 3),
        ..teacher_batch(n)
    }
}

/// The means and values of `state`'s network on the first rows of `batch`, the state given.
fn outputs(state: &RunState<CnnActorCritic>, batch: &Batch, config: &TrainConfig) -> (Vec<f32>, Vec<f32>) {
    let rows = 4;
    let obs = ObsRows {
        state: &batch.state[..rows * TEACHER_LEN],
        depth: &batch.depth[..rows * pixels(config)],
        proprio: &batch.proprio[..rows * PROPRIO_LEN],
    };
    let decision = state.model.valid().decide(obs, rows, &Device::flex());
    (decision.means, decision.values)
}

/// One update of a fresh student with `critic` on the batch, the loss `value_only` the value
/// loss, else the surrogate alone; the outputs before and after.
fn one_update(critic: CriticInput, value_only: bool) -> [(Vec<f32>, Vec<f32>); 2] {
    let mut config = tiny_student_config();
    config.model.student.critic = critic;
    config.model.student.critic_hidden = vec![32, 32];
    if value_only {
        // Imitation's loss without the teacher's actions in the batch is the value loss alone.
        config.student.algorithm = StudentAlgorithm::Dagger;
    } else {
        config.student.algorithm = StudentAlgorithm::Ppo;
        config.ppo.vf_coef = 0.0;
    }
    let device = Device::flex().autodiff();
    let state = RunState::<CnnActorCritic>::init(&config, &device).unwrap();
    let batch = student_batch(&config, 64);
    let before = outputs(&state, &batch, &config);
    let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
    let (state, outcome) = ppo_update(&config, state, &batch, None, 1e-3, &mut rng, &device);
    assert!(outcome.is_ok(), "{:?}", outcome.err());
    [before, outputs(&state, &batch, &config)]
}

#[test]
fn a_state_critics_value_loss_trains_only_the_critic_and_the_surrogate_only_the_policy() {
    let [(means_0, values_0), (means_1, values_1)] = one_update(CriticInput::State, true);
    assert_eq!(means_1, means_0, "the value loss leaves the policy bit for bit");
    assert_ne!(values_1, values_0, "and moves the critic");
    let [(means_0, values_0), (means_1, values_1)] = one_update(CriticInput::State, false);
    assert_eq!(values_1, values_0, "the surrogate leaves the state critic bit for bit");
    assert_ne!(means_1, means_0, "and moves the policy");
    // The depth critic shares the policy's trunk: its value loss moves the policy too.
    let [(means_0, _), (means_1, _)] = one_update(CriticInput::Depth, true);
    assert_ne!(means_1, means_0, "the depth critic's value loss reaches the shared trunk");
}

#[test]
fn a_state_critic_reads_the_state_and_without_it_gives_no_values() {
    let mut config = tiny_student_config();
    config.model.student.critic = CriticInput::State;
    let device = Device::flex();
    let model = nets::model::seeded_init(&device, 5, || CnnActorCritic::init(&config, &device)).unwrap();
    assert!(model.reads_state());
    let batch = student_batch(&config, 4);
    let with =
        |state: &[f32]| model.decide(ObsRows { state, depth: &batch.depth, proprio: &batch.proprio }, 4, &device);
    let (a, b) = (with(&batch.state), with(&numbers(4 * TEACHER_LEN, 9)));
    assert_eq!(a.means, b.means, "the policy does not read the state");
    assert_ne!(a.values, b.values, "the critic does");
    let none = with(&[]);
    assert_eq!(none.means, a.means);
    assert_eq!(none.values, vec![0.0; 4], "evaluation, which gives no state, reads no values");
}

#[test]
fn the_critic_field_is_validated_with_its_name() {
    let check = crate::assert_refused::<TrainConfig>;
    check("[model.student]\ncritic = \"lidar\"", "unknown variant `lidar`");
    // Plain PPO's actors mix in no teacher, so nobody normalises the state as the teacher does.
    check("[model.student]\ncritic = \"state\"\n[student]\nalgorithm = \"ppo\"", "model.student.critic");
    for algorithm in ["variant_ppo", "dagger"] {
        let toml = format!("[model.student]\ncritic = \"state\"\n[student]\nalgorithm = \"{algorithm}\"");
        let config = TrainConfig::from_toml_str(&toml).unwrap();
        assert_eq!(config.model.student.critic, CriticInput::State);
    }
    assert_eq!(TrainConfig::default().model.student.critic, CriticInput::Depth, "Fig. 5's network by default");
}

#[test]
fn a_student_with_a_state_critic_trains_on_the_tiny_task_and_its_critic_fits_the_returns() {
    let teacher = trained_teacher(true);
    let mut config = tiny_student_config();
    config.model.student.critic = CriticInput::State;
    // A critic drawn fresh, which has the returns to learn (the tiny teacher's value function,
    // of other widths, is not copied: `fine_tune.rs` tests the warm start).
    config.model.student.critic_from_teacher = false;
    (config.student.distill_weight_start, config.student.distill_weight_end) = (1.0, 1.0);
    config.ppo.total_timesteps = 40 * config.batch_size() as u64;
    let device = Device::flex().autodiff();
    let state = initial_state::<CnnActorCritic>(&config, None, Some(teacher), &device).unwrap();
    let mixing = behavior_for(&config, Stage::Student, Some(teacher)).unwrap();
    let mut value_losses = Vec::new();
    let (state, _) = orchestrator::run::serial::train(&config, state, mixing, &device, |log, _| {
        assert!(log.discarded.is_none(), "update {} was discarded", log.update);
        value_losses.push(log.value_loss);
        ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!(state.updates_done, 40);
    let mean = |xs: &[f64]| xs.iter().sum::<f64>() / xs.len() as f64;
    let (first, last) = (mean(&value_losses[..5]), mean(&value_losses[35..]));
    eprintln!("state critic's value loss: first 5 updates {first:.4}, last 5 {last:.4}");
    assert!(last < first, "the value loss falls as the critic learns: {first:.4} -> {last:.4}");
}

/// The means and values of a teacher on the first rows of `state`.
fn teacher_outputs(state: &RunState<MlpActorCritic>, observations: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let rows = 4;
    let obs = ObsRows { state: &observations[..rows * TEACHER_LEN], depth: &[], proprio: &[] };
    let decision = state.model.valid().decide(obs, rows, &Device::flex());
    (decision.means, decision.values)
}

/// One PPO update of a fresh teacher of `critic_hidden`, the loss `value_only` the value loss (no
/// advantage for the surrogate to follow), else the surrogate alone; the outputs before and after.
fn one_teacher_update(critic_hidden: Option<Vec<usize>>, value_only: bool) -> [(Vec<f32>, Vec<f32>); 2] {
    let mut config = tiny_config();
    config.model.teacher.critic_hidden = critic_hidden;
    let n = 64;
    let mut batch = teacher_batch(n);
    if value_only {
        batch.advantages = vec![0.0; n];
    } else {
        config.ppo.vf_coef = 0.0;
    }
    let device = Device::flex().autodiff();
    let state = RunState::<MlpActorCritic>::init(&config, &device).unwrap();
    let before = teacher_outputs(&state, &batch.state);
    let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
    let (state, outcome) = ppo_update(&config, state, &batch, None, 1e-3, &mut rng, &device);
    assert!(outcome.is_ok(), "{:?}", outcome.err());
    [before, teacher_outputs(&state, &batch.state)]
}

#[test]
fn a_teachers_own_critic_trains_apart_from_its_policy_and_a_shared_one_does_not() {
    let own = Some(vec![32, 32]);
    let [(means_0, values_0), (means_1, values_1)] = one_teacher_update(own.clone(), true);
    assert_eq!(means_1, means_0, "the value loss leaves the policy bit for bit");
    assert_ne!(values_1, values_0, "and moves the critic");
    let [(means_0, values_0), (means_1, values_1)] = one_teacher_update(own, false);
    assert_eq!(values_1, values_0, "the surrogate leaves the critic's own trunk bit for bit");
    assert_ne!(means_1, means_0, "and moves the policy");
    let [(means_0, _), (means_1, _)] = one_teacher_update(None, true);
    assert_ne!(means_1, means_0, "a shared trunk's value loss reaches the policy");
}

#[test]
fn a_teacher_with_its_own_critic_learns_the_tiny_task_and_its_checkpoint_holds_the_critic() {
    let mut config = tiny_config();
    config.model.teacher.critic_hidden = Some(vec![64, 64]);
    let device = Device::flex().autodiff();
    let state = RunState::<MlpActorCritic>::init(&config, &device).unwrap();
    let mut returns = Vec::new();
    let (state, _) = orchestrator::run::serial::train(&config, state, Box::new(OnPolicy), &device, |log, _| {
        returns.extend(log.mean_return);
        ControlFlow::Continue(())
    })
    .unwrap();
    let mean = |xs: &[f64]| xs.iter().sum::<f64>() / xs.len() as f64;
    let (first, last) = (mean(&returns[..8]), mean(&returns[returns.len() - 8..]));
    eprintln!("teacher with its own critic: first {first:.2} last {last:.2}");
    assert!(last > first + 2.0, "mean return should improve clearly: first {first:.2}, last {last:.2}");

    let dir = std::env::temp_dir().join(format!("quadtrack-own-critic-{}", std::process::id()));
    save(&dir, &config, &state).unwrap();
    let (_, loaded) = load::<MlpActorCritic>(&dir, &device).unwrap();
    let observations = numbers(4 * TEACHER_LEN, 7);
    assert_eq!(teacher_outputs(&loaded, &observations), teacher_outputs(&state, &observations));
    // Weights without the critic's own trunk do not fit a config that asks for one.
    let text = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    let shared = text.replace("critic_hidden = [64, 64]\n", "");
    assert_ne!(shared, text, "the saved config names the critic");
    std::fs::write(dir.join("config.toml"), shared).unwrap();
    crate::learning::forget_sums(&dir);
    let err = load::<MlpActorCritic>(&dir, &device).err().expect("weights of another network").to_string();
    assert!(err.contains("model.bpk") && err.contains("do not fit"), "{err}");
    // Nor do a shared critic's weights fit a config that asks for a critic of its own.
    let shared_config = tiny_config();
    save(&dir, &shared_config, &RunState::<MlpActorCritic>::init(&shared_config, &device).unwrap()).unwrap();
    let text = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    std::fs::write(
        dir.join("config.toml"),
        text.replace("[model.teacher]\n", "[model.teacher]\ncritic_hidden = [64, 64]\n"),
    )
    .unwrap();
    crate::learning::forget_sums(&dir);
    let err = load::<MlpActorCritic>(&dir, &device).err().expect("weights without the critic").to_string();
    assert!(err.contains("model.bpk") && err.contains("do not fit"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
