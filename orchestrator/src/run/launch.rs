//! The multi-process run: one learner and N actor processes in a fresh iceoryx2 scope, their
//! logs forwarded, their throughput printed, dead actors restarted, hung ones killed, and the
//! scope's shared memory removed at the end, whatever happened.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, ExitStatus};
use std::time::{Duration, Instant};

use anyhow::Context;
use link::ipc::{IpcMonitor, Scope, stop_requested};
use link::net::Router;
use link::wire::{ActorMetrics, LearnerMetrics, MAX_ACTORS, Role};
use nets::{Stage, TrainConfig};
use nix::sys::signal::Signal;
use serde::Serialize;

use crate::run::remote::RemoteHosts;
use crate::run::spawn::{Tail, signal, spawn};
use crate::watch::console::{Display, View};
use crate::watch::dashboard::{LiveStatus, ProcessRow, RunInfo};
use crate::watch::throughput::{ChunkCounts, Interval, ThroughputLog};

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
    /// How the run shows its progress: throughput lines, the terminal view, or nothing (for
    /// benchmarks, which print their own table; then no TensorBoard events either).
    pub display: Display,
    /// The learner discards the batches instead of training (`bench scaling`).
    pub collect_only: bool,
    /// Which policy the run trains.
    pub stage: Stage,
    /// The student's teacher checkpoint: its reward scale (the learner) and, for the variant
    /// PPO, the policy the actors mix in.
    pub teacher: Option<PathBuf>,
    /// Where the run's live status goes for a dashboard, if one is served.
    pub live: Option<crate::watch::dashboard::Live>,
    /// Open the run's router for actors on other hosts (`quadtrack actors --connect`).
    pub listen: Option<Router>,
    /// Remote actors the run's environments are split over beside the local ones (each remote
    /// actor gets one share; with 0 each gets a local actor's share, adding environments).
    pub remote_actors: usize,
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
    pub last_throughput: crate::watch::throughput::Throughput,
    /// Share of its run the learner spent waiting for chunks to arrive.
    pub learner_wait_fraction: f64,
    /// The remote hosts that joined (with --listen).
    pub remote_hosts: Vec<crate::run::remote::RemoteHostReport>,
    /// Messages from remote hosts that did not decode (dropped).
    pub remote_messages_malformed: u64,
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

/// What a process that sent no heartbeat is doing, from the kernel's view of it: its state and
/// where it waits (`/proc/PID/stat` and `wchan`), and its last log lines. Tells a hung process
/// (alive: running, sleeping, stopped) from one that is gone.
fn describe_silent(p: &Proc) -> String {
    let pid = p.child.id();
    let state = crate::watch::procfs::sample(pid).map_or("gone".to_string(), |s| s.state.to_string());
    let waits = crate::watch::procfs::wait_channel(pid).map_or(String::new(), |wchan| format!(", waiting in {wchan}"));
    let tail = p.tail.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    let lines = if tail.is_empty() { "none".to_string() } else { tail.iter().cloned().collect::<Vec<_>>().join(" | ") };
    format!("{} (pid {pid}) is {state}{waits}; its last lines: {lines}", p.label)
}

/// Environments of actor `id` when `total` are split over `actors`.
pub fn envs_of(total: usize, actors: usize, id: usize) -> usize {
    total / actors + usize::from(id < total % actors)
}

/// The command line of local actor `id`: its share of the run's environments and of this
/// machine's cores.
fn actor_args(
    options: &LaunchOptions,
    config: &TrainConfig,
    config_path: &Path,
    id: usize,
    summary: &Path,
) -> Vec<String> {
    crate::run::process::ActorArgs {
        run: options.run.clone(),
        config: config_path.to_path_buf(),
        id: id as u32,
        envs: envs_of(config.ppo.num_envs, options.actors + options.remote_actors, id) as u32,
        stage: options.stage,
        teacher: options.teacher.clone(),
        summary: Some(summary.to_path_buf()),
        connect: None,
        host_index: 0,
        security: None,
        threads: Some(crate::run::process::actor_threads(&config.runtime, options.actors)),
    }
    .command_line()
}

/// Runs the learner and the actors to the end of the training (or a stop request) and cleans up.
pub fn launch(config: &TrainConfig, options: &LaunchOptions) -> anyhow::Result<LaunchReport> {
    anyhow::ensure!(
        options.actors >= 1 || options.listen.is_some(),
        "--actors must be at least 1 (0 only with --listen, when every actor is remote)"
    );
    anyhow::ensure!(
        options.actors <= MAX_ACTORS,
        "--actors must be at most {MAX_ACTORS} (the rollout service's publisher limit)"
    );
    anyhow::ensure!(
        config.ppo.num_envs >= options.actors + options.remote_actors,
        "ppo.num_envs = {} cannot be split over {} actors",
        config.ppo.num_envs,
        options.actors + options.remote_actors
    );
    let scope = Scope::new(&options.run)?;
    let in_use = || anyhow::anyhow!("run {:?} is already running on this machine (pick another --run)", options.run);
    // Held to the end of the run: no other orchestrator starts or cleans it meanwhile.
    let _claim = scope.claim()?.ok_or_else(in_use)?;
    // Processes of a run whose orchestrator was killed may still be alive.
    if scope.alive_nodes()? > 0 {
        return Err(in_use());
    }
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
    let mut remote = match &options.listen {
        Some(router) => {
            let hosts = RemoteHosts::listen(
                router,
                &options.run,
                options.stage,
                config,
                (options.actors, options.remote_actors),
                options.teacher.as_deref(),
            )?;
            let endpoint = router.endpoint();
            let security = if router.security().is_some() { " --security FILE" } else { "" };
            say!(
                "[quadtrack] listening for remote actors on {endpoint} (quadtrack actors --connect {endpoint}{security})"
            );
            Some(hosts)
        }
        None => None,
    };
    let start = Instant::now();
    let files = RunFiles { config: &config_path, summaries: &summaries };
    let result =
        Supervisor::start(config, options, files, &mut monitor, remote.as_mut(), start).and_then(Supervisor::run);
    drop(monitor);
    let remote_report = remote.map(|hosts| {
        let malformed = hosts.malformed;
        let (hosts, processes) = hosts.finish();
        (hosts, processes, malformed)
    });

    let leftovers_before_clean: Vec<String> = scope
        .leftovers()
        .iter()
        .map(|p| p.display().to_string())
        .filter(|name| !name.ends_with(".global_mgmt"))
        .collect();
    if !leftovers_before_clean.is_empty() {
        say!(
            "[quadtrack] run {} left {} files behind; removing them: {}",
            options.run,
            leftovers_before_clean.len(),
            leftovers_before_clean.join(", ")
        );
    }
    scope.clean()?;
    let leftovers_after_clean = scope.leftovers().len() + usize::from(scope.root().exists());
    let mut report = result?;
    if let Some((hosts, processes, malformed)) = remote_report {
        report.remote_hosts = hosts;
        report.actor_processes.extend(processes);
        report.remote_messages_malformed = malformed;
    }
    report.leftovers_before_clean = leftovers_before_clean;
    report.leftovers_after_clean = leftovers_after_clean;
    let path = options.out.join("runtime-summary.json");
    crate::files::write_json(&path, &report)?;
    Ok(report)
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
    if let Some(router) = &options.listen {
        args.extend(["--listen".to_string(), router.endpoint().to_string()]);
        if let Some(security) = router.security() {
            args.extend(["--security".to_string(), security.file().display().to_string()]);
        }
    }
    // The learner's lines per update, unless the orchestrator shows the updates itself.
    let log_every = match options.display {
        Display::Lines(every) => every,
        Display::Quiet | Display::View => 0,
    };
    args.extend(["--log-every".to_string(), log_every.to_string()]);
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

/// How often the supervisor looks at the run.
const POLL: Duration = Duration::from_millis(50);

/// How long stopping processes have before they are killed.
const STOP_GRACE: Duration = Duration::from_secs(20);

/// What the supervisor last heard from the run's processes.
#[derive(Default)]
struct Heard {
    /// The last heartbeat of each (role, id).
    beats: HashMap<(u32, u32), Instant>,
    /// Each actor's latest counters.
    actors: HashMap<u32, ActorMetrics>,
    /// The learner's latest counters (of its current generation).
    learner: LearnerMetrics,
}

impl Heard {
    /// When `p` (of `role`) was last heard of: its last heartbeat, or its start if later.
    fn beat(&self, role: Role, p: &Proc) -> Instant {
        self.beats.get(&(role as u32, p.id)).copied().unwrap_or(p.started).max(p.started)
    }
}

/// The paths a run's processes are started with.
struct RunFiles<'a> {
    /// The config every process reads.
    config: &'a Path,
    /// Where each process writes its summary.
    summaries: &'a Path,
}

/// The multi-process run's supervisor: it starts the learner and the actors, then, every
/// [`POLL`], calls one method per concern until every process has ended.
struct Supervisor<'a> {
    config: &'a TrainConfig,
    options: &'a LaunchOptions,
    files: RunFiles<'a>,
    monitor: &'a mut IpcMonitor,
    remote: Option<&'a mut RemoteHosts>,
    start: Instant,
    /// When this launch began: a checkpoint saved since is its learner's.
    launched: std::time::SystemTime,
    /// The run's environment steps (None: unlimited, until stopped).
    budget: Option<u64>,
    heartbeat_timeout: Duration,
    report: LaunchReport,
    learner: Option<Proc>,
    actors: Vec<Option<Proc>>,
    heard: Heard,
    interval: Interval,
    /// When the learner first reported, at which step (the ETA counts from there: a resumed run
    /// starts at its checkpoint).
    origin: Option<(Instant, u64)>,
    /// When the run began to stop.
    stopping: Option<Instant>,
    /// How the learner that ended the run exited.
    learner_status: Option<ExitStatus>,
    /// Every actor failed for good, and the learner was stopped for it.
    all_actors_lost: bool,
    /// An actor ended well: the learner had told it the run is over.
    actors_done: bool,
    /// When the learner and the local actors had all ended, while remote hosts say goodbye.
    local_ended: Option<Instant>,
    throughput_log: ThroughputLog,
    view: Option<View>,
    events: Option<crate::watch::tensorboard::EventWriter>,
    processes: ProcessWatch,
}

impl<'a> Supervisor<'a> {
    /// Starts the learner and the actors, and opens what the run writes as it goes.
    fn start(
        config: &'a TrainConfig,
        options: &'a LaunchOptions,
        files: RunFiles<'a>,
        monitor: &'a mut IpcMonitor,
        remote: Option<&'a mut RemoteHosts>,
        start: Instant,
    ) -> anyhow::Result<Supervisor<'a>> {
        let out = &options.out;
        let machine = crate::machine::Machine::current().to_string();
        let started_unix_s = crate::watch::dashboard::unix_now_s();
        RunInfo { run: options.run.clone(), stage: options.stage, actors: options.actors, machine, started_unix_s }
            .save(out)?;
        let throughput_log = ThroughputLog::open(out, options.actors)
            .with_context(|| format!("cannot write {}", out.join(crate::watch::throughput::FILE).display()))?;
        let budget = config.budget_steps();
        let what = options.stage.to_string();
        let view = (options.display == Display::View).then(|| match budget {
            Some(steps) => View::new(&what, steps, "steps", 3),
            None => View::unbounded(&what, "steps", 3),
        });
        // The runtime's own scalars, beside the learner's in the same TensorBoard directory.
        let tb = out.join("tb");
        let events = (options.display != Display::Quiet)
            .then(|| crate::watch::tensorboard::EventWriter::create(&tb))
            .transpose()
            .with_context(|| format!("cannot write in {}", tb.display()))?;
        let heard = Heard::default();
        let mut supervisor = Supervisor {
            config,
            options,
            files,
            monitor,
            remote,
            start,
            launched: std::time::SystemTime::now(),
            budget,
            heartbeat_timeout: Duration::from_secs_f64(config.runtime.heartbeat_timeout_s),
            report: LaunchReport { run: options.run.clone(), actors: options.actors, ..LaunchReport::default() },
            learner: None,
            actors: Vec::new(),
            interval: Interval::start(&heard.actors, LearnerMetrics::default()),
            heard,
            origin: None,
            stopping: None,
            learner_status: None,
            all_actors_lost: false,
            actors_done: false,
            local_ended: None,
            throughput_log,
            view,
            events,
            processes: ProcessWatch::default(),
        };
        supervisor.learner = Some(supervisor.start_learner(0, options.resume)?);
        for id in 0..options.actors {
            let actor = supervisor.start_actor(id, 0)?;
            supervisor.actors.push(Some(actor));
        }
        say!(
            "[quadtrack] run {}: learner and {} actors ({} envs in all) started; Ctrl-C stops and saves",
            options.run,
            options.actors,
            config.ppo.num_envs
        );
        Ok(supervisor)
    }

    /// Supervises the run to its end.
    fn run(mut self) -> anyhow::Result<LaunchReport> {
        loop {
            std::thread::sleep(POLL);
            self.listen()?;
            self.stop_if_requested();
            self.watch_learner_exit()?;
            self.watch_actors()?;
            self.watch_learner_heartbeat();
            self.publish_live_status();
            self.report_throughput_if_due()?;
            if self.ended() {
                break;
            }
            self.stop_if_every_actor_is_lost();
            self.enforce_stop();
        }
        self.summary()
    }

    /// The run's clock: the seconds of earlier launches (`--resume`) and of this one.
    fn run_clock_s(&self) -> f64 {
        self.throughput_log.earlier_s() + self.start.elapsed().as_secs_f64()
    }

    /// The chunks this launch's learners dropped as stale, rejected and found missing, over
    /// every generation.
    fn chunks_this_launch(&self) -> ChunkCounts {
        let dead =
            self.report.dead_learners.iter().map(ChunkCounts::of).fold(ChunkCounts::default(), ChunkCounts::plus);
        dead.plus(ChunkCounts::of(&self.heard.learner))
    }

    /// Starts local actor `id` for the `restarts`-th time (0: its first start).
    fn start_actor(&self, id: usize, restarts: u32) -> anyhow::Result<Proc> {
        let summary = self.files.summaries.join(format!("actor-{id}-{restarts}.json"));
        let label = format!("actor {id}");
        let args = actor_args(self.options, self.config, self.files.config, id, &summary);
        let (child, tail) = spawn(&self.options.exe, &args, &label)?;
        Ok(Proc { label, id: id as u32, child, tail, summary, started: Instant::now(), restarts, hung: false })
    }

    /// Starts learner process `generation` (0 first, one more per restart), resuming from the
    /// checkpoint in the run directory if `resume`.
    fn start_learner(&self, generation: u32, resume: bool) -> anyhow::Result<Proc> {
        spawn_learner(self.options, self.files.config, self.files.summaries, generation, resume)
    }

    /// Takes in the heartbeats and counters that arrived, from local processes and remote hosts.
    fn listen(&mut self) -> anyhow::Result<()> {
        let poll = self.monitor.poll()?;
        for beat in &poll.heartbeats {
            self.heard.beats.insert((beat.role, beat.id), Instant::now());
        }
        for m in poll.actor_metrics {
            self.heard.actors.insert(m.actor_id, m);
        }
        if let Some(hosts) = self.remote.as_deref_mut() {
            hosts.poll(&mut self.heard.beats, &mut self.heard.actors)?;
        }
        // A dead learner's last reports can still be in the queue after its successor started
        // (a loaded machine delivers them late): they are its predecessor's, already counted in
        // `dead_learners`, and taken for the new learner's they would count twice.
        let generation = u64::from(self.report.learner_restarts);
        for m in poll.learner_metrics.into_iter().filter(|m| m.generation == generation) {
            self.interval.add_lag(&m);
            self.origin.get_or_insert((Instant::now(), m.global_step));
            self.heard.learner = m;
        }
        if let Some(view) = &self.view {
            view.set_position(self.heard.learner.global_step);
        }
        Ok(())
    }

    /// On SIGINT or SIGTERM: every process is asked to stop (the learner saves its checkpoint).
    fn stop_if_requested(&mut self) {
        if self.stopping.is_none() && stop_requested() {
            say!("[quadtrack] stopping: the learner saves its checkpoint, actors finish");
            self.stopping = Some(Instant::now());
            for p in self.learner.iter().chain(self.actors.iter().flatten()) {
                signal(&p.child, Signal::SIGTERM);
            }
        }
    }

    /// The learner's end is the run's end, unless it failed and may be restarted.
    fn watch_learner_exit(&mut self) -> anyhow::Result<()> {
        let Some(p) = self.learner.as_mut() else { return Ok(()) };
        let Some(status) = p.child.try_wait()? else { return Ok(()) };
        let summary = read_summary::<LearnerSummaryFile>(&p.summary).map(|s| s.metrics);
        let restarts = p.restarts;
        if self.stopping.is_none() && !status.success() && restarts < self.config.runtime.learner_restarts {
            self.restart_learner(status, summary, restarts)
        } else {
            self.learner_status = Some(status);
            self.report.learner = summary;
            self.learner = None;
            self.stopping.get_or_insert_with(Instant::now);
            Ok(())
        }
    }

    /// Starts the learner's next generation, from the latest checkpoint this launch saved (or
    /// resumed from), counting what its predecessor had done beyond it as lost.
    fn restart_learner(
        &mut self,
        status: ExitStatus,
        summary: Option<LearnerMetrics>,
        restarts: u32,
    ) -> anyhow::Result<()> {
        let generation = restarts + 1;
        // What it last said, if it said anything as this generation.
        let heard = self.heard.learner;
        let last =
            summary.unwrap_or(if heard.generation == u64::from(restarts) { heard } else { LearnerMetrics::default() });
        let out = &self.options.out;
        let resume = self.options.resume || checkpoint_saved_since(out, self.launched);
        let from = if resume { learner::checkpoint::load_global_step(out).unwrap_or(0) } else { 0 };
        say!(
            "[quadtrack] the learner exited ({status}) at step {}; restarting it ({generation}/{}) from {}",
            last.global_step,
            self.config.runtime.learner_restarts,
            if resume { format!("the checkpoint at step {from}") } else { "scratch (no checkpoint yet)".into() }
        );
        self.report.steps_lost_in_restarts += last.global_step.saturating_sub(from);
        self.report.dead_learners.push(last);
        self.report.learner_restarts += 1;
        // Its iceoryx2 resources must go before a new learner takes its place.
        self.monitor.cleanup_dead_nodes();
        self.learner = Some(self.start_learner(generation, resume)?);
        // The new process counts from zero: its rates are against that.
        self.interval.learner_restarted();
        self.heard.learner = LearnerMetrics::default();
        Ok(())
    }

    /// Kills actors that hang, and restarts those that failed while they may be.
    fn watch_actors(&mut self) -> anyhow::Result<()> {
        // An actor waits (sending no heartbeat) while the learner's queue is full; a silent
        // learner explains a silent actor, and it is the learner that is killed.
        let learner_heard =
            self.learner.as_ref().is_some_and(|p| self.heard.beat(Role::Learner, p).elapsed() < Duration::from_secs(5));
        for index in 0..self.actors.len() {
            if learner_heard {
                self.kill_if_silent(index);
            }
            self.watch_actor_exit(index)?;
        }
        Ok(())
    }

    /// Kills actor `index` if it sent no heartbeat for the timeout.
    fn kill_if_silent(&mut self, index: usize) {
        let Some(p) = self.actors[index].as_ref() else { return };
        if self.stopping.is_some() || p.hung || self.heard.beat(Role::Actor, p).elapsed() <= self.heartbeat_timeout {
            return;
        }
        say!(
            "[quadtrack] {} sent no heartbeat for {:.0} s: {}; killing it",
            p.label,
            self.heartbeat_timeout.as_secs_f64(),
            describe_silent(p)
        );
        signal(&p.child, Signal::SIGKILL);
        self.report.hung += 1;
        if let Some(p) = self.actors[index].as_mut() {
            p.hung = true;
        }
    }

    /// If actor `index` has exited: records its counters, and restarts it if it failed and may be.
    fn watch_actor_exit(&mut self, index: usize) -> anyhow::Result<()> {
        let Some(p) = self.actors[index].as_mut() else { return Ok(()) };
        let Some(status) = p.child.try_wait()? else { return Ok(()) };
        let (id, restarts, label) = (p.id, p.restarts, p.label.clone());
        // A killed actor wrote no summary: its last report stands in (at most half a second old).
        match read_summary::<ActorSummaryFile>(&p.summary) {
            Some(s) => self.report.actor_processes.push(s.metrics),
            None => self.report.actor_processes.extend(self.heard.actors.remove(&id)),
        }
        let failed = self.stopping.is_none() && !status.success();
        if failed {
            say!("[quadtrack] {label} exited ({status})");
        }
        if failed && restarts < self.config.runtime.actor_restarts {
            // Its iceoryx2 resources must go before a new process takes its place.
            self.monitor.cleanup_dead_nodes();
            say!("[quadtrack] restarting {label} ({}/{})", restarts + 1, self.config.runtime.actor_restarts);
            self.actors[index] = Some(self.start_actor(id as usize, restarts + 1)?);
            self.report.restarts += 1;
        } else {
            // An actor ends well only when the learner has told it the run is over.
            self.actors_done |= status.success();
            self.actors[index] = None;
        }
        Ok(())
    }

    /// Kills the learner if it sent no heartbeat for the timeout.
    fn watch_learner_heartbeat(&mut self) {
        let Some(p) = self.learner.as_mut() else { return };
        let beat = self.heard.beat(Role::Learner, p);
        if self.stopping.is_none() && beat.elapsed() > self.heartbeat_timeout && !p.hung {
            p.hung = true;
            say!(
                "[quadtrack] the learner sent no heartbeat for {:.0} s: {}; killing it",
                self.heartbeat_timeout.as_secs_f64(),
                describe_silent(p)
            );
            self.report.hung += 1;
            signal(&p.child, Signal::SIGKILL);
        }
    }

    /// The status a dashboard shows, once a second while one is served.
    fn publish_live_status(&mut self) {
        let Some(live) = &self.options.live else { return };
        if !self.processes.due() {
            return;
        }
        let heard = &self.heard;
        let mut rows = self.processes.rows(self.learner.as_ref(), &self.actors, heard);
        rows.extend(self.remote.as_deref().map(RemoteHosts::rows).unwrap_or_default());
        let done = heard.learner.global_step;
        let eta_s = self.origin.and_then(|(since, from)| {
            let rate = done.saturating_sub(from) as f64 / since.elapsed().as_secs_f64().max(1e-9);
            let budget = self.budget?;
            (rate > 0.0).then(|| budget.saturating_sub(done) as f64 / rate)
        });
        let status = LiveStatus {
            elapsed_s: self.run_clock_s(),
            global_step: done,
            budget_steps: self.budget,
            steps_per_s: self.report.last_throughput.total_steps_per_s,
            eta_s,
            chunks: {
                let run = self.throughput_log.run_chunks(self.chunks_this_launch());
                let received = self.report.dead_learners.iter().map(|m| m.chunks_received).sum::<u64>();
                [received + heard.learner.chunks_received, run.stale, run.rejected, run.missing]
            },
            restarts: (self.report.restarts, self.report.learner_restarts),
            finished: false,
            processes: rows,
        };
        *live.lock().unwrap_or_else(|poisoned| poisoned.into_inner()) = status;
    }

    /// Every `--report-every`: a throughput row, line or status, and TensorBoard scalars.
    fn report_throughput_if_due(&mut self) -> anyhow::Result<()> {
        if self.interval.elapsed_s() < self.options.report_every.as_secs_f64() || self.stopping.is_some() {
            return Ok(());
        }
        let learner = &self.heard.learner;
        let t =
            self.interval.measure(&self.heard.actors, self.options.actors, learner, self.start.elapsed().as_secs_f64());
        self.throughput_log
            .append(&t, learner, self.chunks_this_launch(), self.report.restarts)
            .with_context(|| format!("cannot write {}", self.throughput_log.path().display()))?;
        let hosts = self.remote.as_deref().map(|hosts| hosts.line(&t.remote_actor_steps_per_s));
        match &self.view {
            Some(view) => {
                let mut lines = status_lines(&t, learner, &self.report, &self.options.out);
                lines.extend(hosts);
                view.set_status(&lines);
            }
            None if self.options.display != Display::Quiet => {
                let line = crate::watch::throughput::line(&t, learner);
                match hosts {
                    Some(hosts) => say!("{line} | {hosts}"),
                    None => say!("{line}"),
                }
            }
            None => {}
        }
        if let Some(events) = self.events.as_mut() {
            crate::watch::throughput::write_events(events, &t, learner)
                .with_context(|| format!("cannot write {}", events.path().display()))?;
        }
        self.report.last_throughput = t;
        self.interval = Interval::start(&self.heard.actors, *learner);
        Ok(())
    }

    /// Whether the run is over: the learner and the local actors have ended, and remote hosts
    /// have said goodbye (or had 10 s to).
    fn ended(&mut self) -> bool {
        // Once the run is ending (stopped, its last update reported, or the learner gone),
        // hosts that go are leaving: the final weights reach them before the learner exits.
        let budget_reached = self.budget.is_some_and(|budget| self.heard.learner.global_step >= budget);
        let ending = self.learner.is_none() || self.stopping.is_some() || budget_reached;
        if ending && let Some(hosts) = self.remote.as_deref_mut() {
            hosts.run_ended();
        }
        if self.learner.is_some() || self.actors.iter().any(Option::is_some) {
            return false;
        }
        // Remote hosts end when the learner's final weights reach them; their actors' last
        // counters come on the way out.
        let since = *self.local_ended.get_or_insert_with(Instant::now);
        let waiting_for_hosts = self.remote.as_deref().is_some_and(RemoteHosts::any_up);
        !waiting_for_hosts || since.elapsed() > Duration::from_secs(10)
    }

    /// With no actor left the learner would wait for ever: it is stopped (and saves its
    /// checkpoint). Not while listening: remote hosts may join or come back.
    fn stop_if_every_actor_is_lost(&mut self) {
        if self.stopping.is_some()
            || self.remote.is_some()
            || self.actors_done
            || self.actors.iter().any(Option::is_some)
        {
            return;
        }
        if let Some(p) = self.learner.as_ref() {
            say!("[quadtrack] every actor is gone and none may be restarted; stopping the learner");
            self.all_actors_lost = true;
            self.stopping = Some(Instant::now());
            signal(&p.child, Signal::SIGTERM);
        }
    }

    /// Processes that do not stop in time are made to: actors 5 s after the learner has ended,
    /// everyone after [`STOP_GRACE`].
    fn enforce_stop(&self) {
        let Some(since) = self.stopping else { return };
        if since.elapsed() > STOP_GRACE {
            for p in self.learner.iter().chain(self.actors.iter().flatten()) {
                say!("[quadtrack] {} did not stop in {} s; killing it", p.label, STOP_GRACE.as_secs());
                signal(&p.child, Signal::SIGKILL);
            }
        } else if self.learner.is_none() && since.elapsed() > Duration::from_secs(5) {
            for p in self.actors.iter().flatten() {
                signal(&p.child, Signal::SIGTERM);
            }
        }
    }

    /// The run's report, and its last status on the view and the dashboard.
    fn summary(mut self) -> anyhow::Result<LaunchReport> {
        let report = &mut self.report;
        report.wall_s = self.start.elapsed().as_secs_f64();
        if let (Some(view), Some(learner)) = (&self.view, &report.learner) {
            view.set_position(learner.global_step);
            view.set_status(&status_lines(&report.last_throughput, learner, report, &self.options.out));
        }
        if let Some(live) = &self.options.live {
            let mut live = live.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
            live.elapsed_s = self.throughput_log.earlier_s() + report.wall_s;
            live.global_step = report.learner.map_or(live.global_step, |m| m.global_step);
            live.eta_s = Some(0.0);
            live.finished = true;
            live.processes.clear();
        }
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
        let status = self.learner_status.expect("the loop ends after the learner");
        if !status.success() {
            anyhow::bail!("the learner failed ({status}); its log is above");
        }
        if self.all_actors_lost {
            anyhow::bail!("every actor failed (their logs are above); the learner saved its checkpoint");
        }
        Ok(self.report)
    }
}

/// The terminal view's status lines: the latest update (from the curve), the throughput, the
/// chunks and restarts.
fn status_lines(
    t: &crate::watch::throughput::Throughput,
    learner: &LearnerMetrics,
    report: &LaunchReport,
    out: &Path,
) -> Vec<String> {
    use crate::watch::console::rate;
    let curve = crate::tables::Table::read(&out.join("curve.csv")).ok();
    let update = curve.as_ref().and_then(|c| {
        let last = c.rows.last()?;
        let value = |name: &str| c.column(name).and_then(|i| last[i]);
        let alone = c.column("eval_return").and_then(|i| c.rows.iter().rev().find_map(|r| r[i]));
        let num = |v: Option<f64>, digits: usize| v.map_or("n/a".into(), |v| format!("{v:.digits$}"));
        Some(format!(
            "update {} | return {} (policy alone {}) | length {} | entropy {} | kl {} | clip {}",
            num(value("update"), 0),
            num(value("mean_return"), 2),
            num(alone, 2),
            num(value("mean_length"), 0),
            num(value("entropy"), 3),
            num(value("approx_kl"), 4),
            num(value("clipfrac"), 3)
        ))
    });
    let per_actor: Vec<String> = t.actor_steps_per_s.iter().map(|s| rate(*s)).collect();
    let lag = t.lag.map_or("n/a".into(), |(min, mean, max)| format!("{min}/{mean:.1}/{max}"));
    vec![
        update.unwrap_or_else(|| "no update yet".into()),
        format!(
            "env steps/s {} (actors {}) | learner {} samples/s, {:.2} updates/s, v{}, waits {:.0}% | lag {lag} | IPC {:.1} MB/s",
            rate(t.total_steps_per_s),
            per_actor.join(" + "),
            rate(t.learner_samples_per_s),
            t.updates_per_s,
            learner.policy_version,
            100.0 * t.learner_wait_fraction,
            t.ipc_mb_per_s
        ),
        format!(
            "chunks {} used, {} stale, {} rejected, {} missing | restarts: actors {}, learner {}; hung {}",
            learner.chunks_received,
            learner.chunks_stale,
            learner.chunks_rejected,
            learner.chunks_missing,
            report.restarts,
            report.learner_restarts,
            report.hung
        ),
    ]
}

/// Samples the run's processes for the dashboard's table, once a second: the kernel's view of
/// each (state, CPU over the last second, memory) beside the run's own (heartbeats, work).
#[derive(Default)]
struct ProcessWatch {
    last: Option<Instant>,
    /// CPU seconds of each pid at the previous sample.
    cpu: HashMap<u32, (Instant, f64)>,
}

impl ProcessWatch {
    /// Whether a second has passed since the last sample.
    fn due(&mut self) -> bool {
        let due = self.last.is_none_or(|at| at.elapsed() >= Duration::from_secs(1));
        if due {
            self.last = Some(Instant::now());
        }
        due
    }

    fn rows(&mut self, learner: Option<&Proc>, actors: &[Option<Proc>], heard: &Heard) -> Vec<ProcessRow> {
        let (beats, actor_metrics, learner_metrics) = (&heard.beats, &heard.actors, &heard.learner);
        let mut rows = Vec::new();
        let procs =
            learner.map(|p| (Role::Learner, p)).into_iter().chain(actors.iter().flatten().map(|p| (Role::Actor, p)));
        let mut seen = HashMap::new();
        for (role, p) in procs {
            let pid = p.child.id();
            let sample = crate::watch::procfs::sample(pid);
            let now = Instant::now();
            let cpu_percent = sample.and_then(|s| {
                let (at, before) = self.cpu.get(&pid).copied()?;
                Some(100.0 * (s.cpu_s - before) / now.duration_since(at).as_secs_f64().max(1e-3))
            });
            if let Some(s) = sample {
                seen.insert(pid, (now, s.cpu_s));
            }
            let (work, policy_version) = match role {
                Role::Learner => (learner_metrics.samples_trained, learner_metrics.policy_version),
                Role::Actor => actor_metrics.get(&p.id).map_or((0, 0), |m| (m.env_steps, m.policy_version)),
            };
            rows.push(ProcessRow {
                label: p.label.clone(),
                pid,
                state: sample.map_or("exited".into(), |s| format!("{:?}", s.state).to_lowercase()),
                restarts: p.restarts,
                heartbeat_age_s: beats
                    .get(&(role as u32, p.id))
                    .map(|beat| beat.max(&p.started).elapsed().as_secs_f64()),
                cpu_percent,
                rss_mb: sample.map(|s| s.rss_kb as f64 / 1024.0),
                work,
                policy_version,
            });
        }
        self.cpu = seen;
        rows
    }
}
