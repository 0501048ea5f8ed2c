//! `quadtrack runs`: the runs under a directory, one line each, from the files they wrote: the
//! stage and step counter of the checkpoint, the budget of its config, the last training return
//! and evaluation of `curve.csv`, the wall clock, and whether the run finished its budget.

use std::path::{Path, PathBuf};

use learner::checkpoint::{load_config, load_stage};

/// Arguments of `quadtrack runs`.
#[derive(Debug, clap::Args)]
pub struct RunsArgs {
    /// The directory whose runs are listed (runs in its subdirectories too, two levels down).
    #[arg(default_value = "runs")]
    pub dir: PathBuf,
}

/// What `quadtrack runs` shows of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunLine {
    /// The run directory, relative to the listed one.
    pub name: String,
    /// The checkpoint's stage, if it has a readable checkpoint.
    pub stage: Option<nets::Stage>,
    /// Environment steps of its last curve row.
    pub steps: Option<u64>,
    /// The steps its config's budget comes to: `ppo.total_timesteps` rounded down to whole batches.
    pub budget: Option<u64>,
    /// The last mean training return in its curve.
    pub last_return: Option<f64>,
    /// The last evaluation of the policy alone in its curve.
    pub last_eval: Option<f64>,
    /// Wall-clock seconds of its last curve row.
    pub wall_s: Option<f64>,
}

impl RunLine {
    /// Whether its curve reached its budget.
    pub fn finished(&self) -> bool {
        matches!((self.steps, self.budget), (Some(s), Some(b)) if s >= b)
    }
}

/// Runs `quadtrack runs`: the table of the runs under `--dir`.
pub fn run(args: RunsArgs) -> anyhow::Result<()> {
    let lines = list(&args.dir);
    if lines.is_empty() {
        eprintln!("no runs under {}", args.dir.display());
    }
    print!("{}", table(&lines));
    Ok(())
}

/// The runs under `dir` (a directory with a `curve.csv` or a `state.json`), sorted by name.
pub fn list(dir: &Path) -> Vec<RunLine> {
    let mut found = Vec::new();
    collect(dir, dir, 0, &mut found);
    found.sort_by(|a, b| a.name.cmp(&b.name));
    found
}

fn collect(root: &Path, dir: &Path, depth: usize, found: &mut Vec<RunLine>) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    let mut subdirs: Vec<PathBuf> = entries.flatten().map(|e| e.path()).filter(|p| p.is_dir()).collect();
    subdirs.sort();
    for sub in subdirs {
        if sub.join("curve.csv").is_file() || sub.join("state.json").is_file() {
            found.push(describe(root, &sub));
        } else if depth < 1 {
            collect(root, &sub, depth + 1, found);
        }
    }
}

fn describe(root: &Path, dir: &Path) -> RunLine {
    let last = |column: &str| {
        crate::tables::read_column(&dir.join("curve.csv"), column).ok().and_then(|points| points.last().copied())
    };
    let last_step = last("update").map(|p| p.0);
    RunLine {
        name: dir.strip_prefix(root).unwrap_or(dir).display().to_string(),
        stage: load_stage(dir).ok(),
        steps: last_step.map(|s| s as u64),
        budget: load_config(dir).ok().map(|c| (c.num_updates() * c.batch_size()) as u64),
        last_return: last("mean_return").map(|p| p.1),
        last_eval: last("eval_return").map(|p| p.1),
        wall_s: last("run_wall_s").or_else(|| last("wall_s")).map(|p| p.1),
    }
}

/// The table `quadtrack runs` prints.
pub fn table(lines: &[RunLine]) -> String {
    let width = lines.iter().map(|l| l.name.len()).max().unwrap_or(3).max(3);
    let mut out = format!(
        "{:<width$}  {:<7}  {:>11}  {:>11}  {:>8}  {:>8}  {:>8}  {}\n",
        "run", "stage", "steps", "budget", "return", "alone", "wall", "finished"
    );
    let num = |x: Option<u64>| x.map_or("-".into(), |v| v.to_string());
    let ret = |x: Option<f64>| x.map_or("-".into(), |v| format!("{v:.2}"));
    for l in lines {
        out += &format!(
            "{:<width$}  {:<7}  {:>11}  {:>11}  {:>8}  {:>8}  {:>8}  {}\n",
            l.name,
            l.stage.map_or("-".into(), |s| s.to_string()),
            num(l.steps),
            num(l.budget),
            ret(l.last_return),
            ret(l.last_eval),
            l.wall_s.map_or("-".into(), |w| format!("{w:.0} s")),
            if l.finished() { "yes" } else { "no" }
        );
    }
    out
}
