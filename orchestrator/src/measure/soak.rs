//! `quadtrack soak`: a multi-process training run under injected faults. While the run trains,
//! random actors and the learner are killed (SIGKILL) or stopped (SIGSTOP, resumed with SIGCONT
//! after a random pause, which the orchestrator may meanwhile take for a hang); every second the
//! soak records each process's resident memory and open file descriptors, the run's
//! shared-memory files and the learner's progress. At the end it stops the run and reports the
//! faults, the restarts, the steps lost, the throughput before each fault and how soon it came
//! back, whether memory and descriptors stayed flat, and whether the run left any file behind.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use link::ipc::{IpcMonitor, Scope, request_stop};
use link::wire::Role;
use nets::{Stage, TrainConfig};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};
use sim::TomlConfig;

use crate::run::launch::{LaunchOptions, LaunchReport};

/// Command-line arguments of `quadtrack soak`.
#[derive(Debug, Clone, clap::Args)]
pub struct SoakArgs {
    /// Minutes of fault injection after the warm-up (fractions allowed).
    #[arg(long, default_value_t = 5.0)]
    pub minutes: f64,
    /// Training config (TOML) of the teacher run under test; the built-in one when absent. The
    /// soak sets its budget (unlimited), restarts (unlimited), heartbeat timeout and checkpoint
    /// interval.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Actor processes.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub actors: u32,
    /// Mean seconds between faults; each interval is drawn uniformly from half to one and a half
    /// times this.
    #[arg(long, default_value_t = 15.0)]
    pub fault_interval_s: f64,
    /// Seconds of training before the first fault.
    #[arg(long, default_value_t = 30.0)]
    pub warmup_s: f64,
    /// Seed of the fault schedule.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The run's directory: its checkpoint and curve, and the soak's report
    /// (`soak-report.json`, `soak-report.md`) and samples (`soak-samples.csv`).
    #[arg(long, default_value = "runs/soak")]
    pub out: PathBuf,
    /// Run nothing: make the report of the soak in `--out` again from its files.
    #[arg(long)]
    pub report_only: bool,
}

/// The runtime settings the soak trains with: a heartbeat timeout short enough that a long
/// stop is caught as a hang, and a checkpoint every few seconds.
const HEARTBEAT_TIMEOUT_S: f64 = 5.0;
const CHECKPOINT_INTERVAL_S: f64 = 10.0;
/// Stops last from one second to twice the heartbeat timeout: about half are resumed in time,
/// the others are caught as hung, killed and restarted.
const STOP_S: (f64, f64) = (1.0, 2.0 * HEARTBEAT_TIMEOUT_S);
/// How the throughput before a fault is measured, and what counts as back.
const BEFORE_WINDOW_S: f64 = 10.0;
const RECOVERY_WINDOW_S: f64 = 2.0;
const RECOVERED_SHARE: f64 = 0.8;
/// A fault is recovered from when the throughput is back within this long (the goal).
pub const RECOVERY_GOAL_S: f64 = 10.0;
/// A process's own warm-up, before its memory is taken as the reference, and how long it must
/// live beyond it to be judged; and the growth allowed.
const PROCESS_WARMUP_S: f64 = 20.0;
const JUDGED_AFTER_S: f64 = 30.0;
const RSS_GROWTH_ALLOWED: f64 = 0.10;

/// Which process a fault hits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Target {
    /// The learner.
    Learner,
    /// Actor `id`.
    Actor(u32),
}

/// What a fault does.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    /// SIGKILL.
    Kill,
    /// SIGSTOP, then SIGCONT after this many seconds (if the process is still there).
    Stop {
        /// The pause.
        seconds: f64,
    },
}

/// One injected fault and what followed.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Fault {
    /// Seconds since the run started.
    pub at_s: f64,
    /// The process hit.
    pub target: Target,
    /// Its pid.
    pub pid: u32,
    /// What was done to it.
    pub kind: FaultKind,
    /// Learner steps per second over the [`BEFORE_WINDOW_S`] before the fault.
    pub steps_per_s_before: f64,
    /// Seconds from the fault to the end of the first [`RECOVERY_WINDOW_S`] window after it at
    /// [`RECOVERED_SHARE`] of that rate or more; None if that never came.
    pub recovered_after_s: Option<f64>,
    /// The rate in that window.
    pub steps_per_s_after: Option<f64>,
}

/// The memory and descriptors of one process over the soak.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ProcessUse {
    /// Which process: orchestrator, learner, actor N.
    pub label: String,
    /// Its pid.
    pub pid: u32,
    /// Seconds it was sampled over.
    pub lived_s: f64,
    /// Mean resident memory over the first half of its life after its warm-up, MB (None if it
    /// did not live past the warm-up).
    pub rss_early_mb: Option<f64>,
    /// Mean resident memory over the second half, MB.
    pub rss_late_mb: Option<f64>,
    /// Largest resident memory after its warm-up, MB.
    pub rss_max_mb: Option<f64>,
    /// Median of its open file descriptors over the first half after its warm-up (a peer's
    /// restart opens a few for a second).
    pub fds_early: Option<u64>,
    /// Median over the second half.
    pub fds_late: Option<u64>,
    /// Most open file descriptors after its warm-up.
    pub fds_max: Option<u64>,
    /// Whether it lived long enough past its warm-up to be judged.
    pub judged: bool,
    /// Its late resident memory stayed within [`RSS_GROWTH_ALLOWED`] of the early one, and its
    /// late descriptors not above the early ones (true when not judged).
    pub flat: bool,
}

/// What `quadtrack soak` found: `soak-report.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SoakReport {
    /// The machine it ran on.
    pub machine: String,
    /// Seconds of fault injection, and of the whole run.
    pub fault_s: f64,
    /// Seconds the run lasted, warm-up included.
    pub run_s: f64,
    /// The schedule's seed.
    pub seed: u64,
    /// Every fault, in order.
    pub faults: Vec<Fault>,
    /// Faults by kind: kills, and stops.
    pub kills: usize,
    /// Stops (some caught as hangs).
    pub stops: usize,
    /// Faults the throughput came back from within [`RECOVERY_GOAL_S`].
    pub recovered_within_goal: usize,
    /// Slowest recovery, seconds.
    pub slowest_recovery_s: Option<f64>,
    /// Actor restarts, learner restarts and processes caught as hung, from the run's summary.
    pub actor_restarts: u32,
    /// Learner restarts.
    pub learner_restarts: u32,
    /// Processes killed as hung.
    pub hung: u32,
    /// Environment steps lost with dead learners (trained past their last checkpoint).
    pub steps_lost: u64,
    /// Steps lost per learner fault that led to a restart.
    pub steps_lost_per_learner_restart: Option<f64>,
    /// Chunks lost with dead learners, and collected under their policies and dropped.
    pub chunks_lost: u64,
    /// Chunks dropped as orphaned by restarted learners.
    pub chunks_orphaned: u64,
    /// Chunks the learners took into batches (a dead learner's last, unfinished batch included).
    #[serde(default)]
    pub chunks_trained: u64,
    /// Chunks dropped as stale (collected more than `runtime.max_policy_lag` updates before
    /// they were taken).
    #[serde(default)]
    pub chunks_stale: u64,
    /// Environment steps the learner had counted at the end.
    pub final_global_step: u64,
    /// Every process's memory and descriptors (judged anew from the samples by `--report-only`).
    #[serde(skip_deserializing, default)]
    pub processes: Vec<ProcessUse>,
    /// Whether every judged process stayed flat.
    pub memory_flat: bool,
    /// Most shared-memory and iceoryx2 files the run held at once, after the warm-up, and at the
    /// warm-up's end.
    pub shm_files_at_warmup: usize,
    /// The most after it.
    pub shm_files_max: usize,
    /// Files of the run left after it ended (0 when every process, the killed ones included,
    /// was cleaned up after).
    pub shm_files_after: usize,
}

/// One sample of one process.
#[derive(Debug, Clone, Copy)]
struct Sample {
    at_s: f64,
    rss_kb: u64,
    fds: u64,
}

/// Resident memory (kB) and open descriptors of `pid`, if it is alive.
fn sample_process(pid: u32) -> Option<(u64, u64)> {
    crate::watch::procfs::sample(pid)
        .filter(|s| s.state != crate::watch::procfs::ProcState::Zombie)
        .map(|s| (s.rss_kb, s.fds))
}

/// Learner steps per second over (from, to], counting only progress within one learner
/// generation (a restarted learner starts again from its checkpoint's step).
fn rate(progress: &[(f64, u64, u64)], from: f64, to: f64) -> f64 {
    // The samples are in time order: only the window's pairs are looked at.
    let first = progress.partition_point(|p| p.0 <= from).saturating_sub(1);
    let last = progress.partition_point(|p| p.0 <= to);
    let steps: u64 = progress[first..last.max(first)]
        .windows(2)
        .filter(|w| w[1].0 > from && w[0].2 == w[1].2)
        .map(|w| w[1].1.saturating_sub(w[0].1))
        .sum();
    steps as f64 / (to - from).max(1e-9)
}

/// When the throughput came back after a fault at `at`: the end of the first window after it
/// at the recovered share of `before`, and the rate there.
fn recovery(progress: &[(f64, u64, u64)], at: f64, before: f64, until: f64) -> Option<(f64, f64)> {
    let mut end = at + RECOVERY_WINDOW_S;
    while end <= until {
        let r = rate(progress, end - RECOVERY_WINDOW_S, end);
        if r >= RECOVERED_SHARE * before {
            return Some((end - at, r));
        }
        end += 0.5;
    }
    None
}

fn process_use(label: &str, pid: u32, samples: &[Sample]) -> ProcessUse {
    let first = samples.first().map_or(0.0, |s| s.at_s);
    let lived_s = samples.last().map_or(0.0, |s| s.at_s) - first;
    let after: Vec<Sample> = samples.iter().filter(|s| s.at_s - first >= PROCESS_WARMUP_S).copied().collect();
    let (early, late) = after.split_at(after.len() / 2);
    let mb = |kb: f64| kb / 1024.0;
    let mean_rss = |part: &[Sample]| {
        (!part.is_empty()).then(|| mb(part.iter().map(|s| s.rss_kb as f64).sum::<f64>() / part.len() as f64))
    };
    let median_fds = |part: &[Sample]| {
        let mut fds: Vec<u64> = part.iter().map(|s| s.fds).collect();
        fds.sort_unstable();
        fds.get(fds.len() / 2).copied()
    };
    let (rss_early_mb, rss_late_mb) = (mean_rss(early), mean_rss(late));
    let (fds_early, fds_late) = (median_fds(early), median_fds(late));
    let judged = lived_s >= PROCESS_WARMUP_S + JUDGED_AFTER_S;
    let flat = !judged
        || matches!((rss_early_mb, rss_late_mb, fds_early, fds_late),
            (Some(re), Some(rl), Some(fe), Some(fl)) if rl <= re * (1.0 + RSS_GROWTH_ALLOWED) && fl <= fe);
    ProcessUse {
        label: label.to_string(),
        pid,
        lived_s,
        rss_early_mb,
        rss_late_mb,
        rss_max_mb: after.iter().map(|s| s.rss_kb).max().map(|kb| mb(kb as f64)),
        fds_early,
        fds_late,
        fds_max: after.iter().map(|s| s.fds).max(),
        judged,
        flat,
    }
}

/// The config the soak trains with.
fn soak_config(args: &SoakArgs) -> anyhow::Result<TrainConfig> {
    let mut config = match &args.config {
        Some(path) => TrainConfig::read(path)?,
        None => TrainConfig::default(),
    };
    config.ppo.total_timesteps = u64::MAX / 2;
    config.runtime.actor_restarts = u32::MAX;
    config.runtime.learner_restarts = u32::MAX;
    config.runtime.heartbeat_timeout_s = HEARTBEAT_TIMEOUT_S;
    config.run.checkpoint_interval_s = CHECKPOINT_INTERVAL_S;
    config.run.eval_every = 0;
    config.validate()?;
    Ok(config)
}

/// Runs `quadtrack soak`: prints the report and writes it into `--out`.
pub fn run(args: SoakArgs) -> anyhow::Result<SoakReport> {
    if args.report_only {
        return report_again(&args.out);
    }
    anyhow::ensure!(args.minutes.is_finite() && args.minutes > 0.0, "--minutes must be a positive number");
    anyhow::ensure!(
        args.fault_interval_s.is_finite() && args.fault_interval_s >= 1.0,
        "--fault-interval-s must be at least 1"
    );
    anyhow::ensure!(args.warmup_s.is_finite() && args.warmup_s >= 0.0, "--warmup-s must be a number of seconds");
    let config = soak_config(&args)?;
    let run = format!("soak{}", std::process::id());
    let _ = std::fs::remove_dir_all(&args.out);
    let options = LaunchOptions {
        run: run.clone(),
        exe: std::env::current_exe().context("cannot find this executable to start the processes")?,
        out: args.out.clone(),
        actors: args.actors as usize,
        resume: false,
        report_every: Duration::from_secs(5),
        display: crate::watch::console::Display::Lines(config.run.log_every),
        live: None,
        listen: None,
        remote_actors: 0,
        collect_only: false,
        stage: Stage::Teacher,
        teacher: None,
    };
    let machine = crate::machine::Machine::current().to_string();
    eprintln!(
        "[soak] {} min of faults (one every {:.0} s on average) after {:.0} s of warm-up, {} actors; machine: {machine}",
        args.minutes, args.fault_interval_s, args.warmup_s, args.actors
    );
    let (launched, observed) = std::thread::scope(|s| {
        let training = s.spawn(|| crate::run::launch::launch(&config, &options));
        let observed = observe(&args, &run);
        // Whatever happened to the observer, the run is stopped and joined.
        request_stop();
        (training.join(), observed)
    });
    let launch_report = launched.map_err(|_| anyhow::anyhow!("the run's supervisor panicked"))??;
    let observed = observed?;
    let scope = Scope::new(&run)?;
    let shm_files_after = scope.leftovers().len() + usize::from(scope.root().exists());
    let report = summarise(&args, machine, observed, &launch_report, shm_files_after);
    write_report(&args.out, report)
}

/// Writes the report as JSON and Markdown into `out` and prints the Markdown.
fn write_report(out: &Path, report: SoakReport) -> anyhow::Result<SoakReport> {
    crate::files::write_json(&out.join("soak-report.json"), &report)?;
    let table = markdown(&report);
    std::fs::write(out.join("soak-report.md"), &table).with_context(|| format!("cannot write in {}", out.display()))?;
    print!("{table}");
    Ok(report)
}

/// Makes the report of a soak already run in `out` again, judging its processes' memory and
/// descriptors from `soak-samples.csv` anew.
fn report_again(out: &Path) -> anyhow::Result<SoakReport> {
    let path = out.join("soak-report.json");
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut report: SoakReport =
        serde_json::from_str(&text).with_context(|| format!("{} is not a soak report", path.display()))?;
    let samples = read_samples(&out.join("soak-samples.csv"))?;
    report.processes = judge(&samples);
    // The chunk counts, from the run's own summary.
    let summary = out.join("runtime-summary.json");
    let text = std::fs::read_to_string(&summary).with_context(|| format!("cannot read {}", summary.display()))?;
    let launch: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not a run summary", summary.display()))?;
    let learners = launch["dead_learners"].as_array().into_iter().flatten().chain(std::iter::once(&launch["learner"]));
    let (mut trained, mut stale) = (0, 0);
    for learner in learners {
        trained += learner["chunks_received"].as_u64().unwrap_or(0);
        stale += learner["chunks_stale"].as_u64().unwrap_or(0);
    }
    (report.chunks_trained, report.chunks_stale) = (trained, stale);
    report.memory_flat = report.processes.iter().all(|p| p.flat);
    write_report(out, report)
}

fn read_samples(path: &Path) -> anyhow::Result<HashMap<(String, u32), Vec<Sample>>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut samples: HashMap<(String, u32), Vec<Sample>> = HashMap::new();
    for (number, line) in text.lines().enumerate().skip(1) {
        let bad = || anyhow::anyhow!("{} line {}: not t_s,process,pid,rss_kb,fds", path.display(), number + 1);
        let fields: Vec<&str> = line.split(',').collect();
        let [t, label, pid, rss, fds] = fields[..] else { return Err(bad()) };
        let sample = Sample {
            at_s: t.parse().map_err(|_| bad())?,
            rss_kb: rss.parse().map_err(|_| bad())?,
            fds: fds.parse().map_err(|_| bad())?,
        };
        samples.entry((label.to_string(), pid.parse().map_err(|_| bad())?)).or_default().push(sample);
    }
    Ok(samples)
}

/// Every sampled process's memory and descriptors, judged, in order of label and pid.
fn judge(samples: &HashMap<(String, u32), Vec<Sample>>) -> Vec<ProcessUse> {
    let mut processes: Vec<ProcessUse> =
        samples.iter().map(|((label, pid), samples)| process_use(label, *pid, samples)).collect();
    processes.sort_by(|a, b| (a.label.as_str(), a.pid).cmp(&(b.label.as_str(), b.pid)));
    processes
}

/// What the observer saw.
struct Observed {
    faults: Vec<(f64, Target, u32, FaultKind)>,
    /// (seconds, learner's global step, its generation).
    progress: Vec<(f64, u64, u64)>,
    samples: HashMap<(String, u32), Vec<Sample>>,
    shm: Vec<(f64, usize)>,
    end_s: f64,
    fault_end_s: f64,
}

/// Watches the run, injects the faults and samples every process until the soak's time is up.
fn observe(args: &SoakArgs, run: &str) -> anyhow::Result<Observed> {
    let start = Instant::now();
    let now = || start.elapsed().as_secs_f64();
    let summaries = args.out.join("summaries");
    while !summaries.exists() {
        anyhow::ensure!(now() < 60.0, "the run did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
    let scope = Scope::new(run)?;
    let mut monitor = IpcMonitor::connect(&scope)?;
    let mut rng = Pcg64::seed_from_u64(args.seed);
    let mut next_fault = args.warmup_s + rng.random_range(0.5..1.5) * args.fault_interval_s;
    let fault_end_s = args.warmup_s + 60.0 * args.minutes;
    // The last faults' recovery is watched for as long as the goal, then the run stops.
    let end_s = fault_end_s + RECOVERY_GOAL_S + RECOVERY_WINDOW_S;
    let mut observed = Observed {
        faults: Vec::new(),
        progress: Vec::new(),
        samples: HashMap::new(),
        shm: Vec::new(),
        end_s,
        fault_end_s,
    };
    let mut pids: HashMap<(u32, u32), u32> = HashMap::new();
    let mut resume_at: Vec<(f64, u32)> = Vec::new();
    let mut next_sample = 0.0;
    while now() < end_s {
        std::thread::sleep(Duration::from_millis(100));
        let t = now();
        let poll = monitor.poll()?;
        for beat in &poll.heartbeats {
            pids.insert((beat.role, beat.id), beat.pid);
        }
        for m in &poll.learner_metrics {
            observed.progress.push((t, m.global_step, m.generation));
        }
        resume_at.retain(|&(at, pid)| {
            if t < at {
                return true;
            }
            // It may have been killed as hung meanwhile.
            let _ = kill(Pid::from_raw(pid as i32), Signal::SIGCONT);
            false
        });
        if t >= next_sample {
            next_sample = t + 1.0;
            let mut alive = vec![("orchestrator".to_string(), std::process::id())];
            for (&(role, id), &pid) in &pids {
                let label = if role == Role::Learner as u32 { "learner".to_string() } else { format!("actor {id}") };
                alive.push((label, pid));
            }
            for (label, pid) in alive {
                if let Some((rss_kb, fds)) = sample_process(pid) {
                    observed.samples.entry((label, pid)).or_default().push(Sample { at_s: t, rss_kb, fds });
                }
            }
            observed.shm.push((t, scope.leftovers().len()));
        }
        if t >= next_fault && t < fault_end_s {
            let pick = rng.random_range(0..=args.actors);
            let target = if pick == args.actors { Target::Learner } else { Target::Actor(pick) };
            let key = match target {
                Target::Learner => (Role::Learner as u32, 0),
                Target::Actor(id) => (Role::Actor as u32, id),
            };
            let kind = if rng.random_bool(0.5) {
                FaultKind::Kill
            } else {
                FaultKind::Stop { seconds: rng.random_range(STOP_S.0..STOP_S.1) }
            };
            // A process that is not there (being restarted) is skipped; the next tick retries.
            if let Some(&pid) = pids.get(&key)
                && sample_process(pid).is_some()
            {
                let signal = if kind == FaultKind::Kill { Signal::SIGKILL } else { Signal::SIGSTOP };
                if kill(Pid::from_raw(pid as i32), signal).is_ok() {
                    eprintln!("[soak] {t:.1} s: {kind:?} of {target:?} (pid {pid})");
                    if let FaultKind::Stop { seconds } = kind {
                        resume_at.push((t + seconds, pid));
                    }
                    observed.faults.push((t, target, pid, kind));
                    next_fault = t + rng.random_range(0.5..1.5) * args.fault_interval_s;
                }
            }
        }
    }
    for (_, pid) in resume_at {
        let _ = kill(Pid::from_raw(pid as i32), Signal::SIGCONT);
    }
    write_samples(&args.out.join("soak-samples.csv"), &observed)?;
    Ok(observed)
}

fn write_samples(path: &Path, observed: &Observed) -> anyhow::Result<()> {
    let mut csv = String::from("t_s,process,pid,rss_kb,fds\n");
    let mut rows: Vec<(f64, &str, u32, u64, u64)> = observed
        .samples
        .iter()
        .flat_map(|((label, pid), samples)| {
            samples.iter().map(move |s| (s.at_s, label.as_str(), *pid, s.rss_kb, s.fds))
        })
        .collect();
    rows.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (t, label, pid, rss, fds) in rows {
        csv += &format!("{t:.1},{label},{pid},{rss},{fds}\n");
    }
    std::fs::write(path, csv).with_context(|| format!("cannot write {}", path.display()))
}

fn summarise(
    args: &SoakArgs,
    machine: String,
    observed: Observed,
    launch: &LaunchReport,
    shm_files_after: usize,
) -> SoakReport {
    let progress = &observed.progress;
    let faults: Vec<Fault> = observed
        .faults
        .iter()
        .map(|&(at_s, target, pid, kind)| {
            let before = rate(progress, at_s - BEFORE_WINDOW_S, at_s);
            let back = recovery(progress, at_s, before, observed.end_s);
            Fault {
                at_s,
                target,
                pid,
                kind,
                steps_per_s_before: before,
                recovered_after_s: back.map(|b| b.0),
                steps_per_s_after: back.map(|b| b.1),
            }
        })
        .collect();
    let processes = judge(&observed.samples);
    let after_warmup: Vec<usize> = observed.shm.iter().filter(|s| s.0 >= args.warmup_s).map(|s| s.1).collect();
    let learners: Vec<_> = launch.dead_learners.iter().chain(&launch.learner).collect();
    let recovered = faults.iter().filter(|f| f.recovered_after_s.is_some_and(|s| s <= RECOVERY_GOAL_S)).count();
    SoakReport {
        machine,
        fault_s: observed.fault_end_s - args.warmup_s,
        run_s: launch.wall_s,
        seed: args.seed,
        kills: faults.iter().filter(|f| f.kind == FaultKind::Kill).count(),
        stops: faults.iter().filter(|f| f.kind != FaultKind::Kill).count(),
        recovered_within_goal: recovered,
        slowest_recovery_s: faults.iter().filter_map(|f| f.recovered_after_s).reduce(f64::max),
        faults,
        actor_restarts: launch.restarts,
        learner_restarts: launch.learner_restarts,
        hung: launch.hung,
        steps_lost: launch.steps_lost_in_restarts,
        steps_lost_per_learner_restart: (launch.learner_restarts > 0)
            .then(|| launch.steps_lost_in_restarts as f64 / f64::from(launch.learner_restarts)),
        chunks_lost: launch.chunks_lost_in_restarts,
        chunks_orphaned: learners.iter().map(|m| m.chunks_orphaned).sum(),
        chunks_trained: learners.iter().map(|m| m.chunks_received).sum(),
        chunks_stale: learners.iter().map(|m| m.chunks_stale).sum(),
        final_global_step: launch.learner.map_or(0, |m| m.global_step),
        memory_flat: processes.iter().all(|p| p.flat),
        processes,
        shm_files_at_warmup: after_warmup.first().copied().unwrap_or(0),
        shm_files_max: after_warmup.iter().copied().max().unwrap_or(0),
        shm_files_after,
    }
}

/// The report as a Markdown table, as docs/runtime.md shows it.
pub fn markdown(r: &SoakReport) -> String {
    let opt = |x: Option<f64>, unit: &str| x.map_or("n/a".to_string(), |v| format!("{v:.1}{unit}"));
    let mut s = format!(
        "Soak: {:.0} s of faults in a {:.0} s run, seed {} ({})\n\n| figure | value |\n|---|---|\n",
        r.fault_s, r.run_s, r.seed, r.machine
    );
    let rows = [
        ("faults injected (SIGKILL / SIGSTOP)", format!("{} ({} / {})", r.faults.len(), r.kills, r.stops)),
        (
            "actor restarts / learner restarts / caught as hung",
            format!("{} / {} / {}", r.actor_restarts, r.learner_restarts, r.hung),
        ),
        (
            "faults recovered from within 10 s",
            format!("{} of {}, slowest {}", r.recovered_within_goal, r.faults.len(), opt(r.slowest_recovery_s, " s")),
        ),
        (
            "steps lost (per learner restart)",
            format!("{} ({})", r.steps_lost, opt(r.steps_lost_per_learner_restart, "")),
        ),
        (
            "chunks into batches / stale / lost / orphaned",
            format!("{} / {} / {} / {}", r.chunks_trained, r.chunks_stale, r.chunks_lost, r.chunks_orphaned),
        ),
        ("env steps trained at the end", r.final_global_step.to_string()),
        (
            "memory and descriptors flat (judged processes)",
            format!("{} ({} judged)", r.memory_flat, r.processes.iter().filter(|p| p.judged).count()),
        ),
        (
            "run files after warm-up / most / after the run",
            format!("{} / {} / {}", r.shm_files_at_warmup, r.shm_files_max, r.shm_files_after),
        ),
    ];
    for (name, value) in rows {
        s += &format!("| {name} | {value} |\n");
    }
    s += "\n| processes (judged: lived 50 s or more) | judged | worst RSS late / early | RSS early -> late, MB (that process) | descriptors early -> late, most | all flat |\n|---|---|---|---|---|---|\n";
    for role in ["orchestrator", "learner", "actor"] {
        let judged: Vec<&ProcessUse> = r.processes.iter().filter(|p| p.judged && p.label.starts_with(role)).collect();
        let ratio = |p: &ProcessUse| p.rss_late_mb.zip(p.rss_early_mb).map_or(0.0, |(l, e)| l / e);
        let Some(worst) = judged.iter().copied().max_by(|a, b| ratio(a).total_cmp(&ratio(b))) else { continue };
        let fds = |f: Option<u64>| f.map_or("n/a".into(), |f| f.to_string());
        s += &format!(
            "| {role} | {} | {:.3} | {} -> {} | {} -> {}, {} | {} |\n",
            judged.len(),
            ratio(worst),
            opt(worst.rss_early_mb, ""),
            opt(worst.rss_late_mb, ""),
            fds(judged.iter().filter_map(|p| p.fds_early).max()),
            fds(judged.iter().filter_map(|p| p.fds_late).max()),
            fds(judged.iter().filter_map(|p| p.fds_max).max()),
            judged.iter().all(|p| p.flat)
        );
    }
    s
}
