//! The one way the orchestrator's commands write a JSON file (through a temporary sibling renamed
//! into place, so a failed write loses nothing already there) and report a result.

use std::path::Path;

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
