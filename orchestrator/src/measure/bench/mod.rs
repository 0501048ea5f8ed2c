//! Benchmarks: each prints the machine, its baseline and ratios, and can write JSON.

use std::path::PathBuf;

use ::sim::{SimConfig, TomlConfig};
use clap::Subcommand;
use nets::Stage;

use crate::files::emit_report;

/// The learner benchmark.
pub mod learner;
/// This CPU's FMA peak, which the learner benchmark's figures are given a share of.
pub mod peak;
/// The simulator benchmark.
pub mod sim;

/// An IPC benchmark: shared memory against memcpy and bincode over a Unix socket.
pub mod ipc;
/// The scaling benchmark's remote section: actors on another host over zenoh.
pub mod remote;
/// A scaling benchmark: throughput with 1, 2 and 4 actor processes.
pub mod scaling;

/// The benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Learner throughput: training steps and inference of both networks, optionally against PyTorch.
    Learner {
        /// Also write the figures to this JSON file.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Run each measurement for a fraction of the time (noisier; for smoke tests).
        #[arg(long)]
        quick: bool,
        /// Also run the PyTorch peer (needs python3 with torch) and print the ratios.
        #[arg(long)]
        vs_pytorch: bool,
        /// The PyTorch peer script (the benchmark's PyTorch side, kept outside the repository).
        #[arg(long, requires = "vs_pytorch")]
        peer: Option<PathBuf>,
        /// The Python interpreter that runs the peer: one of an environment with torch installed
        /// (the benchmark's own, never the tests'; see docs/benchmarks.md).
        #[arg(long, default_value = "python3")]
        python: PathBuf,
    },
    /// The rollout transport (iceoryx2) against memcpy and bincode over a Unix socket, and the
    /// weights broadcast.
    Ipc {
        /// Also write the figures to this JSON file.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Fewer repetitions (noisier; for smoke tests).
        #[arg(long)]
        quick: bool,
        /// Bytes per rollout message.
        #[arg(long, default_value_t = 4 << 20, value_parser = clap::value_parser!(u64).range(4096..=(1 << 30)))]
        message_bytes: u64,
        /// Actors receiving the weights.
        #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=64))]
        actors: u32,
        /// Also the network transport (zenoh through the run's router): on loopback, and as root
        /// across a veth pair to another network namespace, unlimited and limited to 10 and 1 Gbit/s.
        #[arg(long)]
        zenoh: bool,
    },
    /// The sending side of `bench ipc --zenoh` across a veth pair (run in the other namespace).
    #[command(hide = true)]
    ZenohSender {
        /// The router's endpoint.
        #[arg(long)]
        connect: link::net::Endpoint,
        /// The benchmark's run name.
        #[arg(long)]
        run: String,
        /// Floats per message.
        #[arg(long)]
        floats: usize,
        /// Messages to send (one more goes first, to set up the path).
        #[arg(long)]
        messages: usize,
    },
    /// Runtime throughput against actor processes: collect-only and full training.
    Scaling {
        /// Also write the figures to this JSON file.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Also draw them into this PNG.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Updates per run (batches of 4096 steps).
        #[arg(long, default_value_t = 40, value_parser = clap::value_parser!(u32).range(3..))]
        updates: u32,
        /// Runs per figure; the best counts.
        #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=20))]
        repeats: u32,
        /// At most 6 updates per run (noisier; for smoke tests).
        #[arg(long)]
        quick: bool,
        /// Directory for the runs' checkpoints and curves.
        #[arg(long)]
        dir: Option<PathBuf>,
        /// Which stage: the teacher (collect 1-2 actors, train 1-4, against Sample Factory) or
        /// the student (1 and 2 actors against the learner's own bound).
        #[arg(long, default_value_t = Stage::Teacher)]
        stage: Stage,
        /// The teacher of the student runs.
        #[arg(long, default_value = "models/teacher")]
        teacher: PathBuf,
        /// Also time training with 2 actors with a live dashboard served and polled, against
        /// the same without (the teacher stage).
        #[arg(long)]
        dashboard: bool,
        /// Instead: actors on another host (a network namespace across a veth pair, as root),
        /// teacher collect-only and training, 2 local actors against 1 local and 1 remote, the
        /// link unlimited and limited to 10 and 1 Gbit/s.
        #[arg(long, conflicts_with_all = ["dashboard", "plot"])]
        remote: bool,
    },
    /// Simulator throughput: physics, environment steps, depth rendering, thread scaling.
    Sim {
        /// Also write the figures to this JSON file.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Run each measurement for a fraction of the time (noisier; for smoke tests).
        #[arg(long)]
        quick: bool,
        /// Environments per batch in the environment-step figures.
        #[arg(long, default_value_t = 256, value_parser = clap::value_parser!(u32).range(1..=65536))]
        envs: u32,
        /// Simulator config (TOML); the defaults when absent.
        #[arg(long)]
        config: Option<PathBuf>,
    },
}

/// Runs benchmark `which`: its table on stdout, and JSON with `--json`.
pub fn run(which: BenchCommand) -> anyhow::Result<()> {
    match which {
        BenchCommand::Learner { json, quick, vs_pytorch, peer, python } => {
            let peer = match (vs_pytorch, &peer) {
                (false, _) => None,
                (true, None) => anyhow::bail!("--vs-pytorch needs the PyTorch peer script: pass --peer FILE"),
                (true, Some(script)) if !script.is_file() => {
                    anyhow::bail!("--vs-pytorch: no peer script at {} (--peer)", script.display())
                }
                (true, Some(script)) => Some(learner::Peer { python: &python, script }),
            };
            let report = learner::run(quick, peer)?;
            emit_report(&report.table(), json.as_deref(), &report)
        }
        BenchCommand::ZenohSender { connect, run, floats, messages } => {
            Ok(ipc::send_over_zenoh(&connect, &run, floats, messages)?)
        }
        BenchCommand::Ipc { json, quick, message_bytes, actors, zenoh } => {
            let report = ipc::run(message_bytes as usize, actors as usize, quick, zenoh)?;
            emit_report(&report.table(), json.as_deref(), &report)
        }
        BenchCommand::Scaling {
            json, updates, repeats, quick, dir, stage: Stage::Student, teacher, dashboard, ..
        } => {
            anyhow::ensure!(
                !dashboard,
                "bench scaling --dashboard times the teacher stage only (leave out --stage student)"
            );
            let dir = dir.unwrap_or_else(scaling::default_dir);
            let report = scaling::run_student(updates as usize, repeats as usize, quick, &dir, &teacher)?;
            emit_report(&report.table(), json.as_deref(), &report)
        }
        BenchCommand::Scaling { json, updates, repeats, quick, dir, remote: true, .. } => {
            let dir = dir.unwrap_or_else(scaling::default_dir);
            let report = remote::run(updates as usize, repeats as usize, quick, &dir)?;
            emit_report(&report.table(), json.as_deref(), &report)
        }
        BenchCommand::Scaling {
            json, plot, updates, repeats, quick, dir, stage: Stage::Teacher, dashboard, ..
        } => {
            let dir = dir.unwrap_or_else(scaling::default_dir);
            let report = scaling::run(updates as usize, repeats as usize, quick, &dir, plot.as_deref(), dashboard)?;
            emit_report(&report.table(), json.as_deref(), &report)
        }
        BenchCommand::Sim { json, quick, envs, config } => {
            let config = match config {
                Some(path) => SimConfig::read(&path)?,
                None => SimConfig::default(),
            };
            let report = sim::run(config, envs as usize, quick)?;
            emit_report(&report.table(), json.as_deref(), &report)
        }
    }
}

/// A figure with its goal: name, value as shown, goal (empty: none; "baseline"), whether met.
pub(crate) type GoalRow = (&'static str, String, &'static str, bool);

/// The rows of a benchmark table, with "met" or "MISSED" beside each goal.
pub(crate) fn goal_rows(rows: &[GoalRow]) -> String {
    let mut out = format!("{:<34} {:>14}  {}\n", "figure", "value", "goal");
    for (name, value, goal, met) in rows {
        let mark = if goal.is_empty() || *goal == "baseline" {
            ""
        } else if *met {
            "  met"
        } else {
            "  MISSED"
        };
        out += &format!("{name:<34} {value:>14}  {goal}{mark}\n");
    }
    out
}

/// The median of `values` (the mean of the two middle ones for an even count; NaN for none): the
/// one every benchmark reports.
pub(crate) fn median(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => sorted[n / 2],
        _ => (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0,
    }
}

/// A rate with thousands separators.
pub(crate) fn fmt_rate(x: f64) -> String {
    let digits = format!("{:.0}", x);
    let mut grouped = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i) % 3 == 0 {
            grouped.push(',');
        }
        grouped.push(c);
    }
    grouped
}
