//! `quadtrack bench scaling --remote`: what an actor on another host delivers and costs. The
//! other host is a network namespace joined to this one by a veth pair (as root); its actor is
//! a `quadtrack actors --connect` there, joining through the run's router on this side and
//! sending its chunks straight to the learner, over TCP. The same teacher runs as `bench
//! scaling`'s, every actor with 32 environments and one thread:
//! - one actor alone, local or remote, collect-only, alternating pair by pair: on a machine
//!   whose cores both "hosts" share, a lone actor (one pool thread and its main thread) leaves
//!   most of the other core to the learner's side and the transport, as an actor on a host of
//!   its own would (the goal's case);
//! - two actors, both local or one local and one remote: collect-only with the link unlimited
//!   and limited (tc's token bucket) to 10 and 1 Gbit/s, each figure the best of a few runs'
//!   steady rates, within a run each actor's share its share of the run's environment steps;
//!   and full training, in alternating pairs (both local, then one remote), whose median ratio
//!   is the training goal's figure. Here the actors, the learner, the router and zenoh's
//!   threads share the machine's cores, which separate hosts would not.
//!
//! Every run also reports the machine's CPU time per environment step (all its processes) and
//! the share of the run each side's actors waited for their turn; the report gives the share of
//! CPU time the hypervisor stole per pair and over the whole benchmark.

use std::path::Path;
use std::process::Child;
use std::time::{Duration, Instant};

use anyhow::Context;
use link::net::framing::ROLLOUT_HEADER_BYTES;
use link::wire::RolloutLayout;
use nets::{Stage, TrainConfig};
use nix::sys::signal::Signal;
use serde::Serialize;

use super::median;
use super::scaling::stolen_since;
use super::{GoalRow, goal_rows};
use crate::machine::Machine;
use crate::measure::netns::{End, Namespace, limit_rate, veth};
use crate::run::launch::{LaunchOptions, launch};
use crate::watch::console::View;
use crate::watch::procfs::CpuTimes;

/// One collect-only configuration of the link, with one local and one remote actor.
#[derive(Debug, Clone, Serialize)]
pub struct MixedRun {
    /// The link: "unlimited", "10gbit" or "1gbit".
    pub link: String,
    /// Env steps/s of the run.
    pub steps_per_s: f64,
    /// Of the local actor.
    pub local_steps_per_s: f64,
    /// Of the remote actor.
    pub remote_steps_per_s: f64,
}

/// One actor alone in a collect-only run, on this host or the other, alternating pair by pair.
#[derive(Debug, Clone, Serialize)]
pub struct LoneActor {
    /// Env steps/s of each run with the actor on this host, in order.
    pub local_steps_per_s: Vec<f64>,
    /// Of each run with it on the other host, in order.
    pub remote_steps_per_s: Vec<f64>,
    /// The machine's CPU microseconds per env step (every process), each local run.
    pub local_cpu_us_per_step: Vec<f64>,
    /// Of each remote run.
    pub remote_cpu_us_per_step: Vec<f64>,
    /// The share of each local run the actor waited for its turn (the learner had not yet
    /// taken its last chunk).
    pub local_waited: Vec<f64>,
    /// Of each remote run.
    pub remote_waited: Vec<f64>,
    /// The share of CPU time stolen during each pair.
    pub stolen_per_pair: Vec<f64>,
    /// The median over pairs of remote over local.
    pub median_ratio: f64,
}

/// Training runs in alternating pairs: both actors local, then one of them remote.
#[derive(Debug, Clone, Serialize)]
pub struct TrainingPairs {
    /// Env steps/s of each run with both actors on this host, in order.
    pub local_steps_per_s: Vec<f64>,
    /// Of each run with one of them on the other host, in order.
    pub mixed_steps_per_s: Vec<f64>,
    /// The share of CPU time stolen during each pair.
    pub stolen_per_pair: Vec<f64>,
    /// The median over pairs of mixed over local.
    pub median_ratio: f64,
}

/// The figures of `bench scaling --remote`.
#[derive(Debug, Clone, Serialize)]
pub struct RemoteReport {
    /// Where it ran.
    pub machine: Machine,
    /// Runs per figure (pairs for the lone actor).
    pub repeats: usize,
    /// Bytes on the network per environment step: teacher and student chunks (the default
    /// configs' shapes, header included).
    pub bytes_per_step: (f64, f64),
    /// Mbit/s a remote actor needs per 10k env steps/s: teacher and student.
    pub mbit_per_10k_steps: (f64, f64),
    /// One actor alone, local against remote.
    pub lone_actor: LoneActor,
    /// Collect-only, 2 local actors: env steps/s.
    pub collect_local_steps_per_s: f64,
    /// Collect-only, one local and one remote actor, per link.
    pub collect_mixed: Vec<MixedRun>,
    /// The unlimited link's remote actor over a local actor of the all-local run.
    pub remote_over_local_actor: f64,
    /// The unlimited link's remote actor over the local actor beside it.
    pub remote_over_local_peer: f64,
    /// Training, 2 local actors against one local and one remote.
    pub training: TrainingPairs,
    /// The share of CPU time stolen over the whole benchmark.
    pub stolen: f64,
}

impl RemoteReport {
    /// The table printed by the command.
    pub fn table(&self) -> String {
        let mut out = format!(
            "quadtrack bench scaling --remote on {}\nthe remote host: a network namespace across a veth pair; 32 envs and 1 thread per actor; {:.0}% of the CPU time stolen\n\n",
            self.machine,
            100.0 * self.stolen
        );
        out += &format!(
            "bytes per env step: teacher {:.0}, student {:.0}; per 10k env steps/s: teacher {:.0} Mbit/s, student {:.0} Mbit/s\n\n",
            self.bytes_per_step.0, self.bytes_per_step.1, self.mbit_per_10k_steps.0, self.mbit_per_10k_steps.1
        );
        let lone = &self.lone_actor;
        out += &format!(
            "one actor alone, collect-only, {} alternating pairs: steps/s (machine CPU us per step, share of the run the actor waited for its turn), remote/local, % stolen\n",
            lone.local_steps_per_s.len()
        );
        for i in 0..lone.local_steps_per_s.len() {
            out += &format!(
                "  local {:>9} ({:.1} us, {:>2.0}%)  remote {:>9} ({:.1} us, {:>2.0}%)  {:>5.1}%  {:.0}%\n",
                super::fmt_rate(lone.local_steps_per_s[i]),
                lone.local_cpu_us_per_step[i],
                100.0 * lone.local_waited[i],
                super::fmt_rate(lone.remote_steps_per_s[i]),
                lone.remote_cpu_us_per_step[i],
                100.0 * lone.remote_waited[i],
                100.0 * lone.remote_steps_per_s[i] / lone.local_steps_per_s[i],
                100.0 * lone.stolen_per_pair[i]
            );
        }
        out += &format!(
            "\ntwo actors on the shared cores, best of {} runs\n{:<36} {:>12} {:>12} {:>12}\n",
            self.repeats, "collect-only", "steps/s", "local actor", "remote actor"
        );
        out += &format!(
            "{:<36} {:>12} {:>12} {:>12}\n",
            "2 local",
            super::fmt_rate(self.collect_local_steps_per_s),
            super::fmt_rate(self.collect_local_steps_per_s / 2.0),
            ""
        );
        for run in &self.collect_mixed {
            out += &format!(
                "{:<36} {:>12} {:>12} {:>12}\n",
                format!("1 local + 1 remote, {}", run.link),
                super::fmt_rate(run.steps_per_s),
                super::fmt_rate(run.local_steps_per_s),
                super::fmt_rate(run.remote_steps_per_s)
            );
        }
        let training = &self.training;
        out += &format!(
            "\ntraining, {} alternating pairs: steps/s with 2 local actors, with 1 local + 1 remote, mixed/local, % stolen\n",
            training.local_steps_per_s.len()
        );
        for i in 0..training.local_steps_per_s.len() {
            out += &format!(
                "  2 local {:>9}  1 + 1 remote {:>9}  {:>5.1}%  {:.0}%\n",
                super::fmt_rate(training.local_steps_per_s[i]),
                super::fmt_rate(training.mixed_steps_per_s[i]),
                100.0 * training.mixed_steps_per_s[i] / training.local_steps_per_s[i],
                100.0 * training.stolen_per_pair[i]
            );
        }
        out += "\n";
        let rows: [GoalRow; 4] = [
            (
                "lone_remote_over_local",
                format!("{:.0}%", 100.0 * lone.median_ratio),
                ">= 90%",
                lone.median_ratio >= 0.9,
            ),
            ("shared_remote_over_local_peer", format!("{:.0}%", 100.0 * self.remote_over_local_peer), "", true),
            ("shared_remote_over_local_actor", format!("{:.0}%", 100.0 * self.remote_over_local_actor), "", true),
            (
                "train_half_remote_over_local",
                format!("{:.0}%", 100.0 * training.median_ratio),
                ">= 95% (unchanged)",
                training.median_ratio >= 0.95,
            ),
        ];
        out + &goal_rows(&rows)
    }
}

/// The median over alternating pairs of `over[i] / under[i]`.
fn median_ratio(over: &[f64], under: &[f64]) -> f64 {
    let ratios: Vec<f64> = over.iter().zip(under).map(|(over, under)| over / under).collect();
    median(&ratios)
}

/// Bytes a chunk of `stage` puts on the network per environment step, in `config`'s shape.
fn bytes_per_step(config: &TrainConfig, stage: Stage) -> f64 {
    let pixels = (config.sim.camera.width_px * config.sim.camera.height_px) as usize;
    let layout = RolloutLayout::new(stage, config.ppo.num_steps, 32, pixels);
    (layout.len() * 4 + ROLLOUT_HEADER_BYTES) as f64 / layout.samples() as f64
}

/// The other host: a namespace joined to this one by a veth pair, 192.0.2.13 here, .14 there.
struct OtherHost {
    namespace: Namespace,
    device: String,
}

impl OtherHost {
    fn make() -> anyhow::Result<OtherHost> {
        if let Some(why) = crate::measure::netns::unavailable() {
            anyhow::bail!("bench scaling --remote needs network namespaces: {why}");
        }
        let tag = format!("qts{}", std::process::id() % 100_000);
        let namespace = Namespace::create(&tag).map_err(anyhow::Error::msg)?;
        let device = format!("{tag}n");
        veth(
            &End { namespace: None, device: format!("{tag}h"), address: "192.0.2.13/30" },
            &End { namespace: Some(&namespace), device: device.clone(), address: "192.0.2.14/30" },
        )
        .map_err(anyhow::Error::msg)?;
        Ok(OtherHost { namespace, device })
    }
}

/// Where a run's actors are: how many on this host, how many on the other.
#[derive(Debug, Clone, Copy)]
struct Placement {
    local: usize,
    remote: usize,
}

impl Placement {
    fn label(self) -> String {
        match (self.local, self.remote) {
            (_, 0) => format!("{}-local", self.local),
            (0, _) => format!("{}-remote", self.remote),
            _ => format!("{}-local-{}-remote", self.local, self.remote),
        }
    }
}

/// What one run measured.
#[derive(Debug, Clone, Copy, Default)]
struct RunFigures {
    /// The run's steady rate, env steps/s.
    rate: f64,
    /// The local actors' share of it.
    local: f64,
    /// The remote actors' share of it.
    remote: f64,
    /// The machine's CPU microseconds per env step over the whole run, start-up included.
    cpu_us_per_step: f64,
    /// The share of the run the local actors waited for their turn (mean over them; 0 without).
    local_waited: f64,
    /// The same of the remote actors.
    remote_waited: f64,
}

/// One run of `config` with its actors placed as `placement` says, 32 environments each.
fn one_run(
    config: &TrainConfig,
    collect_only: bool,
    placement: Placement,
    other: &OtherHost,
    dir: &Path,
    view: &View,
) -> anyhow::Result<RunFigures> {
    let label = format!("{}-{}", if collect_only { "collect" } else { "train" }, placement.label());
    view.set_status(&[format!("teacher {label}")]);
    let out = dir.join(&label);
    let _ = std::fs::remove_dir_all(&out);
    let exe = std::env::current_exe().context("cannot find this executable")?;
    let port = 7450;
    let endpoint: link::net::Endpoint = format!("tcp/192.0.2.13:{port}").parse()?;
    let remote = placement.remote > 0;
    let listen = remote.then(|| link::net::Router::listening(endpoint.clone(), None)).transpose()?;
    let mut config = config.clone();
    config.ppo.num_envs = 32 * (placement.local + placement.remote);
    let options = LaunchOptions {
        run: format!("br-{label}-{}", std::process::id()),
        exe: exe.clone(),
        out: out.clone(),
        actors: placement.local,
        resume: false,
        report_every: std::time::Duration::from_secs(3600),
        display: crate::watch::console::Display::Quiet,
        live: None,
        listen: listen.clone(),
        remote_actors: placement.remote,
        collect_only,
        stage: Stage::Teacher,
        teacher: None,
    };
    let cpu_before = CpuTimes::now();
    // The remote host waits for the run's router, which `launch` opens.
    let mut host = if remote {
        let host = other
            .namespace
            .command(&exe)
            .args(["actors", "--connect", &endpoint.to_string(), "--host", "bench"])
            .args(["--actors", &placement.remote.to_string()])
            .args(["--out", &out.join("remote").display().to_string()])
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .context("cannot start the remote host's actors")?;
        Some(host)
    } else {
        None
    };
    let report = launch(&config, &options);
    if let Some(host) = host.as_mut() {
        end_host(host)?;
    }
    let report = report?;
    let cpu_s = match (cpu_before, CpuTimes::now()) {
        (Some(before), Some(after)) => after.busy_s_since(&before),
        _ => f64::NAN,
    };
    let rate = super::scaling::steady_rate(&out.join("curve.csv"))?;
    let steps = |remote: bool| -> u64 {
        report.actor_processes.iter().filter(|m| (m.host > 0) == remote).map(|m| m.env_steps).sum()
    };
    let waited = |remote: bool| -> f64 {
        let actors: Vec<_> = report.actor_processes.iter().filter(|m| (m.host > 0) == remote).collect();
        let waited_s = actors.iter().map(|m| m.waited_for_turn_us as f64 / 1e6).sum::<f64>();
        if actors.is_empty() { 0.0 } else { waited_s / (report.wall_s * actors.len() as f64) }
    };
    let (local, remote) = (steps(false) as f64, steps(true) as f64);
    let share = |x: f64| rate * x / (local + remote).max(1.0);
    let figures = RunFigures {
        rate,
        local: share(local),
        remote: share(remote),
        cpu_us_per_step: cpu_s * 1e6 / (local + remote).max(1.0),
        local_waited: waited(false),
        remote_waited: waited(true),
    };
    view.println(&format!(
        "teacher {label}: {rate:.0} env steps/s (local {:.0}, remote {:.0}), {:.1} us of CPU per step, waiting for their turn {:.0}% (local) {:.0}% (remote)",
        figures.local,
        figures.remote,
        figures.cpu_us_per_step,
        100.0 * figures.local_waited,
        100.0 * figures.remote_waited
    ));
    view.advance();
    Ok(figures)
}

/// How long the remote host's `quadtrack actors` may take to end by itself once the run has, and
/// then to end once asked.
const HOST_GRACE: Duration = Duration::from_secs(10);

/// Waits for the remote host's `quadtrack actors` to end, as it does once it has seen the run's
/// final weights. One that has not within [`HOST_GRACE`] never will (the run was stopped or
/// failed before the host joined it), nor one of a benchmark asked to stop: it gets SIGTERM,
/// which it handles as a Ctrl-C (its actors stop and it cleans up), and SIGKILL if that does not
/// end it either.
fn end_host(host: &mut Child) -> anyhow::Result<()> {
    let signals = [None, Some(Signal::SIGTERM), Some(Signal::SIGKILL)];
    let first = usize::from(link::ipc::stop_requested());
    for signal in signals.into_iter().skip(first) {
        if let Some(signal) = signal {
            crate::run::spawn::signal(host, signal);
        }
        let deadline = Instant::now() + HOST_GRACE;
        while Instant::now() < deadline {
            if host.try_wait().context("waiting for the remote host")?.is_some() {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    host.wait().context("waiting for the remote host")?;
    Ok(())
}

/// Runs the measurements: `updates` updates per training run (ten times as many collect-only),
/// the best of `repeats` runs per two-actor figure, `repeats` pairs for the lone actor.
pub fn run(updates: usize, repeats: usize, quick: bool, dir: &Path) -> anyhow::Result<RemoteReport> {
    let started = CpuTimes::now();
    let other = OtherHost::make()?;
    let mut config = TrainConfig::default();
    config.ppo.update_epochs = 4;
    config.ppo.num_minibatches = 8;
    config.run.log_every = usize::MAX;
    // One thread per actor in every run: the share the all-local run's two actors get of two
    // cores, and no actor with more threads than its host could give it here.
    config.runtime.actor_threads = 1;
    let updates = if quick { updates.min(6) } else { updates };
    // 4096 env steps per update, whatever the actors' count.
    config.ppo.total_timesteps = (updates * 4096) as u64;
    let mut collect = config.clone();
    collect.ppo.total_timesteps *= 10;
    let repeats = repeats.max(1);
    let view = View::new("bench scaling --remote", (repeats * 8) as u64, "runs", 1);
    let run = |config: &TrainConfig, collect_only: bool, local: usize, remote: usize| {
        one_run(config, collect_only, Placement { local, remote }, &other, dir, &view)
    };

    // Alternating, so that a change in the machine's speed falls on both sides of a pair.
    let mut lone = LoneActor {
        local_steps_per_s: Vec::new(),
        remote_steps_per_s: Vec::new(),
        local_cpu_us_per_step: Vec::new(),
        remote_cpu_us_per_step: Vec::new(),
        local_waited: Vec::new(),
        remote_waited: Vec::new(),
        stolen_per_pair: Vec::new(),
        median_ratio: f64::NAN,
    };
    for _ in 0..repeats {
        let pair_start = CpuTimes::now();
        let local = run(&collect, true, 1, 0)?;
        let remote = run(&collect, true, 0, 1)?;
        lone.local_steps_per_s.push(local.rate);
        lone.remote_steps_per_s.push(remote.rate);
        lone.local_cpu_us_per_step.push(local.cpu_us_per_step);
        lone.remote_cpu_us_per_step.push(remote.cpu_us_per_step);
        lone.local_waited.push(local.local_waited);
        lone.remote_waited.push(remote.remote_waited);
        lone.stolen_per_pair.push(stolen_since(pair_start));
    }
    lone.median_ratio = median_ratio(&lone.remote_steps_per_s, &lone.local_steps_per_s);

    let best = |runs: &mut dyn FnMut() -> anyhow::Result<RunFigures>| -> anyhow::Result<RunFigures> {
        let mut best = RunFigures::default();
        for _ in 0..repeats {
            let figures = runs()?;
            if figures.rate > best.rate {
                best = figures;
            }
        }
        Ok(best)
    };
    let collect_local = best(&mut || run(&collect, true, 2, 0))?;
    let mut collect_mixed = Vec::new();
    for (link, rate) in [("unlimited", None), ("10gbit", Some("10gbit")), ("1gbit", Some("1gbit"))] {
        limit_rate(Some(&other.namespace), &other.device, rate).map_err(anyhow::Error::msg)?;
        let figures = best(&mut || run(&collect, true, 1, 1))?;
        collect_mixed.push(MixedRun {
            link: link.into(),
            steps_per_s: figures.rate,
            local_steps_per_s: figures.local,
            remote_steps_per_s: figures.remote,
        });
    }
    limit_rate(Some(&other.namespace), &other.device, None).map_err(anyhow::Error::msg)?;
    let mut training = TrainingPairs {
        local_steps_per_s: Vec::new(),
        mixed_steps_per_s: Vec::new(),
        stolen_per_pair: Vec::new(),
        median_ratio: f64::NAN,
    };
    for _ in 0..repeats {
        let pair_start = CpuTimes::now();
        training.local_steps_per_s.push(run(&config, false, 2, 0)?.rate);
        training.mixed_steps_per_s.push(run(&config, false, 1, 1)?.rate);
        training.stolen_per_pair.push(stolen_since(pair_start));
    }
    training.median_ratio = median_ratio(&training.mixed_steps_per_s, &training.local_steps_per_s);
    let bytes = (bytes_per_step(&config, Stage::Teacher), bytes_per_step(&config, Stage::Student));
    let unlimited = &collect_mixed[0];
    Ok(RemoteReport {
        machine: Machine::current(),
        repeats,
        bytes_per_step: bytes,
        mbit_per_10k_steps: (bytes.0 * 1e4 * 8.0 / 1e6, bytes.1 * 1e4 * 8.0 / 1e6),
        lone_actor: lone,
        collect_local_steps_per_s: collect_local.rate,
        remote_over_local_actor: unlimited.remote_steps_per_s / (collect_local.rate / 2.0),
        remote_over_local_peer: unlimited.remote_steps_per_s / unlimited.local_steps_per_s,
        collect_mixed,
        training,
        stolen: stolen_since(started),
    })
}
