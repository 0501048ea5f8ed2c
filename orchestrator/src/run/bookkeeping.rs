//! What every training loop does after each update, whichever runner drives it (the learner
//! process, the serial runner of `train --in-process`, experiments, benchmarks): the log line or
//! view, the row of `curve.csv` and TensorBoard, the evaluation of the policy alone every
//! `run.eval_every` updates, and the checkpoints.

use std::path::Path;

use learner::{Learnable, RunState, checkpoint};
use nets::TrainConfig;

use crate::watch::console::Display;
use crate::watch::progress::Progress;

/// Runs `train` (the multi-process learner's loop or the serial runner) with the per-update
/// callback that logs, appends to `out/curve.csv` and saves the periodic checkpoints, then saves
/// the final checkpoint.
pub fn train_with_progress<M: Learnable, S>(
    config: &TrainConfig,
    state: RunState<M>,
    out: &Path,
    what: &str,
    machine: &str,
    display: Display,
    train: impl FnOnce(
        RunState<M>,
        &mut dyn FnMut(&learner::UpdateLog, &RunState<M>) -> std::ops::ControlFlow<()>,
    ) -> anyhow::Result<(RunState<M>, S)>,
) -> anyhow::Result<(RunState<M>, S)> {
    let mut progress = Progress::new(out, config, state.global_step, what, machine, display)?;
    let eval_every = config.run.eval_every;
    let (state, summary) = train(state, &mut |log, state| {
        // The policy alone, as `quadtrack eval` would find the weights of this update.
        let eval = (eval_every > 0 && log.update % eval_every == 0).then(|| {
            let episodes = config.run.eval_episodes;
            actor::eval::evaluate_trained(config, &state.model, &state.obs_rms, episodes, true, actor::eval::EVAL_SEED)
        });
        progress.record(log, eval)?;
        progress.checkpoint(log.update, || checkpoint::save(out, config, state))
    })?;
    progress.finish()?;
    checkpoint::save(out, config, &state)?;
    Ok((state, summary))
}
