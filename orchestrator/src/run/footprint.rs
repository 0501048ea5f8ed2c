//! A run's memory, counted from its config before anything is allocated: a size the machine
//! cannot hold (`ppo.num_envs`, `ppo.num_steps`, the camera, the obstacles) is refused with one
//! line naming it, the bytes it needs and the memory available, rather than left to end the
//! learner or the actors on allocation.

use link::wire::RolloutLayout;
use nets::{Stage, TrainConfig};
use sim::footprint::{self, Observed};

/// Copies of a rollout the learner holds at once: the chunks as they arrive, the batch they are
/// gathered into, and the batch's tensors with their gradients during an update.
const LEARNER_ROLLOUT_COPIES: u128 = 3;

/// Bytes the run of `config` allocates for `stage` over `actors` actors (1 for the serial
/// runner), at least: the actors' environments and chunks and the learner's rollouts.
pub fn run_bytes(config: &TrainConfig, stage: Stage, actors: usize) -> u64 {
    let actors = actors.max(1) as u64;
    let envs = config.ppo.num_envs as u64;
    let envs_per_actor = envs.div_ceil(actors);
    let pixels = config.sim.camera.width_px as usize * config.sim.camera.height_px as usize;
    // Floats per sample, with the per-chunk fields counted once per sample: an upper bound.
    let per_sample = RolloutLayout::new(stage, 1, 1, pixels).len() as u128 * 4;
    let steps = config.ppo.num_steps as u128;
    let observed = Observed { state: true, depth: stage == Stage::Student };
    let chunks_held = u128::from(config.runtime.actor_run_ahead) + 2;
    let actor = u128::from(footprint::batch_bytes(&config.sim, envs_per_actor, observed))
        + u128::from(envs_per_actor) * steps * per_sample * chunks_held;
    let learner = u128::from(envs) * steps * per_sample * LEARNER_ROLLOUT_COPIES;
    u64::try_from(u128::from(actors) * actor + learner).unwrap_or(u64::MAX)
}

/// Refuses a run that needs more memory than this machine has available.
pub fn check_run_fits(config: &TrainConfig, stage: Stage, actors: usize) -> Result<(), sim::ConfigError> {
    let camera = &config.sim.camera;
    // A student's images multiply every sample, so its camera is named beside the counts.
    let image = match stage {
        Stage::Student => format!(", {} x {} depth images", camera.width_px, camera.height_px),
        Stage::Teacher => String::new(),
    };
    let value = format!("{} (with ppo.num_steps = {}{image})", config.ppo.num_envs, config.ppo.num_steps);
    footprint::check_fits("ppo.num_envs", value, run_bytes(config, stage, actors), available_bytes()).map(drop)
}

/// Bytes of memory this process can take: the kernel's estimate of what is available, within
/// the free memory of the cgroup it runs in where that is limited.
pub fn available_bytes() -> u64 {
    let mut system = sysinfo::System::new();
    system.refresh_memory();
    let cgroup_free = system.cgroup_limits().map_or(u64::MAX, |limits| limits.free_memory);
    system.available_memory().min(cgroup_free)
}
