//! The teacher recipe's mechanisms on the tiny task: KL early stopping ends an update where its
//! threshold says, its field is validated, and every shipped training config's recipe trains.

use std::ops::ControlFlow;
use std::path::Path;

use actor::OnPolicy;
use burn::tensor::Device;
use learner::{RunState, UpdateLog};
use nets::{MlpActorCritic, TrainConfig};
use sim::TomlConfig;

use crate::learning::tiny_config;

/// Trains the teacher of `config` with the serial runner and returns every update's log.
fn update_logs(config: &TrainConfig) -> Vec<UpdateLog> {
    let device = Device::flex().autodiff();
    let state = RunState::<MlpActorCritic>::init(config, &device).unwrap();
    let mut logs = Vec::new();
    orchestrator::run::serial::train(config, state, Box::new(OnPolicy), &device, |log, _| {
        logs.push(log.clone());
        ControlFlow::Continue(())
    })
    .unwrap();
    logs
}

/// The tiny task trained hard: a learning rate that moves the policy far in one update.
fn aggressive_config(target_kl: Option<f64>) -> TrainConfig {
    let mut config = tiny_config();
    config.ppo.total_timesteps = 12 * config.batch_size() as u64;
    config.ppo.learning_rate = 1e-2;
    config.ppo.anneal_lr = false;
    config.ppo.target_kl = target_kl;
    config
}

#[test]
fn kl_early_stopping_ends_an_update_at_the_minibatch_past_its_target() {
    let full = aggressive_config(None);
    let steps_per_update = full.ppo.update_epochs * full.ppo.num_minibatches;
    let without = update_logs(&full);
    assert!(without.iter().all(|log| log.minibatch_steps == steps_per_update), "no target, every step is taken");
    // The KL this learning rate reaches within an update, so that a target below it must stop some.
    let reached = without.iter().map(|log| log.approx_kl).fold(0.0, f64::max);
    assert!(reached > 0.01, "the aggressive update moves the policy: approx KL {reached}");

    let target = reached / 4.0;
    let with = update_logs(&aggressive_config(Some(target)));
    let steps: Vec<usize> = with.iter().map(|log| log.minibatch_steps).collect();
    assert!(steps.iter().any(|&s| s < steps_per_update), "a target below the KL reached stops updates: {steps:?}");
    // The serial runner's batch comes from the policy being trained: its first minibatch has
    // a KL of 0, so every update steps at least once.
    assert!(steps.iter().all(|&s| s >= 1), "{steps:?}");
    // The statistics are of minibatches that were stepped, each at most the target before its
    // step; their mean cannot exceed it.
    for log in &with {
        assert!(log.approx_kl <= target, "update {}: mean approx KL {} > target {target}", log.update, log.approx_kl);
    }
}

#[test]
fn a_bad_kl_target_names_the_field() {
    for bad in ["0.0", "-0.01", "nan", "inf"] {
        crate::assert_refused::<TrainConfig>(&format!("[ppo]\ntarget_kl = {bad}"), "ppo.target_kl");
    }
}

/// The training configs shipped in `configs/` (and the student lab's).
fn shipped_configs() -> Vec<std::path::PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    let mut files = Vec::new();
    for dir in [root.clone(), root.join("lab")] {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                files.push(path);
            }
        }
    }
    files.sort();
    files
}

#[test]
fn every_shipped_configs_recipe_trains_the_tiny_task() {
    let files = shipped_configs();
    assert!(files.len() >= 5, "{files:?}");
    for file in files {
        let shipped = TrainConfig::read(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        // Its PPO recipe on the tiny task's world and sizes: a few updates, none discarded.
        let tiny = tiny_config();
        let mut config = TrainConfig { ppo: shipped.ppo.clone(), ..tiny.clone() };
        config.ppo.num_envs = tiny.ppo.num_envs;
        config.ppo.num_steps = tiny.ppo.num_steps;
        config.ppo.num_minibatches = shipped.ppo.num_minibatches.min(4);
        config.ppo.total_timesteps = 3 * config.batch_size() as u64;
        config.validate().unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        let logs = update_logs(&config);
        assert_eq!(logs.len(), 3, "{}", file.display());
        for log in logs {
            assert!(log.discarded.is_none(), "{}: update {} discarded", file.display(), log.update);
            assert!(log.policy_loss.is_finite() && log.value_loss.is_finite(), "{}: {log:?}", file.display());
        }
    }
}
