//! The serial runner (`quadtrack train --in-process`): one actor with all of `ppo.num_envs`
//! environments and the learner, alternating in this process over an in-process link. The same
//! actor and learner components as the multi-process run, without processes or shared memory:
//! for debugging, for tests, and as the reference the multi-process run is compared with.
//!
//! Each round the actor takes up the newest weights and collects one chunk of `ppo.num_steps`
//! steps, which is exactly one batch; the learner then trains on it, so every batch is collected
//! by the newest policy (policy lag 0), as in CleanRL's synchronous PPO.

use std::ops::ControlFlow;

use burn::tensor::Device;
use learner::{Learnable, Learner, LearnerSummary, Mode, RunState, UpdateLog};
use link::local::LocalLink;
use nets::TrainConfig;

/// Why the serial runner stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum SerialError {
    /// The actor failed.
    #[error(transparent)]
    Actor(#[from] actor::ActorError),
    /// The learner failed.
    #[error(transparent)]
    Learner(#[from] learner::LearnerError),
}

/// Trains `state` until `ppo.total_timesteps`, with `behavior` for the actor's executed actions,
/// calling `on_update` after every update (which may stop the run). `device` must have autodiff.
pub fn train<M: Learnable>(
    config: &TrainConfig,
    state: RunState<M>,
    behavior: Box<dyn actor::Behavior>,
    device: &Device,
    mut on_update: impl FnMut(&UpdateLog, &RunState<M>) -> ControlFlow<()>,
) -> Result<(RunState<M>, LearnerSummary), SerialError> {
    let link = LocalLink::new();
    let (mut actor_link, mut learner_link) = (link.actor(), link.learner());
    let mut actor = actor::Actor::<M>::new(config, 0, config.ppo.num_envs, behavior)?;
    let mut learner = Learner::new(config, state, device, Mode::Train, 0, &mut learner_link)?;
    while !learner.done() {
        actor.take_up_weights(&mut actor_link)?;
        actor.collect_chunk(&mut actor_link)?;
        if learner.step(&mut learner_link, &mut on_update)?.is_break() {
            break;
        }
    }
    // The actor has nothing in flight: every chunk it sent was trained on.
    actor.finish(&mut actor_link)?;
    Ok(learner.finish(&mut learner_link)?)
}
