//! `quadtrack eval`: a checkpoint (teacher or student) on fresh episodes, with the mean action or
//! sampled ones, on its own task or a scenario's; and the task a scenario makes of a config.

use std::path::{Path, PathBuf};

use anyhow::Context;
use burn::tensor::Device;
use learner::{Learnable, checkpoint};
use nets::{CnnActorCritic, MlpActorCritic, Stage, TrainConfig};
use sim::{Scenario, SimConfig};

/// Arguments of `quadtrack eval`.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// The checkpoint directory.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Episodes to run.
    #[arg(long, default_value_t = 256, value_parser = clap::value_parser!(u32).range(1..))]
    pub episodes: u32,
    /// Sample actions from the policy instead of taking its mean.
    #[arg(long)]
    pub stochastic: bool,
    /// Seed of the evaluation episodes (different from training's by default).
    #[arg(long, default_value_t = actor::eval::EVAL_SEED)]
    pub seed: u64,
    /// Also write the report to this JSON file.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// A scenario file (TOML: changes to `[obstacles]`, `[target]`, `[episode]`, `[quadrotor]`, `[camera.noise]`).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
}

/// Runs `quadtrack eval`: one line, and the report as JSON if asked.
pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    let EvalArgs { checkpoint, episodes, stochastic, seed, json, scenario } = args;
    let (episodes, deterministic, scenario) = (episodes as usize, !stochastic, scenario.as_deref());
    let report = match checkpoint::load_stage(&checkpoint)? {
        Stage::Teacher => evaluate::<MlpActorCritic>(&checkpoint, episodes, deterministic, seed, scenario)?,
        Stage::Student => evaluate::<CnnActorCritic>(&checkpoint, episodes, deterministic, seed, scenario)?,
    };
    let line = format!(
        "{} episodes ({} actions, seed {seed}): return {:.2} ± {:.2}, length {:.0}, truncated {:.0}%, collisions {:.0}%, left the distance band {:.0}%, occluded steps {:.1}%\n",
        report.episodes,
        if stochastic { "sampled" } else { "mean" },
        report.mean_return,
        report.std_return,
        report.mean_length,
        100.0 * report.truncated_fraction,
        100.0 * report.collision_fraction,
        100.0 * report.distance_fraction,
        100.0 * report.occluded_step_fraction
    );
    crate::files::emit_report(&line, json.as_deref(), &report)
}

/// The task a policy trained on `config` is tested on: its nominal task (the config's, with
/// every `[sim.randomize]` draw off, so that a policy trained with randomisation is judged on the
/// same task as one trained without; its camera, the sensor's noise included, stays its own), or
/// that with a scenario's changes.
pub fn scenario_task(config: &TrainConfig, scenario: Option<&Path>) -> anyhow::Result<SimConfig> {
    let mut nominal = config.sim.clone();
    nominal.randomize = Default::default();
    Ok(match scenario {
        Some(path) => Scenario::read(path)?.apply(&nominal).with_context(|| format!("scenario {}", path.display()))?,
        None => nominal,
    })
}

/// Evaluates the policy saved in `dir` on fresh episodes, in `scenario` if one is given.
pub fn evaluate<M: Learnable>(
    dir: &Path,
    episodes: usize,
    deterministic: bool,
    seed: u64,
    scenario: Option<&Path>,
) -> anyhow::Result<actor::eval::EvalReport> {
    let (mut config, state) = checkpoint::load::<M>(dir, &Device::flex().autodiff())
        .with_context(|| format!("cannot load {}", dir.display()))?;
    config.sim = scenario_task(&config, scenario)?;
    // Drawn only on a terminal.
    let view = crate::watch::console::View::new(&format!("eval {}", M::STAGE), episodes as u64, "episodes", 0);
    let mut on_episode = |done: usize| view.set_position(done as u64);
    Ok(actor::eval::evaluate_trained_observed(
        &config,
        &state.model,
        &state.obs_rms,
        episodes,
        deterministic,
        seed,
        &mut on_episode,
    )?)
}
