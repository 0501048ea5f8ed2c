//! `quadtrack export`: a checkpoint's policy as safetensors, for PyTorch users, the Python
//! package's `quadtrack.Policy` and its ONNX exporter, with its config and stage as metadata and
//! a probe: a short rollout's observations and the policy's mean actions on them, so that any
//! other runtime of the policy can check itself against this one.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use burn::tensor::Device;
use learner::export::NamedTensor;
use learner::{Learnable, checkpoint};
use nets::{CnnActorCritic, MlpActorCritic, Stage};
use sim::ACTION_LEN;
use sim::obs::{PROPRIO_LEN, TEACHER_LEN};

/// Arguments of `quadtrack export`.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// The checkpoint directory (teacher or student).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// The .safetensors file to write [default: policy.safetensors in the checkpoint directory].
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Environments of the probe's rollout.
const PROBE_ENVS: usize = 4;
/// Control steps of the probe's rollout.
const PROBE_STEPS: usize = 8;

/// Runs `quadtrack export`: the file is written beside its name and renamed into place.
pub fn run(args: ExportArgs) -> anyhow::Result<()> {
    let ExportArgs { checkpoint, out } = args;
    let out = out.unwrap_or_else(|| checkpoint.join("policy.safetensors"));
    let bytes = match checkpoint::load_stage(&checkpoint)? {
        Stage::Teacher => export::<MlpActorCritic>(&checkpoint)?,
        Stage::Student => export::<CnnActorCritic>(&checkpoint)?,
    };
    let tmp = out.with_extension("safetensors.partial");
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, &out).with_context(|| format!("cannot write {}", out.display()))?;
    eprintln!("wrote {}", out.display());
    Ok(())
}

/// The safetensors bytes of the policy saved in `dir`, with its config, stage and probe.
fn export<M: Learnable>(dir: &Path) -> anyhow::Result<Vec<u8>> {
    let (config, state) = checkpoint::load::<M>(dir, &Device::flex().autodiff())
        .with_context(|| format!("cannot load {}", dir.display()))?;
    let seed = actor::eval::EVAL_SEED;
    let probe = actor::eval::probe(&config, &state.model, &state.obs_rms, PROBE_ENVS, PROBE_STEPS, seed)?;
    let rows = probe.envs * probe.steps;
    let camera = &config.sim.camera;
    let tensor = |name: &str, shape: Vec<usize>, data: Vec<f32>| NamedTensor { name: name.into(), shape, data };
    let mut tensors = vec![tensor("probe.action_mean", vec![rows, ACTION_LEN], probe.means)];
    match M::STAGE {
        Stage::Teacher => tensors.push(tensor("probe.state", vec![rows, TEACHER_LEN], probe.teacher)),
        Stage::Student => {
            let image = vec![rows, 1, camera.height_px as usize, camera.width_px as usize];
            tensors.push(tensor("probe.proprio", vec![rows, PROPRIO_LEN], probe.proprio));
            tensors.push(tensor("probe.depth", image, probe.depth));
        }
    }
    let metadata = HashMap::from([
        ("config".to_string(), toml::to_string(&config)?),
        ("policy".to_string(), M::STAGE.to_string()),
        ("probe_seed".to_string(), probe.seed.to_string()),
        ("probe_envs".to_string(), probe.envs.to_string()),
        ("probe_steps".to_string(), probe.steps.to_string()),
    ]);
    Ok(learner::export::to_safetensors(&state.model, &state.obs_rms, tensors, metadata)?)
}
