//! `quadtrack experiment FILE`: a comparison of training configurations over seeds, such as the
//! paper's Fig. 9, run one training after another with the serial runner, then reported.
//!
//! Each arm is a training config with overrides; each (arm, seed) run trains to the experiment's
//! step budget in `OUT/ARM-sSEED/` and is then evaluated on the experiment's evaluation task
//! (`final-eval.json`). Runs already evaluated are skipped, so an interrupted experiment picks up
//! where it stopped (a run cut short is started again). With a `record` directory (kept in the
//! repository), every finished run's curve, config and evaluation are copied there, and a run
//! found there is taken from it instead of trained: an experiment longer than one machine's
//! session goes on from its committed runs on another. The report (`report.md`, `report.json`,
//! `figure.png`) is made from the run directories alone: every figure in it can be redrawn with
//! `--report-only`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use burn::tensor::Device;
use learner::Learnable;
use nets::{CnnActorCritic, MlpActorCritic, Stage, TrainConfig};
use plotters::prelude::*;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};
use sim::TomlConfig;

/// Arguments of `quadtrack experiment`.
#[derive(Debug, clap::Args)]
pub struct ExperimentArgs {
    /// The experiment file (TOML), for example `configs/experiments/fig9.toml`.
    pub file: PathBuf,
    /// Directory of the runs and the report (default: `runs/` and the file's name).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Make the report from the runs already finished; train nothing.
    #[arg(long)]
    pub report_only: bool,
    /// Train only the runs of these arms (comma-separated names); the report still shows every
    /// arm's finished runs.
    #[arg(long, value_delimiter = ',')]
    pub arms: Vec<String>,
    /// How the runs show their progress.
    #[command(flatten)]
    pub display: crate::watch::console::DisplayArgs,
    /// A dashboard of the experiment while it runs: each arm's runs, the one training with its
    /// progress, the curves.
    #[command(flatten)]
    pub serve: crate::watch::dashboard::ServeArgs,
}

/// An experiment file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Experiment {
    /// The title of the figure and the report.
    pub title: String,
    /// The teacher checkpoint every student run learns from (and takes its reward scale from).
    pub teacher: Option<PathBuf>,
    /// Environment steps of every run (`ppo.total_timesteps`).
    pub total_timesteps: u64,
    /// Fresh episodes (mean action) of each run's final evaluation.
    #[serde(default = "default_eval_episodes")]
    pub eval_episodes: usize,
    /// A training config whose simulator every final evaluation runs in, so that arms trained
    /// on different rewards (such as w = 0.1) are scored on one task.
    pub evaluate_on: PathBuf,
    /// Pairs [A, B] of arm names: the report gives the probability that A's run beats B's.
    #[serde(default)]
    pub compare: Vec<[String; 2]>,
    /// Returns of the policy alone for which the report gives each run's time to reach them: the
    /// environment steps and wall clock of its first evaluation during training at or above each.
    #[serde(default)]
    pub thresholds: Vec<f64>,
    /// A directory of finished runs (`ARM-sSEED/` with `curve.csv`, `config.toml` and
    /// `final-eval.json`), relative to the working directory: runs found there are taken
    /// instead of trained, and every run trained is copied there as it ends.
    pub record: Option<PathBuf>,
    /// The configurations compared.
    pub arms: Vec<Arm>,
    /// `evaluate_on`'s simulator, read with the file.
    #[serde(skip)]
    pub task: sim::SimConfig,
}

fn default_eval_episodes() -> usize {
    256
}

/// One configuration of an experiment, run on several seeds.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arm {
    /// Short name: the run directories' prefix (letters, digits and '-').
    pub name: String,
    /// The legend's label.
    pub label: String,
    /// Which policy the arm trains.
    #[serde(default = "default_stage")]
    pub stage: Stage,
    /// The training config the arm starts from.
    pub config: PathBuf,
    /// Config values replaced (`{ student.algorithm = "ppo" }`); every key must be one of the
    /// config's. `ppo.total_timesteps` here gives the arm a budget of its own.
    #[serde(default)]
    pub set: toml::Table,
    /// The seeds (`run.seed`) the arm is run with.
    pub seeds: Vec<u64>,
}

fn default_stage() -> Stage {
    Stage::Student
}

/// What a finished run left in `final-eval.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunResult {
    /// The arm's name.
    pub arm: String,
    /// The run's seed.
    pub seed: u64,
    /// Environment steps trained on.
    pub steps: u64,
    /// Wall clock of the training (the final evaluation not included), in seconds.
    pub wall_s: f64,
    /// The machine it ran on.
    pub machine: String,
    /// The final evaluation on the experiment's task.
    pub eval: actor::eval::EvalReport,
}

impl Experiment {
    /// Reads and checks an experiment file; every config it names is read and validated too.
    pub fn read(path: &Path) -> anyhow::Result<Experiment> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let mut experiment: Experiment =
            toml::from_str(&text).with_context(|| format!("experiment {}", path.display()))?;
        experiment.task =
            TrainConfig::read(&experiment.evaluate_on).with_context(|| format!("experiment {}", path.display()))?.sim;
        experiment.check().with_context(|| format!("experiment {}", path.display()))?;
        Ok(experiment)
    }

    fn check(&self) -> anyhow::Result<()> {
        anyhow::ensure!(self.total_timesteps > 0, "total_timesteps must be positive");
        anyhow::ensure!(self.eval_episodes > 0, "eval_episodes must be positive");
        anyhow::ensure!(!self.arms.is_empty(), "arms: at least one arm is needed");
        for (i, arm) in self.arms.iter().enumerate() {
            anyhow::ensure!(
                !arm.name.is_empty() && arm.name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-'),
                "arms[{i}].name {:?}: only letters, digits and '-'",
                arm.name
            );
            anyhow::ensure!(
                self.arms[..i].iter().all(|other| other.name != arm.name),
                "arms[{i}].name {:?} is used twice",
                arm.name
            );
            anyhow::ensure!(!arm.seeds.is_empty(), "arms[{i}].seeds: at least one seed");
            anyhow::ensure!(
                arm.stage == Stage::Teacher || self.teacher.is_some(),
                "arms[{i}] trains a student: the experiment needs a teacher"
            );
            arm.config(self, arm.seeds[0]).with_context(|| format!("arms[{i}] ({})", arm.name))?;
        }
        for (i, pair) in self.compare.iter().enumerate() {
            for name in pair {
                anyhow::ensure!(self.arms.iter().any(|a| &a.name == name), "compare[{i}]: no arm named {name:?}");
            }
        }
        Ok(())
    }

    /// The runs in the order they are trained: every arm's first seed, then every arm's second,
    /// so that an experiment cut short has as many seeds of each arm as it can.
    fn runs(&self) -> Vec<(&Arm, u64)> {
        let most = self.arms.iter().map(|a| a.seeds.len()).max().unwrap_or(0);
        (0..most).flat_map(|i| self.arms.iter().filter_map(move |a| a.seeds.get(i).map(|&s| (a, s)))).collect()
    }
}

impl Arm {
    /// The arm's training config for `seed`: its file with the experiment's budget, then `set`
    /// applied (which may give the arm a budget of its own).
    pub fn config(&self, experiment: &Experiment, seed: u64) -> anyhow::Result<TrainConfig> {
        let mut base = TrainConfig::read(&self.config)?;
        base.ppo.total_timesteps = experiment.total_timesteps;
        let mut config = sim::config::with_overrides(&base, &self.set).context("set")?;
        config.run.seed = seed;
        config.validate()?;
        Ok(config)
    }

    fn dir(&self, out: &Path, seed: u64) -> PathBuf {
        crate::files::experiment_run_dir(out, &self.name, seed)
    }
}

/// Runs `quadtrack experiment`.
pub fn run(args: ExperimentArgs) -> anyhow::Result<()> {
    let experiment = Experiment::read(&args.file)?;
    let stem = args.file.file_stem().map_or("experiment".into(), |s| s.to_string_lossy().into_owned());
    let out = args.out.unwrap_or_else(|| PathBuf::from("runs").join(stem));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    if let Some(name) = args.arms.iter().find(|name| experiment.arms.iter().all(|a| &a.name != *name)) {
        anyhow::bail!("--arms: the experiment has no arm named {name:?}");
    }
    let _dashboard = match &args.serve.dashboard {
        Some(addr) => {
            let addr = crate::watch::dashboard::parse_addr(addr, args.serve.dashboard_public)?;
            let plan = experiment.arms.iter().map(|a| (a.name.clone(), a.seeds.clone())).collect();
            let experiments = vec![crate::watch::dashboard::ExperimentSource { dir: out.clone(), plan }];
            let source = crate::watch::dashboard::Source { dirs: Vec::new(), live: None, experiments };
            let dashboard = crate::watch::dashboard::Dashboard::serve(addr, source)?;
            eprintln!("dashboard at {}", dashboard.url());
            Some(dashboard)
        }
        None => None,
    };
    if !args.report_only {
        let mut runs = experiment.runs();
        runs.retain(|(arm, _)| args.arms.is_empty() || args.arms.contains(&arm.name));
        for (i, (arm, seed)) in runs.iter().enumerate() {
            let dir = arm.dir(&out, *seed);
            if dir.join(RESULT_FILE).is_file() {
                eprintln!("[{}/{}] {} seed {seed}: done before, kept", i + 1, runs.len(), arm.name);
                continue;
            }
            if let Some(record) = &experiment.record
                && take_recorded(&experiment, arm, *seed, &arm.dir(record, *seed), &dir)?
            {
                eprintln!("[{}/{}] {} seed {seed}: taken from {}", i + 1, runs.len(), arm.name, record.display());
                continue;
            }
            eprintln!("[{}/{}] {} seed {seed}: training into {}", i + 1, runs.len(), arm.name, dir.display());
            let result = train_and_evaluate(&experiment, arm, *seed, &dir, args.display)?;
            eprintln!(
                "[{}/{}] {} seed {seed}: {} steps in {:.0} s, alone {:.2} ± {:.2} over {} episodes",
                i + 1,
                runs.len(),
                arm.name,
                result.steps,
                result.wall_s,
                result.eval.mean_return,
                result.eval.std_return,
                result.eval.episodes
            );
            if let Some(record) = &experiment.record {
                copy_run(&dir, &arm.dir(record, *seed))?;
            }
        }
    }
    let report = report(&experiment, &out)?;
    crate::files::write_json(&out.join("report.json"), &report)?;
    let table = report.markdown();
    std::fs::write(out.join("report.md"), &table).with_context(|| format!("cannot write {}", out.display()))?;
    plot(&experiment, &report, &out.join("figure.png"))?;
    print!("{table}");
    eprintln!("wrote {}/report.md, report.json and figure.png", out.display());
    Ok(())
}

const RESULT_FILE: &str = crate::files::EXPERIMENT_RESULT_FILE;

/// What the record keeps of a run: enough for the report, not the weights.
const RECORDED_FILES: [&str; 3] = ["curve.csv", learner::checkpoint::CONFIG_FILE, RESULT_FILE];

/// Copies the recorded run `recorded` into `dir` if the record holds it whole; false if it does
/// not. A recorded run of another config than the arm's is an error, not a run to retrain over.
fn take_recorded(experiment: &Experiment, arm: &Arm, seed: u64, recorded: &Path, dir: &Path) -> anyhow::Result<bool> {
    if !RECORDED_FILES.iter().all(|f| recorded.join(f).is_file()) {
        return Ok(false);
    }
    let config = learner::checkpoint::load_config(recorded)?;
    anyhow::ensure!(
        config == arm.config(experiment, seed)?,
        "{} was trained with another config than arm {} seed {seed} has now: remove it to train the run again",
        recorded.display(),
        arm.name
    );
    copy_run(recorded, dir)?;
    Ok(true)
}

/// Copies a run's recorded files from `from` to `to`, the result last (its presence marks the
/// run whole).
fn copy_run(from: &Path, to: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(to).with_context(|| format!("cannot create {}", to.display()))?;
    for file in RECORDED_FILES {
        std::fs::copy(from.join(file), to.join(file))
            .with_context(|| format!("cannot copy {} to {}", from.join(file).display(), to.display()))?;
    }
    Ok(())
}

/// Trains one run from scratch into `dir` and evaluates it on the experiment's task.
fn train_and_evaluate(
    experiment: &Experiment,
    arm: &Arm,
    seed: u64,
    dir: &Path,
    display: crate::watch::console::DisplayArgs,
) -> anyhow::Result<RunResult> {
    if dir.exists() {
        // A run cut short: its curve would be appended to, so it starts again from nothing.
        std::fs::remove_dir_all(dir).with_context(|| format!("cannot clear {}", dir.display()))?;
    }
    let config = arm.config(experiment, seed)?;
    crate::run::footprint::check_run_fits(&config, arm.stage, 1)?;
    let display = display.display(config.run.log_every);
    match arm.stage {
        Stage::Teacher => train_one::<MlpActorCritic>(experiment, arm, &config, seed, dir, display),
        Stage::Student => train_one::<CnnActorCritic>(experiment, arm, &config, seed, dir, display),
    }
}

fn train_one<M: Learnable>(
    experiment: &Experiment,
    arm: &Arm,
    config: &TrainConfig,
    seed: u64,
    dir: &Path,
    display: crate::watch::console::Display,
) -> anyhow::Result<RunResult> {
    let teacher = experiment.teacher.as_deref().filter(|_| arm.stage == Stage::Student);
    let behavior = crate::run::process::behavior_for(config, arm.stage, teacher)?;
    let device = Device::flex().autodiff();
    let state = crate::run::process::initial_state::<M>(config, None, teacher, &device)?;
    let machine = crate::machine::Machine::current().to_string();
    let what = format!("{} ({}, seed {seed}, serial runner)", arm.stage, arm.name);
    let start = Instant::now();
    let (state, _) = crate::run::bookkeeping::train_with_progress::<M, _>(
        config,
        state,
        dir,
        &what,
        &machine,
        display,
        |state, cb| Ok(crate::run::serial::train(config, state, behavior, &device, cb)?),
    )?;
    let wall_s = start.elapsed().as_secs_f64();
    let mut task = config.clone();
    task.sim = experiment.task.clone();
    let eval = actor::eval::evaluate_trained(
        &task,
        &state.model,
        &state.obs_rms,
        experiment.eval_episodes,
        true,
        actor::eval::EVAL_SEED,
    )?;
    let result = RunResult { arm: arm.name.clone(), seed, steps: state.global_step, wall_s, machine, eval };
    crate::files::write_json(&dir.join(RESULT_FILE), &result)?;
    Ok(result)
}

/// One learning curve: (environment steps, value) points.
type Curve = Vec<(f64, f64)>;

/// What the report says about one arm.
#[derive(Debug, Clone, Serialize)]
pub struct ArmReport {
    /// The arm's name.
    pub name: String,
    /// The legend's label.
    pub label: String,
    /// Its finished runs.
    pub runs: Vec<RunResult>,
    /// The mean over runs of each run's mean final return, with a 95% bootstrap interval over runs.
    pub mean: Estimate,
    /// The interquartile mean of all final episodes of all runs, with a 95% bootstrap interval
    /// (runs resampled, then episodes within each).
    pub iqm: Estimate,
    /// Each run's ε-mixed training return (per update).
    #[serde(skip)]
    pub train_curves: Vec<Curve>,
    /// Each run's return of the policy alone (every `run.eval_every` updates).
    #[serde(skip)]
    pub alone_curves: Vec<Curve>,
    /// What each run's curve says, in the order of `runs`.
    pub progress: Vec<RunProgress>,
}

/// Updates at the end of a run whose ε-mixed training return the report averages.
const LAST_UPDATES: usize = 20;

/// What one run's curve says about its training.
#[derive(Debug, Clone, Serialize)]
pub struct RunProgress {
    /// The mean ε-mixed training return of its last [`LAST_UPDATES`] updates.
    pub final_training_return: f64,
    /// For each of the experiment's thresholds, when the policy alone first reached it.
    pub reached: Vec<Reached>,
}

/// When a run's policy alone first evaluated at or above a return during training.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Reached {
    /// The return.
    pub threshold: f64,
    /// Environment steps at that evaluation; None if no evaluation reached it.
    pub steps: Option<f64>,
    /// Wall clock of the run at that evaluation, in seconds.
    pub wall_s: Option<f64>,
}

impl RunProgress {
    /// Reads a run's curve: its training return, its evaluations and their wall clock.
    fn of(curve: &Path, train: &Curve, alone: &Curve, thresholds: &[f64]) -> anyhow::Result<RunProgress> {
        let wall = crate::tables::read_column(curve, "wall_s")?;
        let tail = &train[train.len().saturating_sub(LAST_UPDATES)..];
        let reached = thresholds
            .iter()
            .map(|&threshold| {
                let steps = alone.iter().find(|p| p.1 >= threshold).map(|p| p.0);
                let wall_s = steps.and_then(|x| wall.iter().find(|p| p.0 == x).map(|p| p.1));
                Reached { threshold, steps, wall_s }
            })
            .collect();
        Ok(RunProgress { final_training_return: mean(&tail.iter().map(|p| p.1).collect::<Vec<_>>()), reached })
    }
}

/// A point estimate with a 95% interval.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Estimate {
    /// The estimate.
    pub value: f64,
    /// The interval's lower end.
    pub low: f64,
    /// The interval's upper end.
    pub high: f64,
}

/// The probability that a run of arm `a` ends with a higher final return than a run of `b`,
/// over all pairs of their runs (ties count half).
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    /// The first arm.
    pub a: String,
    /// The second arm.
    pub b: String,
    /// P(a's run > b's run), with a 95% bootstrap interval (the runs of each arm resampled).
    pub probability: Estimate,
    /// Pairs of runs compared.
    pub pairs: usize,
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// The experiment's title.
    pub title: String,
    /// The step budget of every run.
    pub total_timesteps: u64,
    /// The arms with their runs.
    pub arms: Vec<ArmReport>,
    /// The comparisons the experiment asked for.
    pub comparisons: Vec<Comparison>,
}

const BOOTSTRAP_SAMPLES: usize = 2000;

fn report(experiment: &Experiment, out: &Path) -> anyhow::Result<Report> {
    let mut rng = Pcg64::seed_from_u64(0x5eed);
    let mut arms = Vec::new();
    for arm in &experiment.arms {
        let (mut runs, mut train_curves, mut alone_curves, mut progress) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for &seed in &arm.seeds {
            let dir = arm.dir(out, seed);
            let path = dir.join(RESULT_FILE);
            if !path.is_file() {
                continue;
            }
            let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
            runs.push(serde_json::from_str::<RunResult>(&text).with_context(|| format!("{}", path.display()))?);
            let curve = dir.join("curve.csv");
            let (train, alone) = (
                crate::tables::read_column(&curve, "mean_return")?,
                crate::tables::read_column(&curve, "eval_return")?,
            );
            progress.push(RunProgress::of(&curve, &train, &alone, &experiment.thresholds)?);
            train_curves.push(train);
            alone_curves.push(alone);
        }
        let means: Vec<f64> = runs.iter().map(|r| r.eval.mean_return).collect();
        let episodes: Vec<&[f64]> = runs.iter().map(|r| r.eval.returns.as_slice()).collect();
        arms.push(ArmReport {
            name: arm.name.clone(),
            label: arm.label.clone(),
            mean: bootstrap(
                &mut rng,
                &means,
                |_, picks| picks.iter().map(|&i| means[i]).sum::<f64>() / picks.len() as f64,
                mean,
            ),
            iqm: bootstrap(
                &mut rng,
                &means,
                |rng, picks| {
                    let pooled: Vec<f64> = picks
                        .iter()
                        .flat_map(|&i| {
                            let run = episodes[i];
                            (0..run.len()).map(|_| run[rng.random_range(0..run.len())]).collect::<Vec<_>>()
                        })
                        .collect();
                    iqm(pooled)
                },
                |_| iqm(episodes.iter().flat_map(|e| e.iter().copied()).collect()),
            ),
            runs,
            train_curves,
            alone_curves,
            progress,
        });
    }
    let comparisons = experiment
        .compare
        .iter()
        .map(|[a, b]| {
            let finals = |name: &str| -> Vec<f64> {
                arms.iter()
                    .find(|r| r.name == name)
                    .map_or(Vec::new(), |r| r.runs.iter().map(|x| x.eval.mean_return).collect())
            };
            let (xs, ys) = (finals(a), finals(b));
            Comparison {
                a: a.clone(),
                b: b.clone(),
                probability: probability_of_improvement(&mut rng, &xs, &ys),
                pairs: xs.len() * ys.len(),
            }
        })
        .collect();
    Ok(Report { title: experiment.title.clone(), total_timesteps: experiment.total_timesteps, arms, comparisons })
}

/// P(X > Y) for a run X of `xs` and a run Y of `ys` over all their pairs (ties count half), with
/// a 95% bootstrap interval that resamples the runs of each; NaN where an arm has no run.
fn probability_of_improvement(rng: &mut Pcg64, xs: &[f64], ys: &[f64]) -> Estimate {
    let wins = |xs: &[f64], ys: &[f64]| -> f64 {
        let pairs = xs.iter().flat_map(|x| ys.iter().map(move |y| (x, y)));
        let score: f64 = pairs
            .map(|(x, y)| {
                if x > y {
                    1.0
                } else if x == y {
                    0.5
                } else {
                    0.0
                }
            })
            .sum();
        score / (xs.len() * ys.len()) as f64
    };
    if ys.is_empty() {
        return Estimate { value: f64::NAN, low: f64::NAN, high: f64::NAN };
    }
    bootstrap(
        rng,
        xs,
        |rng, picks| {
            let xs: Vec<f64> = picks.iter().map(|&i| xs[i]).collect();
            let ys: Vec<f64> = (0..ys.len()).map(|_| ys[rng.random_range(0..ys.len())]).collect();
            wins(&xs, &ys)
        },
        |xs| wins(xs, ys),
    )
}

fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len().max(1) as f64
}

/// The mean of the middle half of `values` (sorted; a quarter cut from each end, rounded down).
fn iqm(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    let cut = values.len() / 4;
    mean(&values[cut..values.len() - cut])
}

/// `point(values)` with the 2.5% and 97.5% percentiles of `statistic` over bootstrap resamples
/// of the runs (indices into `values`, drawn with replacement); NaN for no run.
fn bootstrap(
    rng: &mut Pcg64,
    values: &[f64],
    mut statistic: impl FnMut(&mut Pcg64, &[usize]) -> f64,
    point: impl Fn(&[f64]) -> f64,
) -> Estimate {
    if values.is_empty() {
        return Estimate { value: f64::NAN, low: f64::NAN, high: f64::NAN };
    }
    let mut samples: Vec<f64> = (0..BOOTSTRAP_SAMPLES)
        .map(|_| {
            let picks: Vec<usize> = (0..values.len()).map(|_| rng.random_range(0..values.len())).collect();
            statistic(rng, &picks)
        })
        .collect();
    samples.sort_by(f64::total_cmp);
    let at = |q: f64| samples[((q * (samples.len() - 1) as f64).round() as usize).min(samples.len() - 1)];
    Estimate { value: point(values), low: at(0.025), high: at(0.975) }
}

impl Report {
    /// The report as a Markdown page: one row per arm, then the comparisons.
    pub fn markdown(&self) -> String {
        let machines: std::collections::BTreeSet<&str> =
            self.arms.iter().flat_map(|a| a.runs.iter().map(|r| r.machine.as_str())).collect();
        let mut s = format!(
            "# {}\n\n{} environment steps per run unless an arm sets its own (the steps column), serial runner; final evaluation: the policy alone, mean action, {} fresh episodes per run. Machine: {}.\n\n",
            self.title,
            self.total_timesteps,
            self.arms.iter().find_map(|a| a.runs.first()).map_or(0, |r| r.eval.episodes),
            machines.into_iter().collect::<Vec<_>>().join("; ")
        );
        s += "| agent | runs | steps | final return per seed (± std over episodes) | mean [95% CI] | IQM [95% CI] | reach the time limit | collide, per seed | wall clock per run |\n|---|---|---|---|---|---|---|---|---|\n";
        for arm in &self.arms {
            if arm.runs.is_empty() {
                s += &format!("| {} | 0 | | not run yet | | | | | |\n", arm.label);
                continue;
            }
            let per_seed: Vec<String> = arm
                .runs
                .iter()
                .map(|r| format!("s{}: {:.2} ± {:.2}", r.seed, r.eval.mean_return, r.eval.std_return))
                .collect();
            let truncated = mean(&arm.runs.iter().map(|r| r.eval.truncated_fraction).collect::<Vec<_>>());
            let collide: Vec<String> =
                arm.runs.iter().map(|r| format!("{:.1}%", 100.0 * r.eval.collision_fraction)).collect();
            let wall = mean(&arm.runs.iter().map(|r| r.wall_s).collect::<Vec<_>>());
            let est = |e: &Estimate| format!("{:.2} [{:.2}, {:.2}]", e.value, e.low, e.high);
            s += &format!(
                "| {} | {} | {} | {} | {} | {} | {:.0}% | {} | {:.0} s |\n",
                arm.label,
                arm.runs.len(),
                steps_words(arm.runs[0].steps),
                per_seed.join("; "),
                est(&arm.mean),
                est(&arm.iqm),
                100.0 * truncated,
                collide.join(", "),
                wall
            );
        }
        if !self.comparisons.is_empty() {
            s += "\n";
        }
        for c in &self.comparisons {
            if c.pairs == 0 {
                s += &format!("- P({} beats {}): no pair of runs yet\n", c.a, c.b);
                continue;
            }
            let p = &c.probability;
            s += &format!(
                "- P({} beats {}) over {} pairs of runs: {:.2} [{:.2}, {:.2}]\n",
                c.a, c.b, c.pairs, p.value, p.low, p.high
            );
        }
        s + &self.progress_table()
    }

    /// Per run: the final evaluation beside the training return and the time to each threshold.
    fn progress_table(&self) -> String {
        let Some(thresholds) = self.arms.iter().find_map(|a| a.progress.first()).map(|p| &p.reached) else {
            return String::new();
        };
        let mut s = format!(
            "\nPer run: the policy alone at the end ({} episodes), the ε-mixed training return of the last {LAST_UPDATES} updates, and the first evaluation during training (`run.eval_episodes` each) at or above each threshold, in environment steps and wall clock (\"-\": never).\n\n| agent | seed | alone, final | training, last {LAST_UPDATES} |",
            self.arms.iter().find_map(|a| a.runs.first()).map_or(0, |r| r.eval.episodes)
        );
        for r in thresholds {
            s += &format!(" to {:.2} |", r.threshold);
        }
        s += &format!("\n|---|---|---|---|{}\n", "---|".repeat(thresholds.len()));
        for arm in &self.arms {
            for (run, progress) in arm.runs.iter().zip(&arm.progress) {
                s += &format!(
                    "| {} | {} | {:.2} | {:.2} |",
                    arm.name, run.seed, run.eval.mean_return, progress.final_training_return
                );
                for r in &progress.reached {
                    s += &match (r.steps, r.wall_s) {
                        (Some(steps), Some(wall)) => format!(" {:.2}M, {wall:.0} s |", steps / 1e6),
                        (Some(steps), None) => format!(" {:.2}M |", steps / 1e6),
                        _ => " - |".to_string(),
                    };
                }
                s += "\n";
            }
        }
        s
    }
}

/// A step count as the report writes it: 20.0M, 1.0k.
fn steps_words(steps: u64) -> String {
    match steps {
        s if s >= 1_000_000 => format!("{:.1}M", s as f64 / 1e6),
        s if s >= 1_000 => format!("{:.1}k", s as f64 / 1e3),
        s => s.to_string(),
    }
}

/// Grid points at which the seeds' curves are averaged.
const GRID: usize = 80;

/// The curve's value at `x` (linear interpolation); none outside the steps it covers.
fn at_grid(curve: &Curve, x: f64) -> Option<f64> {
    let (first, last) = (curve.first()?, curve.last()?);
    if x < first.0 || x > last.0 {
        return None;
    }
    let i = curve.partition_point(|p| p.0 < x);
    if i == 0 {
        return Some(first.1);
    }
    let (a, b) = (curve[i - 1], curve[i]);
    Some(a.1 + (b.1 - a.1) * (x - a.0) / (b.0 - a.0).max(1e-9))
}

/// Two panels, training return and the policy alone: each seed thin, the mean over seeds thick
/// with its 95% bootstrap band.
fn plot(experiment: &Experiment, report: &Report, path: &Path) -> anyhow::Result<()> {
    crate::fonts::register_font()?;
    let root = BitMapBackend::new(path, (1600, 640)).into_drawing_area();
    let draw = |e: DrawingAreaErrorKind<_>| anyhow::anyhow!("cannot draw {}: {e:?}", path.display());
    root.fill(&WHITE).map_err(draw)?;
    let root = root.titled(&report.title, ("sans-serif", 26)).map_err(draw)?;
    let panels = root.split_evenly((1, 2));
    let x_max = experiment.total_timesteps as f64;
    let mut rng = Pcg64::seed_from_u64(0xf19);
    let titles = [
        "training return (the executed, ε-mixed behaviour; 20-update average)",
        "the policy alone (mean action, no teacher)",
    ];
    for (panel, (area, title)) in panels.iter().zip(titles).enumerate() {
        let curves: Vec<Vec<Curve>> = report
            .arms
            .iter()
            .map(|a| match panel {
                0 => a.train_curves.iter().map(|c| crate::report::plot::moving_average(c, 20)).collect(),
                _ => a.alone_curves.clone(),
            })
            .collect();
        let ys = curves.iter().flatten().flatten().map(|p| p.1);
        let (y_min, y_max) = ys.fold((0.0f64, -1e9f64), |(lo, hi), y| (lo.min(y), hi.max(y)));
        let mut chart = ChartBuilder::on(area)
            .caption(title, ("sans-serif", 18))
            .margin(14)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..x_max, y_min.floor()..y_max.max(0.0).ceil())
            .map_err(draw)?;
        chart
            .configure_mesh()
            .x_desc("environment steps")
            .y_desc("mean episode return")
            .x_label_formatter(&|x| if x_max >= 1e6 { format!("{:.1}M", x / 1e6) } else { format!("{:.0}k", x / 1e3) })
            .draw()
            .map_err(draw)?;
        for (i, (arm, seeds)) in report.arms.iter().zip(&curves).enumerate() {
            let color = Palette99::pick(i).to_rgba();
            for seed in seeds {
                chart.draw_series(LineSeries::new(seed.iter().copied(), color.mix(0.3))).map_err(draw)?;
            }
            let mut band = Vec::new();
            for g in 0..=GRID {
                let x = x_max * g as f64 / GRID as f64;
                let values: Vec<f64> = seeds.iter().filter_map(|c| at_grid(c, x)).collect();
                if values.len() == seeds.len() && !values.is_empty() {
                    let e = bootstrap(
                        &mut rng,
                        &values,
                        |_, picks| mean(&picks.iter().map(|&j| values[j]).collect::<Vec<_>>()),
                        mean,
                    );
                    band.push((x, e));
                }
            }
            let upper = band.iter().map(|(x, e)| (*x, e.high));
            let lower = band.iter().rev().map(|(x, e)| (*x, e.low));
            chart
                .draw_series(std::iter::once(Polygon::new(upper.chain(lower).collect::<Vec<_>>(), color.mix(0.15))))
                .map_err(draw)?;
            chart
                .draw_series(LineSeries::new(band.iter().map(|(x, e)| (*x, e.value)), color.stroke_width(3)))
                .map_err(draw)?
                .label(format!("{} ({} seeds)", arm.label, seeds.len()))
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(3)));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(draw)?;
    }
    root.present().map_err(draw)?;
    Ok(())
}
