//! The multi-process runtime: real learner and actor processes over iceoryx2, started by the
//! `quadtrack` command, each test in its own run scope and directory, every child joined.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use std::sync::OnceLock;

use learner::RunState;
use learner::checkpoint::{load, save};
use link::ipc::{IpcActorLink, IpcMonitor, Scope};
use link::wire::{Field, LAYOUT_VERSION, Role, RolloutHeader, RolloutLayout, stage_code};
use link::{ActorLink, ChunkMut};
use nets::{CnnActorCritic, MlpActorCritic, Stage, TrainConfig};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use serde_json::Value;
use sim::TomlConfig;

/// A run name and directory no other test (or test process) uses.
pub(crate) fn unique(name: &str) -> (String, PathBuf) {
    let run = format!("t{}-{name}", std::process::id());
    let dir = std::env::temp_dir().join("quadtrack-tests").join(&run);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    (run, dir)
}

/// A config that trains in a few seconds: 8 environments, 16 steps per chunk, small networks.
pub(crate) fn tiny_config(dir: &Path, updates: u64, actor_restarts: u32) -> PathBuf {
    let mut config = TrainConfig::default();
    config.sim.obstacles.count = 4;
    config.model.teacher.hidden = vec![32, 32];
    config.ppo.num_envs = 8;
    config.ppo.num_steps = 16;
    config.ppo.num_minibatches = 2;
    config.ppo.update_epochs = 2;
    config.ppo.total_timesteps = updates * 8 * 16;
    config.run.log_every = 1000;
    // No evaluation pauses in the learner: these tests time processes against each other.
    config.run.eval_every = 0;
    config.runtime.actor_restarts = actor_restarts;
    let path = dir.join("tiny.toml");
    std::fs::write(&path, toml::to_string(&config).unwrap()).unwrap();
    path
}

/// The `quadtrack` binary of this build, built once per test process: cargo builds a package's
/// binaries for the tests of that package only, so this crate asks cargo for the workspace's
/// binaries (in the same profile and target directory; a no-op when it is up to date) and finds
/// it beside its own `deps/` directory. `--workspace` resolves features as `cargo test
/// --workspace` does, so the dependencies the tests were built with serve it; `-p orchestrator`
/// resolved them differently and built a second copy of many (zenoh and tokio among them).
pub(crate) fn quadtrack() -> &'static Path {
    static EXE: OnceLock<PathBuf> = OnceLock::new();
    EXE.get_or_init(|| {
        let test_exe = std::env::current_exe().expect("the test binary knows its path");
        let profile_dir = test_exe.parent().and_then(Path::parent).expect("tests run from target/PROFILE/deps");
        let mut build = Command::new(env!("CARGO"));
        build.args(["build", "--quiet", "--workspace", "--bins"]);
        if profile_dir.file_name().is_some_and(|name| name == "release") {
            build.arg("--release");
        }
        let status = build.status().expect("cargo starts");
        assert!(status.success(), "cargo could not build the quadtrack binary");
        let exe = profile_dir.join("quadtrack");
        assert!(exe.is_file(), "no quadtrack binary at {}", exe.display());
        exe
    })
}

/// A child that is killed and reaped if the test fails before joining it.
struct Joined(Option<Child>);

impl Joined {
    fn spawn(args: &[&str]) -> Joined {
        let child = Command::new(quadtrack())
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("the quadtrack binary starts");
        Joined(Some(child))
    }

    fn pid(&self) -> i32 {
        self.0.as_ref().unwrap().id() as i32
    }

    /// Waits at most `limit` for the child and returns its output.
    fn join(mut self, limit: Duration) -> Output {
        let start = Instant::now();
        let mut child = self.0.take().unwrap();
        while child.try_wait().unwrap().is_none() {
            if start.elapsed() > limit {
                let _ = child.kill();
                let out = child.wait_with_output().unwrap();
                panic!("quadtrack did not finish in {limit:?}; stderr:\n{}", String::from_utf8_lossy(&out.stderr));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        child.wait_with_output().unwrap()
    }
}

impl Drop for Joined {
    fn drop(&mut self) {
        if let Some(mut child) = self.0.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

fn json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap()
}

fn u(v: &Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not a count: {v}"))
}

/// After a run: its iceoryx2 root is gone and no shared memory is named for it.
pub(crate) fn assert_scope_clean(run: &str) {
    let scope = Scope::new(run).unwrap();
    assert_eq!(scope.leftovers(), Vec::<PathBuf>::new(), "files of run {run} remain");
    assert!(!scope.root().exists(), "the iceoryx2 root of run {run} remains");
    assert!(!scope.claim_file().exists(), "the claim of run {run} remains");
}

fn train(run: &str, dir: &Path, config: &Path, actors: &str) -> Joined {
    let out = dir.join("out");
    Joined::spawn(&[
        "train",
        "--run",
        run,
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--actors",
        actors,
        "--report-every",
        "1",
    ])
}

#[test]
fn two_actors_and_a_learner_account_for_every_chunk() {
    let (run, dir) = unique("two-actors");
    // Enough updates that an actor slow to start (on a loaded machine) still sends its share.
    let config = tiny_config(&dir, 16, 0);
    let out = train(&run, &dir, &config, "2").join(Duration::from_secs(120));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "quadtrack train failed:\n{stderr}");

    let report = json(&dir.join("out/runtime-summary.json"));
    let learner = &report["learner"];
    assert_eq!(u(&learner["updates"]), 16, "{report:#}");
    assert_eq!(u(&learner["chunks_missing"]), 0, "{report:#}");
    assert_eq!(u(&learner["chunks_rejected"]), 0, "{report:#}");
    let actors = report["actor_processes"].as_array().unwrap();
    assert_eq!(actors.len(), 2, "{report:#}");
    let sent: u64 = actors.iter().map(|a| u(&a["chunks_sent"])).sum();
    let accounted = u(&learner["chunks_received"]) + u(&learner["chunks_stale"]) + u(&learner["chunks_unused"]);
    assert_eq!(sent, accounted, "every chunk sent is received exactly once: {report:#}");
    for actor in actors {
        assert!(u(&actor["chunks_sent"]) >= 2, "{actor}");
        // The first weights and at least two updates reached every actor.
        assert!(u(&actor["weights_taken"]) >= 3, "{actor}");
        assert!(u(&actor["policy_version"]) >= 2, "the policy version increases: {actor}");
    }
    assert_eq!(report["leftovers_before_clean"], Value::Array(vec![]), "every process cleaned up: {report:#}");
    assert_scope_clean(&run);
    // The learner's checkpoint is there and loads, with the reward scale it merged from both
    // actors' returns: one sample per environment step trained on.
    let device = burn::tensor::Device::flex();
    let (_, state) = load::<MlpActorCritic>(&dir.join("out"), &device).unwrap();
    assert_eq!(state.updates_done, 16);
    let scale = state.return_rms.clone();
    assert!((scale.count - state.global_step as f64).abs() < 1.0, "{scale:?} after {} steps", state.global_step);
    assert!(scale.var[0] > 0.0 && scale.var[0] != 1.0, "{scale:?}");

    // `--resume` goes on from that scale: the actors scale with it and the learner adds to it.
    let out = Joined::spawn(&[
        "train",
        "--run",
        &run,
        "--resume",
        dir.join("out").to_str().unwrap(),
        "--total-timesteps",
        &(20 * 8 * 16).to_string(),
        "--report-every",
        "1",
    ])
    .join(Duration::from_secs(120));
    assert!(out.status.success(), "the resumed run failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let (_, resumed) = load::<MlpActorCritic>(&dir.join("out"), &device).unwrap();
    assert_eq!(resumed.updates_done, 20);
    let added = resumed.return_rms.count - scale.count;
    assert!((added - (resumed.global_step - state.global_step) as f64).abs() < 1.0, "{:?}", resumed.return_rms);
    // TensorBoard events: the orchestrator's and the learner's file of each of the two runs.
    let event_files = std::fs::read_dir(dir.join("out/tb")).unwrap().count();
    assert_eq!(event_files, 4, "two runs, each an orchestrator and a learner");
    assert_scope_clean(&run);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_chunks_are_rejected_and_logged_and_training_goes_on() {
    let (run, dir) = unique("bad-layout");
    let config = tiny_config(&dir, 1000, 0);
    let summary = dir.join("learner.json");
    let learner = Joined::spawn(&[
        "learner",
        "--run",
        &run,
        "--config",
        config.to_str().unwrap(),
        "--out",
        dir.join("out").to_str().unwrap(),
        "--summary",
        summary.to_str().unwrap(),
        "--stage",
        "teacher",
    ]);
    let scope = Scope::new(&run).unwrap();
    let layout = RolloutLayout::new(Stage::Teacher, 16, 8, 0);
    let start = Instant::now();
    // The learner is up once its first weights can be read.
    let mut link = loop {
        assert!(start.elapsed() < Duration::from_secs(60), "the learner did not start");
        if let Ok(link) = IpcActorLink::connect(&scope, 5, layout.len()) {
            break link;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    while link.newest_weights().unwrap().is_none() {
        assert!(start.elapsed() < Duration::from_secs(60), "the learner publishes no weights");
        std::thread::sleep(Duration::from_millis(20));
    }
    // A chunk of zeros (a valid one) but for one value.
    let send_with = |link: &mut IpcActorLink, header: RolloutHeader, bad: Option<(Field, f32)>| {
        let mut chunk = link.loan_chunk(layout.len()).unwrap();
        *chunk.header_mut() = header;
        let payload = chunk.payload_mut();
        payload.fill(0.0);
        if let Some((field, value)) = bad {
            payload[layout.range(field).start] = value;
        }
        link.send_chunk(chunk).unwrap();
    };
    let send = |link: &mut IpcActorLink, header: RolloutHeader| send_with(link, header, None);
    let good = RolloutHeader {
        layout_version: LAYOUT_VERSION,
        actor_id: 5,
        steps: 16,
        envs: 8,
        stage: stage_code(Stage::Teacher),
        ..RolloutHeader::default()
    };
    send(&mut link, RolloutHeader { layout_version: 99, ..good });
    send(&mut link, RolloutHeader { steps: 15, sequence: 1, ..good });
    // As an actor gone wrong would: a NaN reward, an infinite observation, a done flag of 0.5.
    send_with(&mut link, RolloutHeader { sequence: 2, ..good }, Some((Field::Rewards, f32::NAN)));
    send_with(&mut link, RolloutHeader { sequence: 3, ..good }, Some((Field::TeacherObs, f32::INFINITY)));
    send_with(&mut link, RolloutHeader { sequence: 4, ..good }, Some((Field::Dones, 0.5)));
    // Training goes on: a good chunk, a whole batch, makes an update.
    send(&mut link, RolloutHeader { sequence: 5, ..good });
    while link.newest_weights().unwrap().is_none_or(|w| w.header.policy_version == 0) {
        assert!(start.elapsed() < Duration::from_secs(60), "the learner did not update");
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(link);
    kill(Pid::from_raw(learner.pid()), Signal::SIGTERM).unwrap();
    let out = learner.join(Duration::from_secs(60));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the learner stops cleanly on SIGTERM:\n{stderr}");
    assert!(stderr.contains("rejected a chunk from actor 5") && stderr.contains("layout version 99"), "{stderr}");
    for said in ["non-finite values in Rewards", "non-finite values in TeacherObs", "values out of range in Dones"] {
        assert!(stderr.contains(said), "{said}: {stderr}");
    }
    let metrics = &json(&summary)["metrics"];
    assert_eq!(u(&metrics["chunks_rejected"]), 5, "{metrics}");
    assert_eq!(u(&metrics["chunks_received"]), 1, "{metrics}");
    assert_eq!(u(&metrics["updates"]), 1, "{metrics}");
    let removed = scope.clean().unwrap();
    assert!(removed.iter().all(|p| p.to_string_lossy().ends_with(".global_mgmt")), "{removed:?}");
    assert_scope_clean(&run);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Watches a run started by `train`. The orchestrator cleans the scope before it starts the
/// processes, so the monitor joins only once the run's directory shows they have started.
#[test]
fn a_slow_learner_gets_no_stale_chunk() {
    // Each update takes many epochs, far longer than the actors' chunks: the actors wait for the
    // learner to take what they sent instead of collecting chunks that would go stale.
    let (run, dir) = unique("slow-learner");
    let path = tiny_config(&dir, 12, 0);
    let mut config = TrainConfig::read(&path).unwrap();
    config.ppo.update_epochs = 100;
    std::fs::write(&path, toml::to_string(&config).unwrap()).unwrap();
    let out = train(&run, &dir, &path, "2").join(Duration::from_secs(180));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report = json(&dir.join("out/runtime-summary.json"));
    let learner = &report["learner"];
    assert_eq!(u(&learner["updates"]), 12, "{report:#}");
    assert_eq!(u(&learner["chunks_stale"]), 0, "{report:#}");
    let sent: u64 = report["actor_processes"].as_array().unwrap().iter().map(|a| u(&a["chunks_sent"])).sum();
    assert_eq!(u(&learner["chunks_received"]), 24, "{report:#}");
    assert!(sent <= 24 + 2, "at most one chunk per actor beyond the last batch: {report:#}");
    // Their time waiting for the learner is counted: a good part of the time the learner was
    // busy (its chunks take next to no time to collect, so it waits out most of every update; it
    // starts later than the learner, and on a loaded machine runs late itself), and never more
    // than the whole run.
    let wall_us = report["wall_s"].as_f64().unwrap() * 1e6;
    let learner_busy_us = (learner["run_s"].as_f64().unwrap() - learner["wait_s"].as_f64().unwrap()) * 1e6;
    for actor in report["actor_processes"].as_array().unwrap() {
        let waited = u(&actor["waited_for_turn_us"]) as f64;
        assert!(
            waited > 0.1 * learner_busy_us && waited < wall_us,
            "waited {waited} us of a {wall_us} us run whose learner was busy {learner_busy_us} us: {actor}"
        );
    }
    assert_scope_clean(&run);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The niceness of every thread of `pid` (field 19 of each `/proc/PID/task/TID/stat`); a thread
/// that ends between the listing and the reading is left out.
fn thread_niceness(pid: u32) -> Vec<i32> {
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).unwrap();
    tasks
        .filter_map(|task| {
            let stat = std::fs::read_to_string(task.unwrap().path().join("stat")).ok()?;
            // The fields after the command name, from the state (field 3) on.
            let fields: Vec<&str> = stat.rsplit_once(") ").unwrap().1.split_whitespace().collect();
            Some(fields[16].parse().unwrap())
        })
        .collect()
}

#[test]
fn actors_run_at_the_niceness_and_threads_the_config_asks_for_and_the_learner_does_not() {
    let (run, dir) = unique("actor-share");
    let path = tiny_config(&dir, 100_000, 0);
    let mut config = TrainConfig::read(&path).unwrap();
    (config.runtime.actor_nice, config.runtime.actor_threads) = (7, 1);
    std::fs::write(&path, toml::to_string(&config).unwrap()).unwrap();
    let child = train(&run, &dir, &path, "2");
    let start = Instant::now();
    let mut monitor = monitor_once_started(&run, &dir);
    let (mut pids, mut updated) = (std::collections::BTreeMap::new(), false);
    while pids.len() < 3 || !updated {
        assert!(start.elapsed() < Duration::from_secs(60), "no update, or not every heartbeat: {pids:?}");
        let poll = monitor.poll().unwrap();
        updated |= poll.learner_metrics.iter().any(|m| m.updates >= 2);
        for beat in poll.heartbeats {
            pids.insert((beat.role, beat.id), beat.pid);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    // Read while the run goes on, by which time the actors' pools have their threads.
    let niceness: Vec<(u32, Vec<i32>)> = pids.iter().map(|(&(role, _), &pid)| (role, thread_niceness(pid))).collect();
    kill(Pid::from_raw(child.pid()), Signal::SIGTERM).unwrap();
    let out = child.join(Duration::from_secs(60));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // The learner keeps the niceness the run was started with (this test's own, which is not 0
    // where the suite runs under `nice`).
    let inherited = thread_niceness(std::process::id())[0];
    for (role, threads) in &niceness {
        let expected = if *role == Role::Actor as u32 { 7 } else { inherited };
        assert!(
            threads.iter().all(|&n| n == expected),
            "role {role}: thread niceness {threads:?}, expected {expected}"
        );
    }
    assert_eq!(niceness.iter().filter(|(role, _)| *role == Role::Actor as u32).count(), 2, "{niceness:?}");
    assert_scope_clean(&run);
    std::fs::remove_dir_all(&dir).unwrap();
}

fn monitor_once_started(run: &str, dir: &Path) -> IpcMonitor {
    let start = Instant::now();
    while !dir.join("out/summaries").exists() {
        assert!(start.elapsed() < Duration::from_secs(60), "the run did not start");
        std::thread::sleep(Duration::from_millis(20));
    }
    IpcMonitor::connect(&Scope::new(run).unwrap()).unwrap()
}

/// Waits until the learner of a started run has made `updates` updates.
fn wait_for_updates(run: &str, dir: &Path, updates: u64) {
    let start = Instant::now();
    let mut monitor = monitor_once_started(run, dir);
    while !monitor.poll().unwrap().learner_metrics.iter().any(|m| m.updates >= updates) {
        assert!(start.elapsed() < Duration::from_secs(60), "the learner did not update");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Long enough (a few seconds) for the test to kill an actor mid-run.
const UPDATES_WITH_A_KILL: u64 = 3000;

/// The pid of actor 1 of a started run, once the learner has updated.
fn actor_1_once_updated(run: &str, dir: &Path) -> i32 {
    let start = Instant::now();
    let mut monitor = monitor_once_started(run, dir);
    let (mut victim, mut updated) = (None, false);
    loop {
        assert!(start.elapsed() < Duration::from_secs(60), "no update, or no heartbeat from actor 1");
        let poll = monitor.poll().unwrap();
        updated |= poll.learner_metrics.iter().any(|m| m.updates >= 1);
        if let Some(beat) = poll.heartbeats.iter().find(|b| b.role == Role::Actor as u32 && b.id == 1) {
            victim = Some(beat.pid as i32);
        }
        if let (true, Some(pid)) = (updated, victim) {
            return pid;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Starts a run, kills actor 1 once the learner has updated, and returns the run's report.
fn run_killing_actor_1(name: &str, actor_restarts: u32) -> (Value, String) {
    let (run, dir) = unique(name);
    let config = tiny_config(&dir, UPDATES_WITH_A_KILL, actor_restarts);
    let child = train(&run, &dir, &config, "2");
    let victim = actor_1_once_updated(&run, &dir);
    kill(Pid::from_raw(victim), Signal::SIGKILL).unwrap();
    // A limit against a hang, not a claim of speed: with both cores busy beside the test, the
    // one actor left takes minutes over the run's 3000 updates.
    let out = child.join(Duration::from_secs(600));
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "the run fails when an actor dies:\n{stderr}");
    let report = json(&dir.join("out/runtime-summary.json"));
    assert_eq!(
        u(&report["learner"]["updates"]),
        UPDATES_WITH_A_KILL,
        "the learner finishes the run: {report:#}\n{stderr}"
    );
    assert_scope_clean(&run);
    std::fs::remove_dir_all(&dir).unwrap();
    (report, stderr)
}

#[test]
fn an_actor_that_dies_does_not_stop_the_learner() {
    let (report, stderr) = run_killing_actor_1("actor-dies", 0);
    assert_eq!(u(&report["restarts"]), 0);
    assert!(stderr.contains("actor 1 exited"), "{stderr}");
}

#[test]
fn a_dead_actor_is_restarted() {
    let (report, stderr) = run_killing_actor_1("actor-restarts", 1);
    assert_eq!(u(&report["restarts"]), 1, "{report:#}\n{stderr}");
    assert!(stderr.contains("restarting actor 1"), "{stderr}");
}

#[test]
fn sigterm_stops_the_run_saves_the_checkpoint_and_leaves_no_shared_memory() {
    let (run, dir) = unique("sigterm");
    let config = tiny_config(&dir, 100_000, 0);
    let child = train(&run, &dir, &config, "2");
    wait_for_updates(&run, &dir, 2);
    kill(Pid::from_raw(child.pid()), Signal::SIGTERM).unwrap();
    let out = child.join(Duration::from_secs(60));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "a stopped run ends cleanly:\n{stderr}");
    let report = json(&dir.join("out/runtime-summary.json"));
    let updates = u(&report["learner"]["updates"]);
    assert!((2..100_000).contains(&updates), "stopped early, after some updates: {report:#}");
    assert_eq!(report["leftovers_before_clean"], Value::Array(vec![]), "every process cleaned up: {report:#}");
    assert_scope_clean(&run);
    let device = burn::tensor::Device::flex();
    let (_, state) = load::<MlpActorCritic>(&dir.join("out"), &device).unwrap();
    assert_eq!(state.updates_done as u64, updates, "the checkpoint holds the last update");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_hung_actor_is_told_apart_killed_and_restarted() {
    let (run, dir) = unique("actor-hung");
    let path = tiny_config(&dir, UPDATES_WITH_A_KILL, 1);
    let mut config = TrainConfig::read(&path).unwrap();
    // Long enough that the processes of a busy machine still beat in time.
    config.runtime.heartbeat_timeout_s = 5.0;
    std::fs::write(&path, toml::to_string(&config).unwrap()).unwrap();
    let child = train(&run, &dir, &path, "2");
    let victim = actor_1_once_updated(&run, &dir);
    // Stopped, not dead: it holds its shared memory and sends nothing.
    kill(Pid::from_raw(victim), Signal::SIGSTOP).unwrap();
    let out = child.join(Duration::from_secs(180));
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "the run goes on past a hung actor:\n{stderr}");
    let said = stderr.lines().find(|l| l.contains("sent no heartbeat")).unwrap_or_else(|| panic!("{stderr}"));
    assert!(said.contains("actor 1") && said.contains("is stopped") && said.contains("its last lines:"), "{said}");
    assert!(stderr.contains("restarting actor 1"), "{stderr}");
    let report = json(&dir.join("out/runtime-summary.json"));
    assert_eq!((u(&report["hung"]), u(&report["restarts"])), (1, 1), "{report:#}");
    assert_eq!(u(&report["learner"]["updates"]), UPDATES_WITH_A_KILL, "{report:#}");
    assert_scope_clean(&run);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_killed_learner_is_restarted_from_its_checkpoint_and_the_run_finishes() {
    let (run, dir) = unique("learner-killed");
    let path = tiny_config(&dir, UPDATES_WITH_A_KILL, 0);
    let mut config = TrainConfig::read(&path).unwrap();
    config.run.checkpoint_every = 50;
    config.runtime.learner_restarts = 1;
    std::fs::write(&path, toml::to_string(&config).unwrap()).unwrap();
    let child = train(&run, &dir, &path, "2");
    // The learner's pid, once it is past its first checkpoint.
    let start = Instant::now();
    let mut monitor = monitor_once_started(&run, &dir);
    let (mut learner, mut past_checkpoint) = (None, false);
    while !(past_checkpoint && learner.is_some()) {
        assert!(start.elapsed() < Duration::from_secs(60), "the learner did not get past update 60");
        let poll = monitor.poll().unwrap();
        past_checkpoint |= poll.learner_metrics.iter().any(|m| m.updates >= 60);
        if let Some(beat) = poll.heartbeats.iter().find(|b| b.role == Role::Learner as u32) {
            learner = Some(beat.pid as i32);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    drop(monitor);
    kill(Pid::from_raw(learner.unwrap()), Signal::SIGKILL).unwrap();
    let out = child.join(Duration::from_secs(180));
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "the run goes on past a dead learner:\n{stderr}");
    assert!(stderr.contains("restarting it (1/1) from the checkpoint at step"), "{stderr}");

    let report = json(&dir.join("out/runtime-summary.json"));
    assert_eq!(u(&report["learner_restarts"]), 1, "{report:#}");
    let last = &report["learner"];
    assert_eq!((u(&last["generation"]), u(&last["policy_version"])), (1, UPDATES_WITH_A_KILL), "{report:#}");
    assert_eq!(u(&last["chunks_missing"]), 0, "the new learner takes up each actor's numbering: {report:#}");
    let dead = &report["dead_learners"][0];
    assert!(u(&dead["updates"]) >= 60, "{report:#}");
    // Its successor started from a checkpoint at a multiple of 50 updates, and the steps lost are
    // those the dead learner last reported beyond it: none when it wrote that checkpoint after
    // its last report (it reports twice a second and here makes hundreds of updates a second).
    let from: u64 = stderr
        .split("from the checkpoint at step ")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|step| step.parse().ok())
        .unwrap_or_else(|| panic!("no checkpoint step said: {stderr}"));
    let steps_per_update = 8 * 16;
    assert!(from > 0 && from.is_multiple_of(50 * steps_per_update), "checkpoint at step {from}");
    let lost = u(&report["steps_lost_in_restarts"]);
    assert_eq!(lost, u(&dead["global_step"]).saturating_sub(from), "{report:#}");
    for actor in report["actor_processes"].as_array().unwrap() {
        // The actors lived through it, acting with the new learner's policies, whose names only grew.
        assert_eq!((u(&actor["generation"]), u(&actor["weights_out_of_order"])), (1, 0), "{actor}");
    }
    assert_eq!(report["actor_processes"].as_array().unwrap().len(), 2, "no actor died: {report:#}");

    // The whole budget was trained; the curve's steps only grow, and it shows the restart; the
    // rows of the lost updates are kept beside it.
    let device = burn::tensor::Device::flex();
    let (_, state) = load::<MlpActorCritic>(&dir.join("out"), &device).unwrap();
    assert_eq!(state.updates_done as u64, UPDATES_WITH_A_KILL);
    let curve = std::fs::read_to_string(dir.join("out/curve.csv")).unwrap();
    let column = |name: &str| curve.lines().next().unwrap().split(',').position(|c| c == name).unwrap();
    let (update, step, generation) = (column("update"), column("global_step"), column("learner_generation"));
    let rows: Vec<(u64, u64, u32)> = curve
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[update].parse().unwrap(), f[step].parse().unwrap(), f[generation].parse().unwrap())
        })
        .collect();
    assert!(rows.windows(2).all(|w| w[1].0 == w[0].0 + 1 && w[1].1 > w[0].1), "one row per update, in order");
    assert_eq!(rows.len() as u64, UPDATES_WITH_A_KILL);
    let restarted_at = rows.iter().position(|r| r.2 == 1).expect("rows of the second learner");
    assert!(restarted_at >= 50 && restarted_at % 50 == 0 && rows[..restarted_at].iter().all(|r| r.2 == 0));
    // The dead learner's rows beyond that checkpoint, if it made any (it may have died just after
    // writing one), are kept beside the curve, in order, and only they.
    let superseded: Vec<(u64, u64)> = std::fs::read_to_string(dir.join("out/curve.superseded.csv"))
        .unwrap_or_default()
        .lines()
        .filter(|l| !l.starts_with("update,"))
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[update].parse().unwrap(), f[step].parse().unwrap())
        })
        .collect();
    assert!(superseded.iter().all(|&(_, s)| s > from), "superseded rows at or before step {from}: {superseded:?}");
    assert!(superseded.windows(2).all(|w| w[1].0 == w[0].0 + 1), "superseded rows out of order: {superseded:?}");
    // The run's clock goes on over the restart, while the learner's own starts again; the
    // throughput log's clock and its chunk counters, cumulative over the run, never go back.
    let numbers = |text: &str, name: &str| -> Vec<f64> {
        let i = text.lines().next().unwrap().split(',').position(|c| c == name).unwrap_or_else(|| panic!("{name}"));
        text.lines().skip(1).filter_map(|l| l.split(',').nth(i)?.parse().ok()).collect()
    };
    let rising = |values: &[f64]| values.windows(2).all(|w| w[1] >= w[0]);
    let (run_wall, wall) = (numbers(&curve, "run_wall_s"), numbers(&curve, "wall_s"));
    assert!(rising(&run_wall), "curve.csv's run_wall_s goes back: {run_wall:?}");
    assert!(!rising(&wall), "the learner's own clock starts again with the new learner: {wall:?}");
    assert!(run_wall[restarted_at] > run_wall[restarted_at - 1] && run_wall.last() > wall.last());
    let throughput = std::fs::read_to_string(dir.join("out/throughput.csv")).unwrap();
    for name in ["run_wall_s", "chunks_stale", "chunks_rejected", "chunks_missing", "actor_restarts"] {
        assert!(rising(&numbers(&throughput, name)), "throughput.csv's {name} goes back");
    }
    assert!(!throughput.contains(",-0.0") && !curve.contains(",-0,"), "a negative zero in the files");
    crate::dashboard::assert_the_page_of_a_restarted_run(&dir.join("out"));
    assert_eq!(report["leftovers_before_clean"], Value::Array(vec![]), "{report:#}");
    assert_scope_clean(&run);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_minute_of_random_kills_and_stops_is_survived_and_leaves_nothing_behind() {
    let (_, dir) = unique("soak");
    let config = tiny_config(&dir, 1, 0);
    let out = dir.join("out");
    let soak = Joined::spawn(&[
        "soak",
        "--config",
        config.to_str().unwrap(),
        "--minutes",
        "1",
        "--warmup-s",
        "10",
        "--fault-interval-s",
        "8",
        "--seed",
        "7",
        "--out",
        out.to_str().unwrap(),
    ])
    .join(Duration::from_secs(240));
    let stderr = String::from_utf8_lossy(&soak.stderr).to_string();
    assert!(soak.status.success(), "the soak failed:\n{stderr}");
    // It trains until stopped, and says so rather than print a budget of 2^63 steps.
    assert!(stderr.contains("an unlimited budget") && !stderr.contains("922337"), "{stderr}");
    let report = json(&out.join("soak-report.json"));
    let faults = report["faults"].as_array().unwrap();
    assert!(faults.len() >= 4, "{report:#}");
    let kills = u(&report["kills"]);
    assert_eq!(kills + u(&report["stops"]), faults.len() as u64);
    // Every kill, and every stop the orchestrator took for a hang, was answered by a restart.
    let restarts = u(&report["actor_restarts"]) + u(&report["learner_restarts"]);
    assert!(restarts >= kills && restarts >= kills + u(&report["hung"]), "{report:#}");
    for fault in faults {
        // Ten seconds is the goal (the long soak of docs/runtime.md); a test on a loaded machine allows more.
        let back = fault["recovered_after_s"].as_f64().unwrap_or_else(|| panic!("never recovered: {fault}"));
        assert!(back <= 30.0, "{fault}");
    }
    assert!(u(&report["final_global_step"]) > 0, "{report:#}");
    assert_eq!(u(&report["shm_files_after"]), 0, "the run left files: {report:#}");
    let samples = std::fs::read_to_string(out.join("soak-samples.csv")).unwrap();
    assert!(samples.lines().filter(|l| l.contains(",orchestrator,")).count() >= 60, "one sample a second");
    assert!(std::fs::read_to_string(out.join("soak-report.md")).unwrap().contains("faults injected"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_live_runs_files_are_its_owners_alone_and_another_user_cannot_join() {
    use std::os::unix::fs::PermissionsExt;
    use std::os::unix::process::CommandExt;
    let (run, dir) = unique("private");
    let config = tiny_config(&dir, 100_000, 0);
    let child = train(&run, &dir, &config, "2");
    wait_for_updates(&run, &dir, 2);
    let scope = Scope::new(&run).unwrap();
    // A file may go between the listing and its check (iceoryx2 makes and removes some while a
    // run goes): one that is gone is open to nobody, so only those still there are checked.
    let mode = |path: &Path| match std::fs::metadata(path) {
        Ok(metadata) => Some(metadata.permissions().mode() & 0o777),
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => None,
        Err(error) => panic!("{}: {error}", path.display()),
    };
    let mut files = scope.leftovers();
    files.push(scope.root().with_extension("name"));
    let checked: Vec<(&PathBuf, u32)> = files.iter().filter_map(|file| Some((file, mode(file)?))).collect();
    assert!(checked.len() > 20, "every process's files: {files:?}");
    for (file, mode) in checked {
        assert_eq!(mode & 0o077, 0, "{} is open to others: {mode:o}", file.display());
    }
    for dir in [Path::new(link::ipc::SCOPES_ROOT), &scope.root()] {
        assert_eq!(mode(dir), Some(0o700), "{}", dir.display());
    }
    if nix::unistd::geteuid().is_root() {
        // Another user (nobody) can neither read a file of the run nor join it as an actor.
        let nobody = 65534;
        let read = Command::new("sh")
            .args(["-c", "for f; do cat \"$f\" > /dev/null 2>&1 && echo \"read $f\"; done; exit 0", "sh"])
            .args(&files)
            .uid(nobody)
            .gid(nobody)
            .output()
            .unwrap();
        assert!(read.status.success());
        assert_eq!(String::from_utf8_lossy(&read.stdout), "", "another user read files of the run");
        let joined = Command::new(quadtrack())
            .args(["actor", "--run", &run, "--config", config.to_str().unwrap(), "--id", "7", "--envs", "1"])
            .args(["--stage", "teacher"])
            .uid(nobody)
            .gid(nobody)
            .output()
            .unwrap();
        let said = String::from_utf8_lossy(&joined.stderr);
        assert!(!joined.status.success() && said.contains("creating a node failed"), "{said}");
    } else {
        eprintln!("not root: the test of another user's access is skipped (it needs to switch users)");
    }
    kill(Pid::from_raw(child.pid()), Signal::SIGTERM).unwrap();
    let out = child.join(Duration::from_secs(60));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report = json(&dir.join("out/runtime-summary.json"));
    assert_eq!(report["actor_processes"].as_array().unwrap().len(), 2, "nobody else joined: {report:#}");
    assert_scope_clean(&run);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_run_name_claimed_by_another_process_is_neither_started_nor_cleaned_until_released() {
    let (run, dir) = unique("claimed");
    let config = tiny_config(&dir, 3, 0);
    let scope = Scope::new(&run).unwrap();
    // As an orchestrator that has just started holds it, before any node of its run exists.
    let claim = scope.claim().unwrap().expect("nobody holds a new run's name");
    assert!(scope.claim().unwrap().is_none(), "a name is claimed once");
    let refused = train(&run, &dir, &config, "1").join(Duration::from_secs(60));
    let said = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && said.contains("is already running"), "{said}");
    let cleaned = Command::new(quadtrack()).args(["clean", "--run", &run]).output().unwrap();
    let said = String::from_utf8_lossy(&cleaned.stderr);
    assert!(cleaned.status.success() && said.contains("left alone"), "{said}");
    assert!(scope.claim_file().exists(), "the claim stays while held");
    drop(claim);
    assert!(!scope.claim_file().exists(), "a released claim leaves no file");
    let trained = train(&run, &dir, &config, "1").join(Duration::from_secs(60));
    assert!(trained.status.success(), "{}", String::from_utf8_lossy(&trained.stderr));
    assert_scope_clean(&run);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn two_runs_train_side_by_side_unseen_by_each_other_and_a_name_in_use_is_refused() {
    let (run_a, dir_a) = unique("side-a");
    let (run_b, dir_b) = unique("side-b");
    // Long enough (seconds) that the first run is still going when the third one tries its name.
    let updates = 2000;
    let (config_a, config_b) = (tiny_config(&dir_a, updates, 0), tiny_config(&dir_b, updates, 0));
    let a = train(&run_a, &dir_a, &config_a, "2");
    let b = train(&run_b, &dir_b, &config_b, "2");
    // While both run, a third run under the first one's name is refused.
    drop(monitor_once_started(&run_a, &dir_a));
    let (_, dir_c) = unique("side-c");
    let same_name = train(&run_a, &dir_c, &config_a, "1").join(Duration::from_secs(60));
    let said = String::from_utf8_lossy(&same_name.stderr);
    assert!(!same_name.status.success() && said.contains("is already running"), "{said}");
    for (out, dir, run) in [(a, &dir_a, &run_a), (b, &dir_b, &run_b)] {
        let out = out.join(Duration::from_secs(180));
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        // Every chunk each learner received was its own actors': their sequence numbers have no
        // gap, their sum is what its two actors sent, and it heard of no other process.
        let report = json(&dir.join("out/runtime-summary.json"));
        let learner = &report["learner"];
        assert_eq!(u(&learner["updates"]), updates, "{report:#}");
        assert_eq!((u(&learner["chunks_missing"]), u(&learner["chunks_rejected"])), (0, 0), "{report:#}");
        let actors = report["actor_processes"].as_array().unwrap();
        assert_eq!(actors.len(), 2, "{report:#}");
        let sent: u64 = actors.iter().map(|a| u(&a["chunks_sent"])).sum();
        let counted = u(&learner["chunks_received"]) + u(&learner["chunks_stale"]) + u(&learner["chunks_unused"]);
        assert_eq!(sent, counted, "{report:#}");
        assert_eq!(u(&learner["global_step"]), updates * 8 * 16, "exactly its own batches: {report:#}");
        assert_scope_clean(run);
    }
    for dir in [dir_a, dir_b, dir_c] {
        std::fs::remove_dir_all(dir).unwrap();
    }
}

/// Whether process `pid` is gone (reaped, or a zombie nobody has reaped yet).
fn gone(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // The state follows the command name in parentheses.
        Ok(stat) => stat.rsplit_once(") ").is_some_and(|(_, rest)| rest.starts_with('Z')),
        Err(_) => true,
    }
}

#[test]
fn when_the_orchestrator_is_killed_its_children_stop_and_the_run_resumes() {
    let (run, dir) = unique("orchestrator-killed");
    let config = tiny_config(&dir, 100_000, 0);
    let child = train(&run, &dir, &config, "2");
    let start = Instant::now();
    let mut monitor = monitor_once_started(&run, &dir);
    let mut pids = std::collections::BTreeMap::new();
    loop {
        assert!(start.elapsed() < Duration::from_secs(60), "no update, or not every process beat: {pids:?}");
        let poll = monitor.poll().unwrap();
        for beat in &poll.heartbeats {
            pids.insert((beat.role, beat.id), beat.pid);
        }
        if pids.len() == 3 && poll.learner_metrics.iter().any(|m| m.updates >= 2) {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    drop(monitor);
    kill(Pid::from_raw(child.pid()), Signal::SIGKILL).unwrap();
    let killed = Instant::now();
    let out = child.join(Duration::from_secs(10));
    assert!(!out.status.success());
    while !pids.values().all(|&pid| gone(pid)) {
        assert!(killed.elapsed() < Duration::from_secs(10), "children still running: {pids:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
    eprintln!("every child stopped {:.1} s after the orchestrator was killed", killed.elapsed().as_secs_f64());

    // The learner saved its checkpoint on the way out; `quadtrack clean` removes the rest.
    let out_dir = dir.join("out");
    let (_, state) = load::<MlpActorCritic>(&out_dir, &burn::tensor::Device::flex()).unwrap();
    assert!(state.updates_done >= 2, "the checkpoint holds the updates done: {}", state.updates_done);
    let cleaned = Command::new(quadtrack()).args(["clean", "--run", &run]).output().unwrap();
    assert!(cleaned.status.success(), "{}", String::from_utf8_lossy(&cleaned.stderr));
    assert_scope_clean(&run);

    // The run continues from its step counter, appending to its curve.
    let resumed_updates = state.updates_done as u64 + 3;
    let total = (resumed_updates * 8 * 16).to_string();
    let resumed = Joined::spawn(&[
        "train",
        "--run",
        &format!("{run}-resumed"),
        "--resume",
        out_dir.to_str().unwrap(),
        "--total-timesteps",
        &total,
    ])
    .join(Duration::from_secs(120));
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    let (_, state) = load::<MlpActorCritic>(&out_dir, &burn::tensor::Device::flex()).unwrap();
    assert_eq!(state.updates_done as u64, resumed_updates);
    let curve = std::fs::read_to_string(out_dir.join("curve.csv")).unwrap();
    let updates: Vec<u64> = curve.lines().skip(1).map(|l| l.split(',').next().unwrap().parse().unwrap()).collect();
    assert!(updates.windows(2).all(|w| w[1] == w[0] + 1), "one row per update, in order: {updates:?}");
    assert_eq!(updates.last(), Some(&resumed_updates));
    assert_scope_clean(&format!("{run}-resumed"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Updates of the runtime student test.
const STUDENT_UPDATES: u64 = 10;

#[test]
fn the_student_stage_runs_over_the_runtime_with_a_teacher() {
    let (run, dir) = unique("student");
    let config_path = tiny_config(&dir, STUDENT_UPDATES, 0);
    // A learner slower than the actors, as the CNN's is.
    let mut config = TrainConfig::read(&config_path).unwrap();
    config.ppo.update_epochs = 16;
    std::fs::write(&config_path, toml::to_string(&config).unwrap()).unwrap();
    // An untrained teacher is enough to exercise the ε-mixing and the teacher's actions in the
    // chunks (the default student, DAgger, learns from them).
    let teacher_dir = dir.join("teacher");
    let device = burn::tensor::Device::flex().autodiff();
    let mut teacher = RunState::<MlpActorCritic>::init(&config, &device).unwrap();
    // A reward scale of its own, which the student must take over and keep.
    teacher.return_rms = nets::normalize::RunningMeanStd { mean: vec![-1.5], var: vec![6.25], count: 4096.0 };
    save(&teacher_dir, &config, &teacher).unwrap();
    let out = dir.join("out");
    let child = Joined::spawn(&[
        "train",
        "--stage",
        "student",
        "--teacher",
        teacher_dir.to_str().unwrap(),
        "--run",
        &run,
        "--config",
        config_path.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--actors",
        "2",
    ]);
    let output = child.join(Duration::from_secs(180));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "the student run failed:\n{stderr}");
    let report = json(&out.join("runtime-summary.json"));
    let learner = &report["learner"];
    assert_eq!(u(&learner["updates"]), STUDENT_UPDATES, "{report:#}");
    assert_eq!(u(&learner["chunks_rejected"]), 0, "{report:#}");
    let waited = report["learner_wait_fraction"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&waited), "the share of time the learner waited: {waited}");
    let sent: u64 = report["actor_processes"].as_array().unwrap().iter().map(|a| u(&a["chunks_sent"])).sum();
    let accounted = u(&learner["chunks_received"]) + u(&learner["chunks_stale"]) + u(&learner["chunks_unused"]);
    assert_eq!(sent, accounted, "{report:#}");
    assert_scope_clean(&run);
    let (_, state) = load::<CnnActorCritic>(&out, &burn::tensor::Device::flex()).unwrap();
    assert_eq!(state.updates_done as u64, STUDENT_UPDATES);
    assert_eq!(state.return_rms, teacher.return_rms, "the student keeps its teacher's reward scale");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_student_without_a_config_takes_its_teachers_world_with_a_students_budget_and_settings() {
    // A teacher trained with a budget, epochs, a scene and a [student] table of its own.
    let mut teacher = TrainConfig::default();
    (teacher.ppo.total_timesteps, teacher.ppo.update_epochs, teacher.ppo.learning_rate) = (40_000_000, 5, 1e-4);
    teacher.sim.obstacles.count = 7;
    teacher.student.eps_start = 0.9;
    let student = teacher.clone().for_student();
    assert_eq!(student.ppo.total_timesteps, nets::config::STUDENT_TOTAL_TIMESTEPS);
    assert_eq!(student.ppo.update_epochs, nets::config::STUDENT_UPDATE_EPOCHS);
    assert_eq!(student.student, nets::config::StudentConfig::default());
    assert_eq!((student.ppo.learning_rate, &student.sim, &student.model), (1e-4, &teacher.sim, &teacher.model));
    student.validate().unwrap();
}

/// Runs `quadtrack ARGS`, which must fail within a minute without a panic, and returns what it
/// wrote to stderr.
pub(crate) fn refused(args: &[&str]) -> String {
    let out = Joined::spawn(args).join(Duration::from_secs(60));
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "quadtrack {args:?} should fail");
    assert!(!stderr.contains("panicked"), "{stderr}");
    stderr
}

/// `quadtrack ARGS` fails with a one-line message containing `expected`, and starts nothing.
fn check_refused(args: &[&str], expected: &str) {
    let stderr = refused(args);
    assert!(stderr.contains(expected), "quadtrack {args:?}: expected {expected:?} in:\n{stderr}");
}

#[test]
fn bad_runtime_arguments_are_refused_with_the_reason() {
    let (_, dir) = unique("bad-arguments");
    let missing = dir.join("missing.toml");
    let mut config = TrainConfig::default();
    config.ppo.num_envs = 2;
    let few_envs = dir.join("few-envs.toml");
    std::fs::write(&few_envs, toml::to_string(&config).unwrap()).unwrap();
    let out = dir.join("out");
    let out = out.to_str().unwrap();
    check_refused(&["train", "--actors", "0", "--out", out], "--actors");
    check_refused(&["train", "--actors", "65", "--out", out], "--actors");
    check_refused(&["train", "--run", "bad name!", "--out", out], "run name \"bad name!\" is not valid");
    check_refused(&["train", "--config", missing.to_str().unwrap(), "--out", out], "cannot read config");
    check_refused(
        &["train", "--config", few_envs.to_str().unwrap(), "--actors", "3", "--out", out],
        "ppo.num_envs = 2 cannot be split over 3 actors",
    );
    check_refused(&["train", "--stage", "student", "--out", out], "needs --teacher DIR");
    check_refused(&["clean", "--run", "a/b"], "run name \"a/b\" is not valid");
    std::fs::remove_dir_all(&dir).unwrap();
}
