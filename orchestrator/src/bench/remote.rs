//! `quadtrack bench scaling --remote`: what an actor on another host delivers and costs. The
//! other host is a network namespace joined to this one by a veth pair (as root); its actor is
//! a `quadtrack actors --connect` there, reaching the run's router on this side over TCP. The
//! same teacher runs as `bench scaling`'s, each with two actors and 64 environments in all:
//! both local, or one local and one remote (32 environments each either way); collect-only with
//! the link unlimited and limited (tc's token bucket) to 10 and 1 Gbit/s, and full training.
//! Each figure is the best of a few runs' steady rates; within a run, each actor's share is its
//! share of the run's environment steps.

use std::path::Path;

use anyhow::Context;
use link::wire::{ROLLOUT_HEADER_BYTES, RolloutLayout};
use nets::{Stage, TrainConfig};
use serde::Serialize;

use super::{GoalRow, goal_rows};
use crate::console::View;
use crate::launch::{LaunchOptions, launch};
use crate::machine::Machine;
use crate::netns::{End, Namespace, limit_rate, veth};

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

/// The figures of `bench scaling --remote`.
#[derive(Debug, Clone, Serialize)]
pub struct RemoteReport {
    /// Where it ran.
    pub machine: Machine,
    /// Runs per figure; the best counts.
    pub repeats: usize,
    /// Bytes on the network per environment step: teacher and student chunks (the default
    /// configs' shapes, header included).
    pub bytes_per_step: (f64, f64),
    /// Mbit/s a remote actor needs per 10k env steps/s: teacher and student.
    pub mbit_per_10k_steps: (f64, f64),
    /// Collect-only, 2 local actors: env steps/s and each actor's.
    pub collect_local_steps_per_s: f64,
    /// Collect-only, one local and one remote actor, per link.
    pub collect_mixed: Vec<MixedRun>,
    /// The unlimited link's remote actor over a local actor of the all-local run.
    pub remote_over_local_actor: f64,
    /// Training, 2 local actors.
    pub train_local_steps_per_s: f64,
    /// Training, one local and one remote actor.
    pub train_mixed_steps_per_s: f64,
    /// Their ratio.
    pub train_mixed_over_local: f64,
}

impl RemoteReport {
    /// The table printed by the command.
    pub fn table(&self) -> String {
        let mut out = format!(
            "quadtrack bench scaling --remote on {}\nthe remote host: a network namespace across a veth pair; 2 actors, 64 envs in all; best of {} runs\n\n",
            self.machine, self.repeats
        );
        out += &format!(
            "bytes per env step: teacher {:.0}, student {:.0}; per 10k env steps/s: teacher {:.0} Mbit/s, student {:.0} Mbit/s\n\n",
            self.bytes_per_step.0, self.bytes_per_step.1, self.mbit_per_10k_steps.0, self.mbit_per_10k_steps.1
        );
        out += &format!("{:<36} {:>12} {:>12} {:>12}\n", "collect-only", "steps/s", "local actor", "remote actor");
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
        out += &format!(
            "\ntraining: 2 local {} steps/s, 1 local + 1 remote {} steps/s\n\n",
            super::fmt_rate(self.train_local_steps_per_s),
            super::fmt_rate(self.train_mixed_steps_per_s)
        );
        let rows: [GoalRow; 2] = [
            (
                "remote_over_local_actor",
                format!("{:.0}%", 100.0 * self.remote_over_local_actor),
                ">= 90%",
                self.remote_over_local_actor >= 0.9,
            ),
            (
                "train_half_remote_over_local",
                format!("{:.0}%", 100.0 * self.train_mixed_over_local),
                ">= 95% (unchanged)",
                self.train_mixed_over_local >= 0.95,
            ),
        ];
        out + &goal_rows(&rows)
    }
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
        if let Some(why) = crate::netns::unavailable() {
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

/// One run with 2 actors: both local (`other` None), or one local and one on the other host.
/// Returns the run's steady rate and each actor's share of it (local, remote).
fn one_run(
    config: &TrainConfig,
    collect_only: bool,
    other: Option<&OtherHost>,
    dir: &Path,
    view: &View,
) -> anyhow::Result<(f64, f64, f64)> {
    let label = format!(
        "{}-{}",
        if collect_only { "collect" } else { "train" },
        if other.is_some() { "mixed" } else { "local" }
    );
    view.set_status(&[format!("teacher {label}")]);
    let out = dir.join(&label);
    let _ = std::fs::remove_dir_all(&out);
    let exe = std::env::current_exe().context("cannot find this executable")?;
    let port = 7450;
    let endpoint: link::net::Endpoint = format!("tcp/192.0.2.13:{port}").parse()?;
    let listen = other.map(|_| link::net::Router::listening(endpoint.clone(), None)).transpose()?;
    let options = LaunchOptions {
        run: format!("bench-remote-{}-{}", u8::from(collect_only), std::process::id()),
        exe: exe.clone(),
        out: out.clone(),
        actors: if other.is_some() { 1 } else { 2 },
        resume: false,
        report_every: std::time::Duration::from_secs(3600),
        display: crate::console::Display::Quiet,
        live: None,
        listen: listen.clone(),
        remote_actors: usize::from(other.is_some()),
        collect_only,
        stage: Stage::Teacher,
        teacher: None,
    };
    // The remote host waits for the run's router, which `launch` opens.
    let mut host = match other {
        Some(other) => Some(
            other
                .namespace
                .command(&exe)
                .args(["actors", "--connect", &endpoint.to_string(), "--actors", "1", "--host", "bench"])
                .args(["--out", &out.join("remote").display().to_string()])
                .stdin(std::process::Stdio::null())
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::null())
                .spawn()
                .context("cannot start the remote host's actors")?,
        ),
        None => None,
    };
    let report = launch(config, &options);
    if let Some(host) = host.as_mut() {
        let _ = host.wait();
    }
    let report = report?;
    let rate = super::scaling::steady_rate(&out.join("curve.csv"))?;
    let steps = |remote: bool| -> u64 {
        report.actor_processes.iter().filter(|m| (m.host > 0) == remote).map(|m| m.env_steps).sum()
    };
    let (local, remote) = (steps(false) as f64, steps(true) as f64);
    let share = |x: f64| rate * x / (local + remote).max(1.0);
    view.println(&format!(
        "teacher {label}: {rate:.0} env steps/s (local {:.0}, remote {:.0})",
        share(local),
        share(remote)
    ));
    view.advance();
    Ok((rate, share(local), share(remote)))
}

/// Runs the measurements: `updates` updates per training run (ten times as many collect-only),
/// the best of `repeats` runs per figure.
pub fn run(updates: usize, repeats: usize, quick: bool, dir: &Path) -> anyhow::Result<RemoteReport> {
    let other = OtherHost::make()?;
    let mut config = TrainConfig::default();
    config.ppo.update_epochs = 4;
    config.ppo.num_minibatches = 8;
    config.run.log_every = usize::MAX;
    config.ppo.num_envs = 64;
    let updates = if quick { updates.min(6) } else { updates };
    config.ppo.total_timesteps = (updates * config.batch_size()) as u64;
    let mut collect = config.clone();
    collect.ppo.total_timesteps *= 10;
    let repeats = repeats.max(1);
    let view = View::new("bench scaling --remote", (repeats * 6) as u64, "runs", 1);
    let best = |runs: &mut dyn FnMut() -> anyhow::Result<(f64, f64, f64)>| -> anyhow::Result<(f64, f64, f64)> {
        let mut best = (0.0, 0.0, 0.0);
        for _ in 0..repeats {
            let figures = runs()?;
            if figures.0 > best.0 {
                best = figures;
            }
        }
        Ok(best)
    };
    let collect_local = best(&mut || one_run(&collect, true, None, dir, &view))?;
    let mut collect_mixed = Vec::new();
    for (link, rate) in [("unlimited", None), ("10gbit", Some("10gbit")), ("1gbit", Some("1gbit"))] {
        limit_rate(Some(&other.namespace), &other.device, rate).map_err(anyhow::Error::msg)?;
        let (steps_per_s, local_steps_per_s, remote_steps_per_s) =
            best(&mut || one_run(&collect, true, Some(&other), dir, &view))?;
        collect_mixed.push(MixedRun { link: link.into(), steps_per_s, local_steps_per_s, remote_steps_per_s });
    }
    limit_rate(Some(&other.namespace), &other.device, None).map_err(anyhow::Error::msg)?;
    let train_local = best(&mut || one_run(&config, false, None, dir, &view))?;
    let train_mixed = best(&mut || one_run(&config, false, Some(&other), dir, &view))?;
    let bytes = (bytes_per_step(&config, Stage::Teacher), bytes_per_step(&config, Stage::Student));
    Ok(RemoteReport {
        machine: Machine::current(),
        repeats,
        bytes_per_step: bytes,
        mbit_per_10k_steps: (bytes.0 * 1e4 * 8.0 / 1e6, bytes.1 * 1e4 * 8.0 / 1e6),
        collect_local_steps_per_s: collect_local.0,
        remote_over_local_actor: collect_mixed[0].remote_steps_per_s / (collect_local.0 / 2.0),
        collect_mixed,
        train_local_steps_per_s: train_local.0,
        train_mixed_steps_per_s: train_mixed.0,
        train_mixed_over_local: train_mixed.0 / train_local.0,
    })
}
