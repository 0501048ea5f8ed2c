//! Checkpoints: a directory holding the config (`config.toml`), the weights (`model.bpk`, a burn
//! `ModuleRecord`), Adam's state (`optimizer.bpk`) and the rest (`state.json`: observation and
//! reward statistics, counters). Every file is written beside its final name and renamed into
//! place, so an interrupted save never damages the previous checkpoint.

use std::path::{Path, PathBuf};

use burn::store::ModuleRecord;
use burn::tensor::Device;
use nets::normalize::RunningMeanStd;
use nets::snapshot::is_finite;
use nets::{Stage, TrainConfig};
use serde::{Deserialize, Serialize};
use sim::TomlConfig;

use crate::update::{Learnable, RunState, adam};

/// Layout version of `state.json`; a reader refuses versions it does not know.
pub const CHECKPOINT_VERSION: u32 = 2;

/// Why a checkpoint could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// A file could not be read or written.
    #[error("checkpoint file {path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said (shown in the message, so not also chained as a source).
        error: std::io::Error,
    },
    /// A file is there but its content is not what it should be.
    #[error("checkpoint file {path} is not valid: {reason}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The policy to be saved, or the one saved, holds a NaN or an infinity.
    #[error("checkpoint {path}: the policy holds a NaN or an infinity (nothing was written)")]
    NonFiniteSave {
        /// The checkpoint directory.
        path: PathBuf,
    },
    /// The saved policy holds a NaN or an infinity.
    #[error("checkpoint {path} holds a NaN or an infinity in its weights or statistics")]
    NonFinite {
        /// The checkpoint directory.
        path: PathBuf,
    },
    /// The checkpoint is of another kind or version, or does not fit its own config.
    #[error("checkpoint {path} does not match: {reason}")]
    Mismatch {
        /// The checkpoint directory.
        path: PathBuf,
        /// What differs.
        reason: String,
    },
}

/// The non-tensor part of a checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct StateFile {
    version: u32,
    kind: Stage,
    global_step: u64,
    updates_done: usize,
    obs_rms: RunningMeanStd,
    return_rms: RunningMeanStd,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |error| CheckpointError::Io { path: path.to_path_buf(), error }
}

fn corrupt(path: &Path, reason: impl ToString) -> CheckpointError {
    CheckpointError::Corrupt { path: path.to_path_buf(), reason: reason.to_string() }
}

/// Writes through a temporary sibling and renames it into place.
fn write_atomically(
    path: &Path,
    write: impl FnOnce(&Path) -> Result<(), CheckpointError>,
) -> Result<(), CheckpointError> {
    let tmp = path.with_extension("partial");
    write(&tmp)?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

/// Saves a run's state and config into `dir` (created if needed); the stage is the network's.
pub fn save<M: Learnable>(dir: &Path, config: &TrainConfig, state: &RunState<M>) -> Result<(), CheckpointError> {
    // A diverged policy must not replace a good checkpoint.
    if !is_finite(&state.model, &state.obs_rms, &state.return_rms) {
        return Err(CheckpointError::NonFiniteSave { path: dir.to_path_buf() });
    }
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let config_path = dir.join("config.toml");
    let text = toml::to_string(config).map_err(|e| corrupt(&config_path, e))?;
    write_atomically(&config_path, |tmp| std::fs::write(tmp, text).map_err(io(tmp)))?;
    let model_path = dir.join("model.bpk");
    write_atomically(&model_path, |tmp| state.model.valid().into_record().save(tmp).map_err(|e| corrupt(tmp, e)))?;
    let optimizer_path = dir.join("optimizer.bpk");
    write_atomically(&optimizer_path, |tmp| state.optimizer.save(tmp).map_err(|e| corrupt(tmp, e)))?;
    let state_path = dir.join("state.json");
    let file = StateFile {
        version: CHECKPOINT_VERSION,
        kind: M::STAGE,
        global_step: state.global_step,
        updates_done: state.updates_done,
        obs_rms: state.obs_rms.clone(),
        return_rms: state.return_rms.clone(),
    };
    let json = serde_json::to_string_pretty(&file).map_err(|e| corrupt(&state_path, e))?;
    write_atomically(&state_path, |tmp| std::fs::write(tmp, json).map_err(io(tmp)))
}

/// Reads the config saved in a checkpoint directory.
pub fn load_config(dir: &Path) -> Result<TrainConfig, CheckpointError> {
    let path = dir.join("config.toml");
    TrainConfig::read(&path).map_err(|e| match e {
        sim::ConfigFileError::Read { path, error } => CheckpointError::Io { path, error },
        sim::ConfigFileError::Invalid { path, error } => corrupt(&path, error),
    })
}

/// Which stage's policy a checkpoint directory holds, read from its `state.json`.
pub fn load_stage(dir: &Path) -> Result<Stage, CheckpointError> {
    Ok(read_state_file(dir)?.kind)
}

fn read_state_file(dir: &Path) -> Result<StateFile, CheckpointError> {
    let state_path = dir.join("state.json");
    let text = std::fs::read_to_string(&state_path).map_err(io(&state_path))?;
    let file: StateFile = serde_json::from_str(&text).map_err(|e| corrupt(&state_path, e))?;
    if file.version != CHECKPOINT_VERSION {
        let reason = format!("layout version {} (this build reads {CHECKPOINT_VERSION})", file.version);
        return Err(CheckpointError::Mismatch { path: dir.to_path_buf(), reason });
    }
    Ok(file)
}

/// Loads a checkpoint of `M`'s stage onto `device` (which should have autodiff to train further).
pub fn load<M: Learnable>(dir: &Path, device: &Device) -> Result<(TrainConfig, RunState<M>), CheckpointError> {
    let config = load_config(dir)?;
    let file = read_state_file(dir)?;
    let mismatch = |reason: String| CheckpointError::Mismatch { path: dir.to_path_buf(), reason };
    if file.kind != M::STAGE {
        return Err(mismatch(format!("it holds a {} policy, not a {}", file.kind, M::STAGE)));
    }
    if file.obs_rms.features() != M::STAGE.normalised_features()
        || file.obs_rms.var.len() != file.obs_rms.features()
        || file.return_rms.features() != 1
        || file.return_rms.var.len() != 1
    {
        return Err(mismatch("its statistics do not fit its config".into()));
    }
    let model_path = dir.join("model.bpk");
    let record = ModuleRecord::load(&model_path).map_err(|e| corrupt(&model_path, e))?;
    let model = nets::model::seeded_init(device, config.run.seed, || M::init(&config, device))
        .map_err(|e| mismatch(e.to_string()))?;
    let model = model
        .try_load_record(record)
        .map_err(|e| corrupt(&model_path, format!("weights do not fit the config's network: {e}")))?;
    if !is_finite(&model, &file.obs_rms, &file.return_rms) {
        return Err(CheckpointError::NonFinite { path: dir.to_path_buf() });
    }
    let optimizer_path = dir.join("optimizer.bpk");
    let optimizer = adam(&config).load(&optimizer_path).map_err(|e| corrupt(&optimizer_path, e))?;
    let state = RunState {
        model,
        optimizer,
        obs_rms: file.obs_rms,
        return_rms: file.return_rms,
        global_step: file.global_step,
        updates_done: file.updates_done,
    };
    Ok((config, state))
}
