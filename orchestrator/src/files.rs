//! The one way the orchestrator's commands write a JSON file (through a temporary sibling renamed
//! into place, so a failed write loses nothing already there) and report a result.

use std::path::{Path, PathBuf};

use anyhow::Context;

/// Writes `value` as pretty JSON to `path`.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text + "\n").with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// The one way a command reports: `table` on stdout, and `value` as JSON at `json` if given
/// (saying where).
pub fn emit_report(table: &str, json: Option<&Path>, value: &impl serde::Serialize) -> anyhow::Result<()> {
    print!("{table}");
    if let Some(path) = json {
        write_json(path, value)?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

/// The file a finished run of an experiment holds its final evaluation in.
pub const EXPERIMENT_RESULT_FILE: &str = "final-eval.json";

/// The directory of an experiment's run of `arm` with `seed` under `dir`: `ARM-sSEED`.
pub fn experiment_run_dir(dir: &Path, arm: &str, seed: u64) -> PathBuf {
    dir.join(format!("{arm}-s{seed}"))
}

/// The arm and seed of an experiment's run directory (`ARM-sSEED`), if `path` names one.
pub fn experiment_run_of(path: &Path) -> Option<(String, u64)> {
    let (arm, seed) = path.file_name()?.to_str()?.rsplit_once("-s")?;
    Some((arm.to_owned(), seed.parse().ok()?))
}
