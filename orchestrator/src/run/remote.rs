//! Runs across machines: the learner machine's side ([`RemoteHosts`]: the run's router, the
//! places it gives joining hosts, what it hears of their actors) and the other hosts' command,
//! `quadtrack actors --connect`, which joins a run and starts and watches actor processes there.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use link::ipc::stop_requested;
use link::net::framing::{JoinAnswer, JoinReply, JoinRequest};
use link::net::{Endpoint, HostEvent, NetHost, NetMonitor, Router};
use link::wire::{ActorMetrics, Heartbeat, LAYOUT_VERSION, MAX_ACTORS, Role};
use nets::{Stage, TrainConfig};
use nix::sys::signal::Signal;
use serde::Serialize;

/// One remote host's place in the run.
#[derive(Debug, Clone)]
struct Place {
    index: u32,
    actors: Vec<(u32, u32)>,
}

/// The places given to hosts, by name, and the next free actor id.
#[derive(Debug)]
struct Places {
    by_host: BTreeMap<String, Place>,
    next_id: u32,
}

/// What a host is told when it joins: fixed for the run but for its place.
struct Offer {
    run: String,
    stage: Stage,
    config_toml: String,
    envs_per_actor: u32,
    teacher_files: Vec<(String, Vec<u8>)>,
}

impl Places {
    /// A place for `request`'s host: the ids it had if it joined before (more if it asks for
    /// more), else the next free ones.
    fn answer(&mut self, request: &JoinRequest, offer: &Offer) -> JoinAnswer {
        let index = self.by_host.get(&request.host).map_or(self.by_host.len() as u32 + 1, |p| p.index);
        let mut actors = self.by_host.get(&request.host).map_or_else(Vec::new, |p| p.actors.clone());
        actors.truncate(request.actors as usize);
        while actors.len() < request.actors as usize {
            if self.next_id as usize >= MAX_ACTORS {
                return Err(format!("the run has room for {MAX_ACTORS} actors in all and has given out every id"));
            }
            actors.push((self.next_id, offer.envs_per_actor));
            self.next_id += 1;
        }
        let known = self.by_host.get(&request.host).map_or(0, |p| p.actors.len());
        if actors.len() >= known {
            self.by_host.insert(request.host.clone(), Place { index, actors: actors.clone() });
        }
        Ok(JoinReply {
            run: offer.run.clone(),
            stage: offer.stage,
            config_toml: offer.config_toml.clone(),
            host_index: index,
            actors,
            teacher_files: offer.teacher_files.clone(),
        })
    }
}

/// What the run's summary says of one remote host.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RemoteHostReport {
    /// Its name.
    pub name: String,
    /// Its number in the run.
    pub index: u32,
    /// Its actors' ids.
    pub actor_ids: Vec<u32>,
    /// How often it joined (more than once: it came back after it was lost).
    pub joins: u32,
    /// How often its liveliness token went away while the learner was still running.
    pub losses: u32,
    /// Actor processes heard from on it (a restarted actor is a new process).
    pub actor_processes: u32,
}

/// The learner machine's view of the run's remote hosts.
pub struct RemoteHosts {
    monitor: NetMonitor,
    places: Arc<Mutex<Places>>,
    /// Per host: whether its token is there, and the report so far.
    hosts: BTreeMap<String, (bool, RemoteHostReport)>,
    /// The newest counters of each remote actor process, by (actor id, pid).
    processes: BTreeMap<(u32, u32), ActorMetrics>,
    /// When each remote actor was last heard, with the pid heard.
    beats: HashMap<u32, (Instant, u32)>,
    /// The first actor id of the remote hosts (the local actors have those below).
    first_id: u32,
    /// Whether the learner has ended, so hosts that go now leave rather than get lost.
    ending: bool,
    /// Messages from remote hosts that did not decode.
    pub malformed: u64,
}

impl RemoteHosts {
    /// Opens the run's `router`; remote actors get ids from the local actors' count
    /// up and one share each of `ppo.num_envs` split over `(local, remote)` actors (a local
    /// actor's share when no remote actor is expected).
    pub fn listen(
        router: &Router,
        run: &str,
        stage: Stage,
        config: &TrainConfig,
        (local_actors, remote_actors): (usize, usize),
        teacher: Option<&Path>,
    ) -> anyhow::Result<RemoteHosts> {
        let mixes_teacher = stage == Stage::Student && config.student.algorithm.mixes_teacher();
        let teacher_files = match teacher.filter(|_| mixes_teacher) {
            Some(dir) => teacher_files(dir)?,
            None => Vec::new(),
        };
        let offer = Offer {
            run: run.into(),
            stage,
            config_toml: toml::to_string(config)?,
            envs_per_actor: (config.ppo.num_envs / (local_actors + remote_actors).max(1)).max(1) as u32,
            teacher_files,
        };
        let places = Arc::new(Mutex::new(Places { by_host: BTreeMap::new(), next_id: local_actors as u32 }));
        let given = places.clone();
        let monitor = NetMonitor::listen(router, run, move |request| {
            given.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).answer(&request, &offer)
        })?;
        Ok(RemoteHosts {
            monitor,
            places,
            hosts: BTreeMap::new(),
            processes: BTreeMap::new(),
            beats: HashMap::new(),
            first_id: local_actors as u32,
            ending: false,
            malformed: 0,
        })
    }

    /// Takes in what the remote hosts said: heartbeats and counters go into the run's tables
    /// beside the local actors'.
    pub fn poll(
        &mut self,
        last_beat: &mut HashMap<(u32, u32), Instant>,
        latest_actor: &mut HashMap<u32, ActorMetrics>,
    ) -> anyhow::Result<()> {
        let poll = self.monitor.poll()?;
        self.malformed += poll.malformed;
        let places = self.places.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).by_host.clone();
        for event in poll.hosts {
            let (name, up) = match event {
                HostEvent::Up(name) => (name, true),
                HostEvent::Down(name) => (name, false),
            };
            let entry = self.hosts.entry(name.clone()).or_insert_with(|| (false, RemoteHostReport::default()));
            if let Some(place) = places.get(&name) {
                entry.1.index = place.index;
                entry.1.actor_ids = place.actors.iter().map(|&(id, _)| id).collect();
            }
            entry.1.name = name.clone();
            if up && !entry.0 {
                entry.1.joins += 1;
                say!("[quadtrack] host {name} joined with actors {:?}", entry.1.actor_ids);
            } else if !up && entry.0 && self.ending {
                say!("[quadtrack] host {name} left");
            } else if !up && entry.0 {
                entry.1.losses += 1;
                say!("[quadtrack] host {name} is gone (its liveliness token went); the run goes on");
            }
            entry.0 = up;
        }
        for beat in poll.heartbeats.into_iter().filter(|b| b.id >= self.first_id) {
            last_beat.insert((Role::Actor as u32, beat.id), Instant::now());
            self.beats.insert(beat.id, (Instant::now(), beat.pid));
        }
        for m in poll.actor_metrics.into_iter().filter(|m| m.actor_id >= self.first_id && m.host > 0) {
            if !self.processes.contains_key(&(m.actor_id, m.pid))
                && let Some((_, report)) = self.hosts.values_mut().find(|(_, r)| r.index == m.host)
            {
                report.actor_processes += 1;
            }
            self.processes.insert((m.actor_id, m.pid), m);
            latest_actor.insert(m.actor_id, m);
        }
        Ok(())
    }

    /// The learner has ended: hosts that go from now on leave as they should.
    pub fn run_ended(&mut self) {
        self.ending = true;
    }

    /// Whether any host's token is there.
    pub fn any_up(&self) -> bool {
        self.hosts.values().any(|(up, _)| *up)
    }

    /// The first actor id of the remote hosts.
    pub fn first_id(&self) -> u32 {
        self.first_id
    }

    /// The hosts for the throughput line: each with its actors' env steps/s (from the
    /// interval's per-actor rates), or "gone".
    pub fn line(&self, remote_rates: &BTreeMap<u32, f64>) -> String {
        if self.hosts.is_empty() {
            return "remote: no host yet".into();
        }
        let hosts: Vec<String> = self
            .hosts
            .values()
            .map(|(up, r)| {
                if !*up {
                    return format!("{} gone", r.name);
                }
                let rate: f64 = r.actor_ids.iter().filter_map(|id| remote_rates.get(id)).sum();
                format!("{} {} actors {:.0}/s", r.name, r.actor_ids.len(), rate)
            })
            .collect();
        format!("remote: {}", hosts.join(", "))
    }

    /// Rows of the dashboard's process table for the remote actors.
    pub fn rows(&self) -> Vec<crate::watch::dashboard::ProcessRow> {
        let mut rows = Vec::new();
        for (up, host) in self.hosts.values() {
            for id in &host.actor_ids {
                let newest = self.processes.iter().rev().find(|((actor, _), _)| actor == id).map(|(_, m)| *m);
                let beat = self.beats.get(id);
                let restarts = self.processes.keys().filter(|(actor, _)| actor == id).count().saturating_sub(1);
                rows.push(crate::watch::dashboard::ProcessRow {
                    label: format!("actor {id} @ {}", host.name),
                    pid: beat.map_or(0, |&(_, pid)| pid),
                    state: if *up { "remote".into() } else { "gone".into() },
                    restarts: restarts as u32,
                    heartbeat_age_s: beat.map(|(at, _)| at.elapsed().as_secs_f64()),
                    cpu_percent: None,
                    rss_mb: None,
                    work: newest.map_or(0, |m| m.env_steps),
                    policy_version: newest.map_or(0, |m| m.policy_version),
                });
            }
        }
        rows
    }

    /// The hosts and every remote actor process's newest counters, for the run's summary.
    pub fn finish(self) -> (Vec<RemoteHostReport>, Vec<ActorMetrics>) {
        (self.hosts.into_values().map(|(_, r)| r).collect(), self.processes.into_values().collect())
    }
}

/// The files of a teacher checkpoint (the directory's plain files), for a host that has none.
fn teacher_files(dir: &Path) -> anyhow::Result<Vec<(String, Vec<u8>)>> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("cannot read the teacher {}", dir.display()))? {
        let entry = entry?;
        if entry.file_type()?.is_file() {
            let name = entry.file_name().to_string_lossy().into_owned();
            files.push((name, std::fs::read(entry.path())?));
        }
    }
    files.sort();
    Ok(files)
}

/// Arguments of `quadtrack actors`.
#[derive(Debug, clap::Args)]
pub struct ActorsArgs {
    /// The run's router, as this host reaches it (the learner machine's `quadtrack train
    /// --listen` endpoint), for example tcp/192.0.2.1:7447.
    #[arg(long)]
    pub connect: Endpoint,
    /// Actor processes to run on this host.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub actors: u32,
    /// The run to join (by default the one the router serves).
    #[arg(long)]
    pub run: Option<String>,
    /// This host's name in the run (default: the machine's host name). A host that joins again
    /// under the same name gets its actor ids back.
    #[arg(long)]
    pub host: Option<String>,
    /// Directory for the run's config, the teacher's files and the actors' summaries.
    #[arg(long, default_value = "runs/remote")]
    pub out: PathBuf,
    /// Seconds to keep trying to join while the router cannot be reached or has no run yet, so
    /// hosts may be started before the learner's machine.
    #[arg(long, default_value_t = 60.0)]
    pub wait_s: f64,
    /// The security file (TOML: TLS certificates, user) of this host's zenoh sessions, as the
    /// run's router requires (docs/remote.md).
    #[arg(long)]
    pub security: Option<PathBuf>,
}

/// One actor process on this host.
struct RemoteActor {
    id: u32,
    envs: u32,
    child: Child,
    started: Instant,
    restarts: u32,
}

/// `quadtrack actors`: joins the run, runs its actors here until the learner finishes or a stop
/// is requested, restarting those that fail and killing those that hang.
pub fn run_actors(args: &ActorsArgs) -> anyhow::Result<()> {
    let host = match &args.host {
        Some(host) => host.clone(),
        None => std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '-' }).collect())
            .unwrap_or_else(|_| "host".into()),
    };
    let router = crate::run::router::router(&args.connect, args.security.as_deref())?;
    let (net, reply) = join(args, &router, &host)?;
    HostActors::start(args, router, host, net, reply)?.run()
}

/// Joins the run through `router`, waiting up to `--wait-s` while the router cannot be reached
/// or has no run yet (a refusal is an answer, not waited for).
fn join(args: &ActorsArgs, router: &Router, host: &str) -> anyhow::Result<(NetHost, JoinReply)> {
    let request = JoinRequest { layout_version: LAYOUT_VERSION, host: host.to_owned(), actors: args.actors };
    let trying = Instant::now();
    loop {
        match NetHost::join(router, args.run.as_deref(), &request) {
            Ok(joined) => return Ok(joined),
            Err(link::TransportError::Net { .. } | link::TransportError::NoRun { .. })
                if trying.elapsed().as_secs_f64() < args.wait_s =>
            {
                std::thread::sleep(Duration::from_secs(1));
            }
            Err(e) => return Err(e.into()),
        }
    }
}

/// This host's actor processes of a joined run, started, watched and restarted until the run
/// ends: every 50 ms its loop calls one method per concern.
struct HostActors {
    host: String,
    connect: Endpoint,
    router: Router,
    net: NetHost,
    reply: JoinReply,
    config: TrainConfig,
    exe: PathBuf,
    config_path: PathBuf,
    summaries: PathBuf,
    teacher: Option<PathBuf>,
    actors: Vec<Option<RemoteActor>>,
    /// The last heartbeat of each (role, id).
    beats: HashMap<(u32, u32), Instant>,
    started: Instant,
    /// When the actors were asked to stop.
    stopping: Option<Instant>,
    /// The learner went silent for `runtime.progress_timeout_s`.
    learner_gone: bool,
}

impl HostActors {
    /// Writes the run's config and teacher files as the join reply sent them, and starts the
    /// actors it gave this host.
    fn start(args: &ActorsArgs, router: Router, host: String, net: NetHost, reply: JoinReply) -> anyhow::Result<Self> {
        let config: TrainConfig = toml::from_str(&reply.config_toml).context("the run's config does not parse")?;
        config.validate()?;
        let out = &args.out;
        let summaries = out.join("summaries");
        std::fs::create_dir_all(&summaries).with_context(|| format!("cannot create {}", summaries.display()))?;
        let config_path = out.join("runtime-config.toml");
        std::fs::write(&config_path, &reply.config_toml)
            .with_context(|| format!("cannot write {}", config_path.display()))?;
        let teacher = write_teacher(out, &reply)?;
        say!(
            "[{host}] joined run {} as host {}: actors {:?} ({} envs each), stage {}",
            reply.run,
            reply.host_index,
            reply.actors.iter().map(|(id, _)| *id).collect::<Vec<_>>(),
            reply.actors.first().map_or(0, |a| a.1),
            reply.stage
        );
        let exe = std::env::current_exe().context("cannot find this executable to start the actors")?;
        let mut this = HostActors {
            host,
            connect: args.connect.clone(),
            router,
            net,
            reply,
            config,
            exe,
            config_path,
            summaries,
            teacher,
            actors: Vec::new(),
            beats: HashMap::new(),
            started: Instant::now(),
            stopping: None,
            learner_gone: false,
        };
        for &(id, envs) in &this.reply.actors.clone() {
            let child = this.spawn_actor(id, envs, 0)?;
            this.actors.push(Some(RemoteActor { id, envs, child, started: Instant::now(), restarts: 0 }));
        }
        Ok(this)
    }

    /// Watches the actors until every one has ended.
    fn run(mut self) -> anyhow::Result<()> {
        while self.actors.iter().any(Option::is_some) {
            std::thread::sleep(Duration::from_millis(50));
            for Heartbeat { role, id, .. } in self.net.poll()? {
                self.beats.insert((role, id), Instant::now());
            }
            self.stop_if_asked_or_learner_gone();
            self.watch_actors()?;
            self.enforce_stop();
        }
        say!("[{}] every actor has ended", self.host);
        anyhow::ensure!(!self.learner_gone, "the learner of run {} went silent", self.reply.run);
        Ok(())
    }

    /// Starts actor `id` with `envs` environments for the `restarts`-th time (0: its first).
    fn spawn_actor(&self, id: u32, envs: u32, restarts: u32) -> anyhow::Result<Child> {
        let command_line = crate::run::process::ActorArgs {
            run: self.reply.run.clone(),
            config: self.config_path.clone(),
            id,
            envs,
            stage: self.reply.stage,
            teacher: self.teacher.clone(),
            summary: Some(self.summaries.join(format!("actor-{id}-{restarts}.json"))),
            connect: Some(self.connect.clone()),
            host_index: self.reply.host_index,
            security: self.router.security().map(|s| s.file().to_path_buf()),
            threads: Some(crate::run::process::actor_threads(&self.config.runtime, self.reply.actors.len())),
        }
        .command_line();
        spawn_with_parent(&self.exe, &command_line, &format!("{} actor {id}", self.host))
    }

    /// When the learner was last heard of, if ever.
    fn learner_beat(&self) -> Option<Instant> {
        self.beats.get(&(Role::Learner as u32, 0)).copied()
    }

    /// On a stop request, or a learner silent for `runtime.progress_timeout_s`: the actors are
    /// asked to stop.
    fn stop_if_asked_or_learner_gone(&mut self) {
        if self.stopping.is_some() {
            return;
        }
        let silent_for = self.learner_beat().map_or(self.started.elapsed(), |at| at.elapsed());
        let patience = Duration::from_secs_f64(self.config.runtime.progress_timeout_s);
        if !stop_requested() && silent_for <= patience {
            return;
        }
        self.learner_gone = !stop_requested();
        if self.learner_gone {
            say!(
                "[{}] no heartbeat from the learner for {:.0} s; stopping the actors",
                self.host,
                silent_for.as_secs_f64()
            );
        }
        self.stopping = Some(Instant::now());
        for a in self.actors.iter().flatten() {
            crate::run::spawn::signal(&a.child, Signal::SIGTERM);
        }
    }

    /// Kills actors that hang, and restarts those that failed while they may be.
    fn watch_actors(&mut self) -> anyhow::Result<()> {
        let timeout = Duration::from_secs_f64(self.config.runtime.heartbeat_timeout_s);
        let learner_heard = self.learner_beat().is_some_and(|at| at.elapsed() < Duration::from_secs(5));
        let restarts_allowed = self.config.runtime.actor_restarts;
        for index in 0..self.actors.len() {
            let Some(a) = self.actors[index].as_mut() else { continue };
            let beat = self.beats.get(&(Role::Actor as u32, a.id)).copied().unwrap_or(a.started).max(a.started);
            // An actor waits on the learner while it is silent; only then is silence a hang.
            if self.stopping.is_none() && learner_heard && beat.elapsed() > timeout {
                say!("[{}] actor {} sent no heartbeat for {:.0} s; killing it", self.host, a.id, timeout.as_secs_f64());
                crate::run::spawn::signal(&a.child, Signal::SIGKILL);
            }
            let Some(status) = a.child.try_wait()? else { continue };
            let (id, envs, restarts) = (a.id, a.envs, a.restarts);
            if self.stopping.is_none() && !status.success() && restarts < restarts_allowed {
                say!(
                    "[{}] actor {id} exited ({status}); restarting it ({}/{restarts_allowed})",
                    self.host,
                    restarts + 1
                );
                let child = self.spawn_actor(id, envs, restarts + 1)?;
                self.actors[index] =
                    Some(RemoteActor { id, envs, child, started: Instant::now(), restarts: restarts + 1 });
            } else {
                if !status.success() && self.stopping.is_none() {
                    say!("[{}] actor {id} exited ({status}) and may not be restarted again", self.host);
                }
                self.actors[index] = None;
            }
        }
        Ok(())
    }

    /// Actors that do not stop within 20 s are killed.
    fn enforce_stop(&self) {
        if self.stopping.is_some_and(|since| since.elapsed() > Duration::from_secs(20)) {
            for a in self.actors.iter().flatten() {
                crate::run::spawn::signal(&a.child, Signal::SIGKILL);
            }
        }
    }
}

/// Writes the teacher's files sent with the join reply, if any, into `out/teacher`.
fn write_teacher(out: &Path, reply: &JoinReply) -> anyhow::Result<Option<PathBuf>> {
    if reply.teacher_files.is_empty() {
        return Ok(None);
    }
    let dir = out.join("teacher");
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for (name, bytes) in &reply.teacher_files {
        // A name from the network names a file in that directory, nothing else.
        anyhow::ensure!(
            !name.is_empty() && !name.contains('/') && name != "." && name != "..",
            "the run sent a teacher file named {name:?}"
        );
        std::fs::write(dir.join(name), bytes).with_context(|| format!("cannot write {}", dir.join(name).display()))?;
    }
    Ok(Some(dir))
}

/// Starts an actor that the kernel kills when this process dies, so a host whose `quadtrack
/// actors` was killed leaves no actor behind to collide with the ones it starts when it comes
/// back.
fn spawn_with_parent(exe: &Path, args: &[String], label: &str) -> anyhow::Result<Child> {
    use std::os::unix::process::CommandExt;
    let mut command = Command::new(exe);
    command.args(args).stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
    // SAFETY: the closure runs in the child between fork and exec, where only async-signal-safe
    // calls are allowed; it makes one prctl system call and allocates nothing.
    unsafe {
        command.pre_exec(|| nix::sys::prctl::set_pdeathsig(Signal::SIGKILL).map_err(std::io::Error::from));
    }
    crate::run::spawn::spawn_forwarded(command, label).map(|(child, _)| child)
}
