//! Checkpoints: a directory holding the config (`config.toml`), the weights (`model.bpk`, a burn
//! `ModuleRecord`), Adam's state (`optimizer.bpk`) and the rest (`state.json`: observation and
//! reward statistics, counters, and the CRC-32 of the other three files). A save writes every
//! file beside its final name, keeps the previous checkpoint as hard links (`*.prev`), renames
//! the new files into place (`state.json` last) and then drops the links; a load checks the
//! files against the sums in `state.json` and, if a save was interrupted between its renames,
//! falls back to the previous checkpoint, which is then whole.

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
    /// CRC-32 of the files saved with it (absent in checkpoints written before the sums).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    sums: Option<FileSums>,
}

/// CRC-32 (IEEE) of each file of one save.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
struct FileSums {
    config: u32,
    model: u32,
    optimizer: u32,
}

/// The file of a checkpoint that holds its whole `TrainConfig`.
pub const CONFIG_FILE: &str = "config.toml";

/// The files of a checkpoint, in the order a save renames them into place.
const FILES: [&str; 4] = [CONFIG_FILE, "model.bpk", "optimizer.bpk", "state.json"];

/// The suffix of the previous checkpoint's links while a save is under way.
const PREVIOUS: &str = "prev";

fn crc_of(path: &Path) -> Result<u32, CheckpointError> {
    Ok(crc32fast::hash(&std::fs::read(path).map_err(io(path))?))
}

/// `dir/name`, or with `suffix` appended as an extension.
fn file(dir: &Path, name: &str, suffix: Option<&str>) -> PathBuf {
    match suffix {
        Some(suffix) => dir.join(format!("{name}.{suffix}")),
        None => dir.join(name),
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |error| CheckpointError::Io { path: path.to_path_buf(), error }
}

fn corrupt(path: &Path, reason: impl ToString) -> CheckpointError {
    CheckpointError::Corrupt { path: path.to_path_buf(), reason: reason.to_string() }
}

/// Saves a run's state and config into `dir` (created if needed); the stage is the network's.
pub fn save<M: Learnable>(dir: &Path, config: &TrainConfig, state: &RunState<M>) -> Result<(), CheckpointError> {
    // A diverged policy must not replace a good checkpoint.
    if !is_finite(&state.model, &state.obs_rms, &state.return_rms) {
        return Err(CheckpointError::NonFiniteSave { path: dir.to_path_buf() });
    }
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let partial = |name: &str| file(dir, name, Some("partial"));
    let config_path = partial(CONFIG_FILE);
    let text = toml::to_string(config).map_err(|e| corrupt(&config_path, e))?;
    std::fs::write(&config_path, text).map_err(io(&config_path))?;
    let model_path = partial("model.bpk");
    state.model.valid().into_record().save(&model_path).map_err(|e| corrupt(&model_path, e))?;
    let optimizer_path = partial("optimizer.bpk");
    state.optimizer.save(&optimizer_path).map_err(|e| corrupt(&optimizer_path, e))?;
    let sums =
        FileSums { config: crc_of(&config_path)?, model: crc_of(&model_path)?, optimizer: crc_of(&optimizer_path)? };
    let state_path = partial("state.json");
    let file_content = StateFile {
        version: CHECKPOINT_VERSION,
        kind: M::STAGE,
        global_step: state.global_step,
        updates_done: state.updates_done,
        obs_rms: state.obs_rms.clone(),
        return_rms: state.return_rms.clone(),
        sums: Some(sums),
    };
    let json = serde_json::to_string_pretty(&file_content).map_err(|e| corrupt(&state_path, e))?;
    std::fs::write(&state_path, json).map_err(io(&state_path))?;
    // The previous checkpoint stays reachable, whole, until the new one is.
    let previous = FILES.iter().all(|name| dir.join(name).is_file());
    for name in FILES {
        let link = file(dir, name, Some(PREVIOUS));
        let _ = std::fs::remove_file(&link);
        if previous {
            std::fs::hard_link(dir.join(name), &link).map_err(io(&link))?;
        }
    }
    for name in FILES {
        std::fs::rename(partial(name), dir.join(name)).map_err(io(&dir.join(name)))?;
    }
    for name in FILES {
        let _ = std::fs::remove_file(file(dir, name, Some(PREVIOUS)));
    }
    Ok(())
}

/// Reads the config saved in a checkpoint directory.
pub fn load_config(dir: &Path) -> Result<TrainConfig, CheckpointError> {
    read_config(&dir.join(CONFIG_FILE))
}

fn read_config(path: &Path) -> Result<TrainConfig, CheckpointError> {
    TrainConfig::read(path).map_err(|e| match e {
        sim::ConfigFileError::Read { path, error } => CheckpointError::Io { path, error },
        sim::ConfigFileError::Invalid { path, error } => corrupt(&path, error),
    })
}

/// Which stage's policy a checkpoint directory holds, read from its `state.json`.
pub fn load_stage(dir: &Path) -> Result<Stage, CheckpointError> {
    Ok(read_state_file(dir)?.kind)
}

/// The environment steps a checkpoint directory's run had trained on, read from its `state.json`.
pub fn load_global_step(dir: &Path) -> Result<u64, CheckpointError> {
    Ok(read_state_file(dir)?.global_step)
}

fn read_state_file(dir: &Path) -> Result<StateFile, CheckpointError> {
    read_state_file_at(dir, &dir.join("state.json"))
}

fn read_state_file_at(dir: &Path, state_path: &Path) -> Result<StateFile, CheckpointError> {
    let text = std::fs::read_to_string(state_path).map_err(io(state_path))?;
    let file: StateFile = serde_json::from_str(&text).map_err(|e| corrupt(state_path, e))?;
    if file.version != CHECKPOINT_VERSION {
        let reason = format!("layout version {} (this build reads {CHECKPOINT_VERSION})", file.version);
        return Err(CheckpointError::Mismatch { path: dir.to_path_buf(), reason });
    }
    Ok(file)
}

/// Loads a checkpoint of `M`'s stage onto `device` (which should have autodiff to train
/// further). If its files do not match (a save was interrupted) and the previous checkpoint is
/// still there, that one is loaded, and said so.
pub fn load<M: Learnable>(dir: &Path, device: &Device) -> Result<(TrainConfig, RunState<M>), CheckpointError> {
    match load_set::<M>(dir, None, device) {
        Err(error @ (CheckpointError::Corrupt { .. } | CheckpointError::Io { .. }))
            if file(dir, "state.json", Some(PREVIOUS)).is_file() =>
        {
            let loaded = load_set::<M>(dir, Some(PREVIOUS), device).map_err(|_| error)?;
            link::log_line(format_args!(
                "checkpoint {}: the last save was interrupted; loaded the checkpoint before it (update {})",
                dir.display(),
                loaded.1.updates_done
            ));
            Ok(loaded)
        }
        result => result,
    }
}

fn load_set<M: Learnable>(
    dir: &Path,
    suffix: Option<&str>,
    device: &Device,
) -> Result<(TrainConfig, RunState<M>), CheckpointError> {
    let (config_path, model_path, optimizer_path) =
        (file(dir, CONFIG_FILE, suffix), file(dir, "model.bpk", suffix), file(dir, "optimizer.bpk", suffix));
    let file = read_state_file_at(dir, &file(dir, "state.json", suffix))?;
    if let Some(sums) = file.sums {
        for (path, sum) in [(&config_path, sums.config), (&model_path, sums.model), (&optimizer_path, sums.optimizer)] {
            if crc_of(path)? != sum {
                return Err(corrupt(path, "it is not the file its state.json was saved with (an interrupted save?)"));
            }
        }
    }
    let config = read_config(&config_path)?;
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
    let record = ModuleRecord::load(&model_path).map_err(|e| corrupt(&model_path, e))?;
    let model = nets::model::seeded_init(device, config.run.seed, || M::init(&config, device))
        .map_err(|e| mismatch(e.to_string()))?;
    let model = model
        .try_load_record(record)
        .map_err(|e| corrupt(&model_path, format!("weights do not fit the config's network: {e}")))?;
    if !is_finite(&model, &file.obs_rms, &file.return_rms) {
        return Err(CheckpointError::NonFinite { path: dir.to_path_buf() });
    }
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
