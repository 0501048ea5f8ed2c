//! The multi-process run: one learner and N actor processes in a fresh iceoryx2 scope, their
//! logs forwarded, their throughput printed, dead actors restarted, hung ones killed, and the
//! scope's shared memory removed at the end, whatever happened.

use std::collections::{HashMap, VecDeque};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use link::ipc::{IpcMonitor, Scope, stop_requested};
use link::wire::{ActorMetrics, LearnerMetrics, MAX_ACTORS, Role};
use nets::{Stage, TrainConfig};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use serde::Serialize;

/// What a multi-process run needs besides its config.
#[derive(Debug, Clone)]
pub struct LaunchOptions {
    /// The run's name: its iceoryx2 scope.
    pub run: String,
    /// The executable to start as `EXE learner ...` and `EXE actor ...` (normally this one).
    pub exe: PathBuf,
    /// The run directory: config, checkpoints, curve, summaries.
    pub out: PathBuf,
    /// Actor processes.
    pub actors: usize,
    /// Continue from the checkpoint in `out`.
    pub resume: bool,
    /// How often to print throughput.
    pub report_every: Duration,
    /// Print no throughput lines (for benchmarks, which print their own table).
    pub quiet: bool,
    /// The learner discards the batches instead of training (`bench scaling`).
    pub collect_only: bool,
    /// Which policy the run trains.
    pub stage: Stage,
    /// The student's teacher checkpoint: its reward scale (the learner) and, for the variant
    /// PPO, the policy the actors mix in.
    pub teacher: Option<PathBuf>,
}

/// Throughput figures of one report interval.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Throughput {
    /// Seconds since the start.
    pub wall_s: f64,
    /// Environment steps per second of each actor, by actor id.
    pub actor_steps_per_s: Vec<f64>,
    /// Their sum.
    pub total_steps_per_s: f64,
    /// Samples trained per second by the learner.
    pub learner_samples_per_s: f64,
    /// Updates per second.
    pub updates_per_s: f64,
    /// Policy lag of the chunks accepted in the interval: min, mean, max.
    pub lag: Option<(u64, f64, u64)>,
    /// Rollout payload received by the learner, MB/s.
    pub ipc_mb_per_s: f64,
    /// Share of the interval the learner waited for chunks.
    pub learner_wait_fraction: f64,
}

/// What a finished run did: written to `out/runtime-summary.json`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LaunchReport {
    /// The run's name.
    pub run: String,
    /// Actor processes asked for.
    pub actors: usize,
    /// Wall-clock seconds from launch to the end of the learner.
    pub wall_s: f64,
    /// The final counters of the learner process that ended the run.
    pub learner: Option<LearnerMetrics>,
    /// Learner restarts (`runtime.learner_restarts`).
    pub learner_restarts: u32,
    /// The last counters heard from each learner process that died and was restarted, in order.
    pub dead_learners: Vec<LearnerMetrics>,
    /// Environment steps a dead learner had counted beyond the checkpoint its successor started
    /// from (trained on, or in its unfinished batch), summed over restarts: training lost.
    pub steps_lost_in_restarts: u64,
    /// Chunks the actors sent that no learner process counted (in a dead learner's queue, or
    /// sent while there was none), beside the new learners' `chunks_orphaned` (collected under a
    /// dead learner's policy, dropped). 0 in a run without learner restarts. From the last
    /// counters each process reported (every half second), so within a few chunks per fault.
    pub chunks_lost_in_restarts: u64,
    /// Each actor process's final counters (restarted actors appear once per process; one that
    /// was killed, with the last counters it reported).
    pub actor_processes: Vec<ActorMetrics>,
    /// Actor restarts.
    pub restarts: u32,
    /// Processes killed because they sent no heartbeat for `runtime.heartbeat_timeout_s`.
    pub hung: u32,
    /// Files of the scope that were still there after every process ended, before cleaning
    /// (none when every process cleaned up after itself). iceoryx2's node counter segment
    /// (`*.global_mgmt`), which it keeps on purpose for the life of a domain, is not listed.
    pub leftovers_before_clean: Vec<String>,
    /// Files of the scope after cleaning (0 unless the cleanup failed).
    pub leftovers_after_clean: usize,
    /// Environment steps per second over the whole run, all actors together.
    pub mean_steps_per_s: f64,
    /// The last throughput report.
    pub last_throughput: Throughput,
    /// Share of its run the learner spent waiting for chunks to arrive.
    pub learner_wait_fraction: f64,
}

/// One child process being watched.
struct Proc {
    label: String,
    id: u32,
    child: Child,
    /// Its last log lines, for the report on a hung process.
    tail: Tail,
    summary: PathBuf,
    started: Instant,
    restarts: u32,
    /// Killed for sending no heartbeat (reported once).
    hung: bool,
}

/// The last [`TAIL_LINES`] lines a child printed.
type Tail = Arc<Mutex<VecDeque<String>>>;
const TAIL_LINES: usize = 5;

fn forward(label: String, stream: impl std::io::Read + Send + 'static, tail: Tail) {
    std::thread::spawn(move || {
        for line in BufReader::new(stream).lines().map_while(Result::ok) {
            eprintln!("[{label}] {line}");
            let mut tail = tail.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
            if tail.len() == TAIL_LINES {
                tail.pop_front();
            }
            tail.push_back(line);
        }
    });
}

fn spawn(exe: &Path, args: &[String], label: &str) -> anyhow::Result<(Child, Tail)> {
    let mut child = Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("cannot start {label} ({})", exe.display()))?;
    let tail = Tail::default();
    forward(label.into(), child.stdout.take().expect("piped"), tail.clone());
    forward(label.into(), child.stderr.take().expect("piped"), tail.clone());
    Ok((child, tail))
}

/// What a process that sent no heartbeat is doing, from the kernel's view of it: its state and
/// where it waits (`/proc/PID/stat` and `wchan`), and its last log lines. Tells a hung process
/// (alive: running, sleeping, stopped) from one that is gone.
fn describe_silent(p: &Proc) -> String {
    let pid = p.child.id();
    let state = std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|stat| stat.rsplit_once(") ").and_then(|(_, rest)| rest.chars().next()))
        .map_or("gone", |state| match state {
            'R' => "running",
            'S' => "sleeping",
            'D' => "in uninterruptible sleep",
            'T' | 't' => "stopped",
            'Z' => "exited, not yet reaped",
            _ => "in another state",
        });
    let wchan = std::fs::read_to_string(format!("/proc/{pid}/wchan")).unwrap_or_default();
    let waits = if wchan.is_empty() || wchan == "0" { String::new() } else { format!(", waiting in {wchan}") };
    let tail = p.tail.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    let lines = if tail.is_empty() { "none".to_string() } else { tail.iter().cloned().collect::<Vec<_>>().join(" | ") };
    format!("{} (pid {pid}) is {state}{waits}; its last lines: {lines}", p.label)
}

fn signal(child: &Child, signal: Signal) {
    // The child may have exited already; then there is nothing to signal.
    let _ = kill(Pid::from_raw(child.id() as i32), signal);
}

/// Environments of actor `id` when `total` are split over `actors`.
pub fn envs_of(total: usize, actors: usize, id: usize) -> usize {
    total / actors + usize::from(id < total % actors)
}

fn actor_args(options: &LaunchOptions, config_path: &Path, id: usize, envs: usize, summary: &Path) -> Vec<String> {
    let mut args = vec![
        "actor".into(),
        "--run".into(),
        options.run.clone(),
        "--config".into(),
        config_path.display().to_string(),
        "--id".into(),
        id.to_string(),
        "--envs".into(),
        envs.to_string(),
        "--summary".into(),
        summary.display().to_string(),
        "--stage".into(),
        options.stage.to_string(),
    ];
    if let Some(dir) = &options.teacher {
        args.extend(["--teacher".to_string(), dir.display().to_string()]);
    }
    args
}

/// Runs the learner and the actors to the end of the training (or a stop request) and cleans up.
pub fn launch(config: &TrainConfig, options: &LaunchOptions) -> anyhow::Result<LaunchReport> {
    anyhow::ensure!(options.actors >= 1, "--actors must be at least 1");
    anyhow::ensure!(
        options.actors <= MAX_ACTORS,
        "--actors must be at most {MAX_ACTORS} (the rollout service's publisher limit)"
    );
    anyhow::ensure!(
        config.ppo.num_envs >= options.actors,
        "ppo.num_envs = {} cannot be split over {} actors",
        config.ppo.num_envs,
        options.actors
    );
    let scope = Scope::new(&options.run)?;
    anyhow::ensure!(
        scope.alive_nodes()? == 0,
        "run {:?} is already running on this machine (pick another --run)",
        options.run
    );
    // What a killed run of the same name left is not ours to keep.
    scope.clean()?;
    scope.prepare()?;
    std::fs::create_dir_all(&options.out).with_context(|| format!("cannot create {}", options.out.display()))?;
    let summaries = options.out.join("summaries");
    std::fs::create_dir_all(&summaries).with_context(|| format!("cannot create {}", summaries.display()))?;
    let config_path = options.out.join("runtime-config.toml");
    std::fs::write(&config_path, toml::to_string(config)?)
        .with_context(|| format!("cannot write {}", config_path.display()))?;

    let mut monitor = IpcMonitor::connect(&scope)?;
    scope.make_files_private()?;
    let start = Instant::now();
    let result = supervise(config, options, &config_path, &summaries, &mut monitor, start);
    drop(monitor);

    let leftovers_before_clean: Vec<String> = scope
        .leftovers()
        .iter()
        .map(|p| p.display().to_string())
        .filter(|name| !name.ends_with(".global_mgmt"))
        .collect();
    if !leftovers_before_clean.is_empty() {
        eprintln!(
            "[quadtrack] run {} left {} files behind; removing them: {}",
            options.run,
            leftovers_before_clean.len(),
            leftovers_before_clean.join(", ")
        );
    }
    scope.clean()?;
    let leftovers_after_clean = scope.leftovers().len() + usize::from(scope.root().exists());
    let mut report = result?;
    report.leftovers_before_clean = leftovers_before_clean;
    report.leftovers_after_clean = leftovers_after_clean;
    let path = options.out.join("runtime-summary.json");
    crate::files::write_json(&path, &report)?;
    Ok(report)
}

/// One throughput report as TensorBoard scalars at the learner's environment step.
fn write_throughput(
    events: &mut crate::tensorboard::EventWriter,
    t: &Throughput,
    learner: &LearnerMetrics,
) -> std::io::Result<()> {
    let step = learner.global_step;
    let mut scalars = vec![
        ("perf/env_steps_per_s_all_actors", t.total_steps_per_s),
        ("perf/learner_samples_per_s", t.learner_samples_per_s),
        ("perf/updates_per_s", t.updates_per_s),
        ("perf/ipc_mb_per_s", t.ipc_mb_per_s),
        ("perf/learner_wait_fraction", t.learner_wait_fraction),
        ("chunks/stale", learner.chunks_stale as f64),
        ("chunks/rejected", learner.chunks_rejected as f64),
        ("chunks/missing", learner.chunks_missing as f64),
    ];
    if let Some((min, avg, max)) = t.lag {
        scalars.extend([("perf/lag_min", min as f64), ("perf/lag_avg", avg), ("perf/lag_max", max as f64)]);
    }
    for (tag, value) in scalars {
        events.scalar(tag, step, value)?;
    }
    events.flush()
}

fn read_summary<T: serde::de::DeserializeOwned>(path: &Path) -> Option<T> {
    let text = std::fs::read_to_string(path).ok()?;
    serde_json::from_str(&text).ok()
}

#[derive(serde::Deserialize)]
struct ActorSummaryFile {
    metrics: ActorMetrics,
}

#[derive(serde::Deserialize)]
struct LearnerSummaryFile {
    metrics: LearnerMetrics,
}

/// Starts learner process `generation` (0 first, one more per restart), resuming from the
/// checkpoint in the run directory if `resume`.
fn spawn_learner(
    options: &LaunchOptions,
    config_path: &Path,
    summaries: &Path,
    generation: u32,
    resume: bool,
) -> anyhow::Result<Proc> {
    let summary =
        summaries.join(if generation == 0 { "learner.json".to_string() } else { format!("learner-{generation}.json") });
    let mut args = vec![
        "learner".to_string(),
        "--run".into(),
        options.run.clone(),
        "--config".into(),
        config_path.display().to_string(),
        "--out".into(),
        options.out.display().to_string(),
        "--summary".into(),
        summary.display().to_string(),
        "--stage".into(),
        options.stage.to_string(),
        "--generation".into(),
        generation.to_string(),
    ];
    if resume {
        args.push("--resume".into());
    }
    if let Some(dir) = &options.teacher {
        args.extend(["--teacher".to_string(), dir.display().to_string()]);
    }
    if options.collect_only {
        args.push("--collect-only".into());
    }
    let (child, tail) = spawn(&options.exe, &args, "learner")?;
    Ok(Proc {
        label: "learner".into(),
        id: 0,
        child,
        tail,
        summary,
        started: Instant::now(),
        restarts: generation,
        hung: false,
    })
}

/// Whether the run directory holds a checkpoint saved since `since` (by this launch's learner).
fn checkpoint_saved_since(out: &Path, since: std::time::SystemTime) -> bool {
    std::fs::metadata(out.join("state.json")).and_then(|m| m.modified()).is_ok_and(|saved| saved >= since)
}

fn supervise(
    config: &TrainConfig,
    options: &LaunchOptions,
    config_path: &Path,
    summaries: &Path,
    monitor: &mut IpcMonitor,
    start: Instant,
) -> anyhow::Result<LaunchReport> {
    let mut report = LaunchReport { run: options.run.clone(), actors: options.actors, ..LaunchReport::default() };
    let launched = std::time::SystemTime::now();
    let mut learner = Some(spawn_learner(options, config_path, summaries, 0, options.resume)?);
    let mut actors: Vec<Option<Proc>> = Vec::new();
    for id in 0..options.actors {
        let summary = summaries.join(format!("actor-{id}-0.json"));
        let envs = envs_of(config.ppo.num_envs, options.actors, id);
        let label = format!("actor {id}");
        let (child, tail) = spawn(&options.exe, &actor_args(options, config_path, id, envs, &summary), &label)?;
        actors.push(Some(Proc {
            label,
            id: id as u32,
            child,
            tail,
            summary,
            started: Instant::now(),
            restarts: 0,
            hung: false,
        }));
    }
    eprintln!(
        "[quadtrack] run {}: learner and {} actors ({} envs in all) started; Ctrl-C stops and saves",
        options.run, options.actors, config.ppo.num_envs
    );

    // The runtime's own scalars, beside the learner's in the same TensorBoard directory.
    let tb = options.out.join("tb");
    let mut events = if options.quiet {
        None
    } else {
        Some(
            crate::tensorboard::EventWriter::create(&tb)
                .with_context(|| format!("cannot write in {}", tb.display()))?,
        )
    };
    let timeout = Duration::from_secs_f64(config.runtime.heartbeat_timeout_s);
    let mut last_beat: HashMap<(u32, u32), Instant> = HashMap::new();
    let mut latest_actor: HashMap<u32, ActorMetrics> = HashMap::new();
    let mut latest_learner = LearnerMetrics::default();
    let mut previous = (Instant::now(), HashMap::<u32, u64>::new(), LearnerMetrics::default());
    let mut lag_window = (u64::MAX, 0u64, 0u64, 0u64);
    let mut stopping: Option<Instant> = None;
    let mut learner_status: Option<ExitStatus> = None;
    let (mut all_actors_lost, mut actors_done) = (false, false);

    loop {
        std::thread::sleep(Duration::from_millis(50));
        let poll = monitor.poll()?;
        for beat in &poll.heartbeats {
            last_beat.insert((beat.role, beat.id), Instant::now());
        }
        for m in poll.actor_metrics {
            latest_actor.insert(m.actor_id, m);
        }
        for m in poll.learner_metrics {
            if m.lag_count > 0 {
                lag_window.0 = lag_window.0.min(m.lag_min);
                lag_window.1 = lag_window.1.max(m.lag_max);
                lag_window.2 += m.lag_sum;
                lag_window.3 += m.lag_count;
            }
            latest_learner = m;
        }

        if stopping.is_none() && stop_requested() {
            eprintln!("[quadtrack] stopping: the learner saves its checkpoint, actors finish");
            stopping = Some(Instant::now());
            for p in learner.iter().chain(actors.iter().flatten()) {
                signal(&p.child, Signal::SIGTERM);
            }
        }

        // The learner's end is the run's end, unless it failed and may be restarted.
        if let Some(p) = learner.as_mut()
            && let Some(status) = p.child.try_wait()?
        {
            let summary = read_summary::<LearnerSummaryFile>(&p.summary).map(|s| s.metrics);
            if stopping.is_none() && !status.success() && p.restarts < config.runtime.learner_restarts {
                let generation = p.restarts + 1;
                // What it last said, if it said anything as this generation.
                let last = summary.unwrap_or(if latest_learner.generation == u64::from(p.restarts) {
                    latest_learner
                } else {
                    LearnerMetrics::default()
                });
                let resume = options.resume || checkpoint_saved_since(&options.out, launched);
                let from = if resume { learner::checkpoint::load_global_step(&options.out).unwrap_or(0) } else { 0 };
                eprintln!(
                    "[quadtrack] the learner exited ({status}) at step {}; restarting it ({generation}/{}) from {}",
                    last.global_step,
                    config.runtime.learner_restarts,
                    if resume {
                        format!("the checkpoint at step {from}")
                    } else {
                        "scratch (no checkpoint yet)".into()
                    }
                );
                report.steps_lost_in_restarts += last.global_step.saturating_sub(from);
                report.dead_learners.push(last);
                report.learner_restarts += 1;
                // Its iceoryx2 resources must go before a new learner takes its place.
                monitor.cleanup_dead_nodes();
                *p = spawn_learner(options, config_path, summaries, generation, resume)?;
                // The new process counts from zero: its rates are against that.
                (previous.2, latest_learner) = (LearnerMetrics::default(), LearnerMetrics::default());
            } else {
                learner_status = Some(status);
                report.learner = summary;
                learner = None;
                if stopping.is_none() {
                    stopping = Some(Instant::now());
                }
            }
        }

        // An actor waits (sending no heartbeat) while the learner's queue is full; a silent
        // learner explains a silent actor, and it is the learner that is killed.
        let learner_beat = learner
            .as_ref()
            .map(|p| last_beat.get(&(Role::Learner as u32, 0)).copied().unwrap_or(p.started).max(p.started));
        let learner_heard = learner_beat.is_some_and(|beat| beat.elapsed() < Duration::from_secs(5));
        for slot in actors.iter_mut() {
            let Some(p) = slot.as_mut() else { continue };
            let beat = last_beat.get(&(Role::Actor as u32, p.id)).copied().unwrap_or(p.started).max(p.started);
            if stopping.is_none() && learner_heard && beat.elapsed() > timeout && !p.hung {
                eprintln!(
                    "[quadtrack] {} sent no heartbeat for {:.0} s: {}; killing it",
                    p.label,
                    timeout.as_secs_f64(),
                    describe_silent(p)
                );
                p.hung = true;
                report.hung += 1;
                signal(&p.child, Signal::SIGKILL);
            }
            let Some(status) = p.child.try_wait()? else { continue };
            // A killed actor wrote no summary: its last report stands in (at most half a second old).
            match read_summary::<ActorSummaryFile>(&p.summary) {
                Some(s) => report.actor_processes.push(s.metrics),
                None => report.actor_processes.extend(latest_actor.remove(&p.id)),
            }
            let restart = stopping.is_none() && !status.success() && p.restarts < config.runtime.actor_restarts;
            if stopping.is_none() && !status.success() {
                eprintln!("[quadtrack] {} exited ({status})", p.label);
            }
            if restart {
                // Its iceoryx2 resources must go before a new process takes its place.
                monitor.cleanup_dead_nodes();
                let id = p.id as usize;
                let restarts = p.restarts + 1;
                let summary = summaries.join(format!("actor-{id}-{restarts}.json"));
                let envs = envs_of(config.ppo.num_envs, options.actors, id);
                eprintln!("[quadtrack] restarting {} ({restarts}/{})", p.label, config.runtime.actor_restarts);
                let (child, tail) =
                    spawn(&options.exe, &actor_args(options, config_path, id, envs, &summary), &p.label)?;
                report.restarts += 1;
                let label = p.label.clone();
                *slot = Some(Proc {
                    label,
                    id: p.id,
                    child,
                    tail,
                    summary,
                    started: Instant::now(),
                    restarts,
                    hung: false,
                });
            } else {
                // An actor ends well only when the learner has told it the run is over.
                actors_done |= status.success();
                *slot = None;
            }
        }
        if let Some(p) = learner.as_mut() {
            let beat = last_beat.get(&(Role::Learner as u32, 0)).copied().unwrap_or(p.started).max(p.started);
            if stopping.is_none() && beat.elapsed() > timeout && !p.hung {
                p.hung = true;
                eprintln!(
                    "[quadtrack] the learner sent no heartbeat for {:.0} s: {}; killing it",
                    timeout.as_secs_f64(),
                    describe_silent(p)
                );
                report.hung += 1;
                signal(&p.child, Signal::SIGKILL);
            }
        }

        if previous.0.elapsed() >= options.report_every && stopping.is_none() {
            report.last_throughput = throughput(&previous, &latest_actor, &latest_learner, lag_window, start);
            if !options.quiet {
                print_throughput(&report.last_throughput, &latest_learner);
            }
            if let Some(events) = events.as_mut() {
                write_throughput(events, &report.last_throughput, &latest_learner)
                    .with_context(|| format!("cannot write {}", events.path().display()))?;
            }
            previous =
                (Instant::now(), latest_actor.iter().map(|(&id, m)| (id, m.env_steps)).collect(), latest_learner);
            lag_window = (u64::MAX, 0, 0, 0);
        }

        if learner.is_none() && actors.iter().all(Option::is_none) {
            break;
        }
        // With no actor left the learner would wait for ever: stop it (it saves its checkpoint).
        if stopping.is_none()
            && !actors_done
            && actors.iter().all(Option::is_none)
            && let Some(p) = learner.as_ref()
        {
            eprintln!("[quadtrack] every actor is gone and none may be restarted; stopping the learner");
            all_actors_lost = true;
            stopping = Some(Instant::now());
            signal(&p.child, Signal::SIGTERM);
        }
        // Processes that do not stop in time are made to.
        if let Some(since) = stopping {
            let grace = Duration::from_secs(20);
            if since.elapsed() > grace {
                for p in learner.iter().chain(actors.iter().flatten()) {
                    eprintln!("[quadtrack] {} did not stop in {} s; killing it", p.label, grace.as_secs());
                    signal(&p.child, Signal::SIGKILL);
                }
            } else if learner.is_none() && since.elapsed() > Duration::from_secs(5) {
                for p in actors.iter().flatten() {
                    signal(&p.child, Signal::SIGTERM);
                }
            }
        }
    }
    report.wall_s = start.elapsed().as_secs_f64();
    report.learner_wait_fraction = report.learner.map_or(0.0, |m| m.wait_fraction());
    let steps: u64 = report.actor_processes.iter().map(|m| m.env_steps).sum();
    report.mean_steps_per_s = steps as f64 / report.wall_s.max(1e-9);
    if report.learner_restarts > 0 {
        let sent: u64 = report.actor_processes.iter().map(|m| m.chunks_sent).sum();
        let counted: u64 = report
            .dead_learners
            .iter()
            .chain(&report.learner)
            .map(|m| m.chunks_received + m.chunks_stale + m.chunks_rejected + m.chunks_unused + m.chunks_orphaned)
            .sum();
        report.chunks_lost_in_restarts = sent.saturating_sub(counted);
    }
    let status = learner_status.expect("the loop ends after the learner");
    if !status.success() {
        anyhow::bail!("the learner failed ({status}); its log is above");
    }
    if all_actors_lost {
        anyhow::bail!("every actor failed (their logs are above); the learner saved its checkpoint");
    }
    Ok(report)
}

fn throughput(
    previous: &(Instant, HashMap<u32, u64>, LearnerMetrics),
    actors: &HashMap<u32, ActorMetrics>,
    learner: &LearnerMetrics,
    lag: (u64, u64, u64, u64),
    start: Instant,
) -> Throughput {
    let dt = previous.0.elapsed().as_secs_f64().max(1e-9);
    let mut ids: Vec<u32> = actors.keys().copied().collect();
    ids.sort();
    let actor_steps_per_s: Vec<f64> = ids
        .iter()
        .map(|id| actors[id].env_steps.saturating_sub(previous.1.get(id).copied().unwrap_or(0)) as f64 / dt)
        .collect();
    let before = &previous.2;
    Throughput {
        wall_s: start.elapsed().as_secs_f64(),
        total_steps_per_s: actor_steps_per_s.iter().sum(),
        actor_steps_per_s,
        learner_samples_per_s: learner.samples_trained.saturating_sub(before.samples_trained) as f64 / dt,
        updates_per_s: learner.updates.saturating_sub(before.updates) as f64 / dt,
        lag: (lag.3 > 0).then(|| (lag.0, lag.2 as f64 / lag.3 as f64, lag.1)),
        ipc_mb_per_s: learner.bytes_received.saturating_sub(before.bytes_received) as f64 / dt / 1e6,
        learner_wait_fraction: ((learner.wait_s - before.wait_s) / (learner.run_s - before.run_s).max(1e-9))
            .clamp(0.0, 1.0),
    }
}

fn print_throughput(t: &Throughput, learner: &LearnerMetrics) {
    let per_actor: Vec<String> = t.actor_steps_per_s.iter().map(|s| format!("{:.0}", s)).collect();
    let lag = t.lag.map_or("n/a".into(), |(min, mean, max)| format!("{min}/{mean:.1}/{max}"));
    let ret = if learner.mean_return.is_nan() { "n/a".into() } else { format!("{:.2}", learner.mean_return) };
    eprintln!(
        "[quadtrack] {:6.0} s | env steps/s {:.0} (actors {}) | learner {:.0} samples/s, {:.2} updates/s, v{}, waits {:.0}% | lag min/avg/max {lag} | IPC {:.1} MB/s | return {ret} | stale {} rejected {} missing {}",
        t.wall_s,
        t.total_steps_per_s,
        per_actor.join(" + "),
        t.learner_samples_per_s,
        t.updates_per_s,
        learner.policy_version,
        100.0 * t.learner_wait_fraction,
        t.ipc_mb_per_s,
        learner.chunks_stale,
        learner.chunks_rejected,
        learner.chunks_missing
    );
}
