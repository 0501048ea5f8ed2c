//! An experiment's directory as the dashboard shows it: each arm's runs (`ARM-sSEED`), the one
//! training now with its progress and ETA, each finished run's evaluation, and their curves.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::files::{EXPERIMENT_RESULT_FILE as RESULT_FILE, experiment_run_dir, experiment_run_of};
use crate::tables::Table;

/// The columns of a run's curve the experiment's charts draw.
const CURVE_COLUMNS: [&str; 4] = ["global_step", "wall_s", "mean_return", "eval_return"];

/// An experiment to show: its directory and, when the experiment itself serves the page, its
/// arms and seeds (so runs not started yet are listed too).
#[derive(Debug, Clone)]
pub struct ExperimentSource {
    /// The directory of its runs.
    pub dir: PathBuf,
    /// Each arm's name and seeds, in the experiment's order.
    pub plan: Vec<(String, Vec<u64>)>,
}

impl ExperimentSource {
    /// The experiment in `dir`, its arms and seeds read from the run directories there.
    pub fn from_dir(dir: &Path) -> Option<ExperimentSource> {
        let mut plan: Vec<(String, Vec<u64>)> = Vec::new();
        let mut entries: Vec<PathBuf> = std::fs::read_dir(dir).ok()?.flatten().map(|e| e.path()).collect();
        entries.sort();
        for path in entries {
            let Some((arm, seed)) = experiment_run_of(&path) else { continue };
            if !path.join("curve.csv").is_file() {
                continue;
            }
            match plan.iter_mut().find(|(name, _)| *name == arm) {
                Some((_, seeds)) => seeds.push(seed),
                None => plan.push((arm, vec![seed])),
            }
        }
        for (_, seeds) in &mut plan {
            seeds.sort_unstable();
        }
        (!plan.is_empty()).then(|| ExperimentSource { dir: dir.to_path_buf(), plan })
    }
}

/// An experiment as the page draws it.
#[derive(Debug, Clone, Serialize)]
pub struct ExperimentView {
    /// Its directory as given.
    pub dir: String,
    /// Its arms, in order.
    pub arms: Vec<ArmView>,
    /// The run being trained now, if one is.
    pub training: Option<Training>,
}

/// One arm's runs.
#[derive(Debug, Clone, Serialize)]
pub struct ArmView {
    /// The arm's name.
    pub name: String,
    /// Its runs, by seed.
    pub runs: Vec<SeedRun>,
}

/// One run of an arm.
#[derive(Debug, Clone, Serialize)]
pub struct SeedRun {
    /// Its seed.
    pub seed: u64,
    /// "finished", "training", "stopped" (a curve, no evaluation, not the newest) or "not run yet".
    pub state: &'static str,
    /// Its final evaluation, once finished.
    pub eval: Option<FinalEval>,
    /// Its curve (steps, wall clock, training return, the policy alone), thinned.
    pub curve: Option<Table>,
}

/// A finished run's evaluation of the policy alone.
#[derive(Debug, Clone, Serialize)]
pub struct FinalEval {
    /// Episodes evaluated.
    pub episodes: u64,
    /// Their mean return.
    pub mean_return: f64,
    /// The share that ended in a collision.
    pub collision_fraction: f64,
}

/// The run being trained: its progress and the time left at its rate so far.
#[derive(Debug, Clone, Serialize)]
pub struct Training {
    /// Its arm.
    pub arm: String,
    /// Its seed.
    pub seed: u64,
    /// Environment steps done.
    pub steps: f64,
    /// Its budget, from its config.
    pub budget_steps: Option<u64>,
    /// Seconds left.
    pub eta_s: Option<f64>,
}

/// The view of `source` now.
pub fn view(source: &ExperimentSource, max_rows: usize) -> ExperimentView {
    let mut training: Option<(std::time::SystemTime, Training)> = None;
    let mut arms = Vec::new();
    for (name, seeds) in &source.plan {
        let mut runs = Vec::new();
        for &seed in seeds {
            let dir = experiment_run_dir(&source.dir, name, seed);
            let curve = Table::read(&dir.join("curve.csv")).ok();
            let eval = final_eval(&dir);
            let state = match (&eval, &curve) {
                (Some(_), _) => "finished",
                (None, Some(_)) => "stopped",
                (None, None) => "not run yet",
            };
            if state == "stopped"
                && let Some(curve) = &curve
                && let Ok(modified) = std::fs::metadata(dir.join("curve.csv")).and_then(|m| m.modified())
                && training.as_ref().is_none_or(|(newest, _)| modified > *newest)
            {
                training = Some((modified, progress(name, seed, &dir, curve)));
            }
            let curve = curve.map(|c| c.select(&CURVE_COLUMNS).thinned(max_rows));
            runs.push(SeedRun { seed, state, eval, curve });
        }
        arms.push(ArmView { name: name.clone(), runs });
    }
    // The newest unfinished run is the one being trained; the experiment trains one at a time.
    let training = training.map(|(_, t)| t);
    if let Some(t) = &training {
        let run = arms.iter_mut().find(|a| a.name == t.arm).and_then(|a| a.runs.iter_mut().find(|r| r.seed == t.seed));
        if let Some(run) = run {
            run.state = "training";
        }
    }
    ExperimentView { dir: source.dir.display().to_string(), arms, training }
}

/// A finished run's evaluation, from its result file.
fn final_eval(dir: &Path) -> Option<FinalEval> {
    let text = std::fs::read_to_string(dir.join(RESULT_FILE)).ok()?;
    let result: serde_json::Value = serde_json::from_str(&text).ok()?;
    let eval = &result["eval"];
    Some(FinalEval {
        episodes: eval["episodes"].as_u64()?,
        mean_return: eval["mean_return"].as_f64()?,
        collision_fraction: eval["collision_fraction"].as_f64()?,
    })
}

/// How far the run in `dir` has come, from the last row of its curve.
fn progress(arm: &str, seed: u64, dir: &Path, curve: &Table) -> Training {
    let last = curve.rows.last();
    let cell = |name: &str| Some(last?[curve.column(name)?]).flatten();
    let (steps, wall) = (cell("global_step").unwrap_or(0.0), cell("wall_s"));
    let budget_steps = learner::checkpoint::load_config(dir).ok().and_then(|c| c.budget_steps());
    let eta_s = match (budget_steps, wall) {
        (Some(budget), Some(wall)) if steps > 0.0 && wall > 0.0 => {
            Some((budget as f64 - steps).max(0.0) * wall / steps)
        }
        _ => None,
    };
    Training { arm: arm.to_owned(), seed, steps, budget_steps, eta_s }
}
