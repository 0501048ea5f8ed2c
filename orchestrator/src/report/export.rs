//! `quadtrack export`: a checkpoint's policy as safetensors for PyTorch users, with its config
//! and stage as metadata.

use std::path::{Path, PathBuf};

use anyhow::Context;
use burn::tensor::Device;
use learner::{Learnable, checkpoint};
use nets::{CnnActorCritic, MlpActorCritic, Stage};

/// Arguments of `quadtrack export`.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// The checkpoint directory (teacher or student).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// The .safetensors file to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `quadtrack export`: the file is written beside its name and renamed into place.
pub fn run(args: ExportArgs) -> anyhow::Result<()> {
    let ExportArgs { checkpoint, out } = args;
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

/// The safetensors bytes of the policy saved in `dir`, with its config and stage as metadata.
fn export<M: Learnable>(dir: &Path) -> anyhow::Result<Vec<u8>> {
    let (config, state) = checkpoint::load::<M>(dir, &Device::flex().autodiff())
        .with_context(|| format!("cannot load {}", dir.display()))?;
    let mut metadata = std::collections::HashMap::new();
    metadata.insert("config".to_string(), toml::to_string(&config)?);
    metadata.insert("policy".to_string(), M::STAGE.to_string());
    Ok(learner::export::to_safetensors(&state.model, &state.obs_rms, metadata)?)
}
