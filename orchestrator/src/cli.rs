//! Command-line parsing and dispatch.

use std::path::{Path, PathBuf};

use anyhow::Context;
use burn::tensor::Device;
use clap::{Parser, Subcommand};
use learner::Learnable;
use learner::checkpoint;
use link::ipc::Scope;
use link::log_line;
use nets::{CnnActorCritic, MlpActorCritic, Stage, TrainConfig};
use sim::{Scenario, SimConfig, TomlConfig};

/// Trains quadrotors to track a moving target through clutter, and measures how fast.
#[derive(Debug, Parser)]
#[command(name = "quadtrack", version)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Trains a policy (teacher or student) over the multi-process runtime (learner + actors), or
    /// in one process with --in-process (the serial runner); saves a checkpoint.
    Train(crate::train::TrainArgs),
    /// Removes the shared memory and iceoryx2 files that killed runs left behind.
    Clean {
        /// Only this run (by default every run with no live process).
        #[arg(long)]
        run: Option<String>,
    },
    /// Joins a run whose learner machine listens (`quadtrack train --listen`) and runs actor
    /// processes on this host for it, restarting those that fail, until the run ends.
    Actors(crate::remote::ActorsArgs),
    /// An actor process of a run (started by `quadtrack train`).
    #[command(hide = true)]
    Actor(crate::process::ActorArgs),
    /// The learner process of a run (started by `quadtrack train`).
    #[command(hide = true)]
    Learner(crate::process::LearnerArgs),
    /// Evaluates a checkpoint (teacher or student) on fresh episodes and prints how they went.
    Eval {
        /// The checkpoint directory.
        #[arg(long)]
        checkpoint: PathBuf,
        /// Episodes to run.
        #[arg(long, default_value_t = 256, value_parser = clap::value_parser!(u32).range(1..))]
        episodes: u32,
        /// Sample actions from the policy instead of taking its mean.
        #[arg(long)]
        stochastic: bool,
        /// Seed of the evaluation episodes (different from training's by default).
        #[arg(long, default_value_t = actor::eval::EVAL_SEED)]
        seed: u64,
        /// Also write the report to this JSON file.
        #[arg(long)]
        json: Option<PathBuf>,
        /// A scenario file (TOML: `[obstacles]`, `[target]`, `[episode]` changes to the task).
        #[arg(long)]
        scenario: Option<PathBuf>,
    },
    /// Draws one test episode of a checkpoint: the paths from above, distance, altitude and
    /// reward over time, a student's depth images; optionally an animated GIF.
    Render(crate::render::RenderArgs),
    /// Exports a checkpoint's policy as safetensors for PyTorch users.
    Export {
        /// The checkpoint directory (teacher or student).
        #[arg(long)]
        checkpoint: PathBuf,
        /// The .safetensors file to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Plots learning curves (`curve.csv` of `quadtrack train`) into a PNG.
    Plot(crate::plot::PlotArgs),
    /// Lists the runs under a directory: stage, steps, budget, last returns, wall clock, finished.
    Runs(crate::runs::RunsArgs),
    /// Serves the web dashboard of finished runs from their files, their curves overlaid.
    Dashboard(crate::dashboard::DashboardArgs),
    /// Runs an experiment file (configs over seeds, one run after another with the serial
    /// runner), then writes its report: a table, a JSON file and a figure.
    Experiment(crate::experiment::ExperimentArgs),
    /// Trains while killing and stopping random actors and the learner, then reports the faults,
    /// restarts, steps lost, recovery times, memory and files (`soak-report.md` in `--out`).
    Soak(crate::soak::SoakArgs),
    /// Runs a benchmark and prints its table (and JSON with --json).
    Bench {
        /// Which benchmark.
        #[command(subcommand)]
        which: BenchCommand,
    },
}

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

/// Runs a parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Train(args) => crate::train::run(args),
        Command::Clean { run } => clean(run),
        Command::Actors(args) => crate::remote::run_actors(&args),
        Command::Actor(args) => {
            die_with_parent()?;
            let summary = crate::process::run_actor(&args)?;
            log_line(format_args!("{} steps in {} chunks", summary.metrics.env_steps, summary.metrics.chunks_sent));
            Ok(())
        }
        Command::Learner(args) => {
            die_with_parent()?;
            let summary = crate::process::run_learner(&args)?;
            log_line(format_args!("{} updates, {} env steps", summary.metrics.updates, summary.metrics.global_step));
            Ok(())
        }
        Command::Plot(args) => crate::plot::run(args),
        Command::Dashboard(args) => crate::dashboard::run(args),
        Command::Experiment(args) => crate::experiment::run(args),
        Command::Soak(args) => crate::soak::run(args).map(drop),
        Command::Runs(args) => {
            let lines = crate::runs::list(&args.dir);
            if lines.is_empty() {
                eprintln!("no runs under {}", args.dir.display());
            }
            print!("{}", crate::runs::table(&lines));
            Ok(())
        }
        Command::Export { checkpoint, out } => {
            let bytes = match checkpoint::load_stage(&checkpoint)? {
                Stage::Teacher => export::<MlpActorCritic>(&checkpoint)?,
                Stage::Student => export::<CnnActorCritic>(&checkpoint)?,
            };
            let tmp = out.with_extension("safetensors.partial");
            std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
            std::fs::rename(&tmp, &out).with_context(|| format!("cannot write {}", out.display()))?;
            eprintln!("wrote {}", out.display());
            Ok(())
        }
        Command::Render(args) => crate::render::run(args),
        Command::Eval { checkpoint, episodes, stochastic, seed, json, scenario } => {
            let (episodes, deterministic, scenario) = (episodes as usize, !stochastic, scenario.as_deref());
            let report = match checkpoint::load_stage(&checkpoint)? {
                Stage::Teacher => evaluate::<MlpActorCritic>(&checkpoint, episodes, deterministic, seed, scenario)?,
                Stage::Student => evaluate::<CnnActorCritic>(&checkpoint, episodes, deterministic, seed, scenario)?,
            };
            println!(
                "{} episodes ({} actions, seed {seed}): return {:.2} ± {:.2}, length {:.0}, truncated {:.0}%, collisions {:.0}%, left the distance band {:.0}%, occluded steps {:.1}%",
                report.episodes,
                if stochastic { "sampled" } else { "mean" },
                report.mean_return,
                report.std_return,
                report.mean_length,
                100.0 * report.truncated_fraction,
                100.0 * report.collision_fraction,
                100.0 * report.distance_fraction,
                100.0 * report.occluded_step_fraction
            );
            if let Some(path) = json {
                save_report(&path, &report)?;
            }
            Ok(())
        }
        Command::Bench { which: BenchCommand::Learner { json, quick, vs_pytorch, peer, python } } => {
            let peer = match (vs_pytorch, &peer) {
                (false, _) => None,
                (true, None) => anyhow::bail!("--vs-pytorch needs the PyTorch peer script: pass --peer FILE"),
                (true, Some(script)) if !script.is_file() => {
                    anyhow::bail!("--vs-pytorch: no peer script at {} (--peer)", script.display())
                }
                (true, Some(script)) => Some(crate::bench::learner::Peer { python: &python, script }),
            };
            let report = crate::bench::learner::run(quick, peer)?;
            print!("{}", report.table());
            if let Some(path) = json {
                save_report(&path, &report)?;
            }
            Ok(())
        }
        Command::Bench { which: BenchCommand::ZenohSender { connect, run, floats, messages } } => {
            Ok(crate::bench::ipc::send_over_zenoh(&connect, &run, floats, messages)?)
        }
        Command::Bench { which: BenchCommand::Ipc { json, quick, message_bytes, actors, zenoh } } => {
            let report = crate::bench::ipc::run(message_bytes as usize, actors as usize, quick, zenoh)?;
            print!("{}", report.table());
            if let Some(path) = json {
                save_report(&path, &report)?;
            }
            Ok(())
        }
        Command::Bench {
            which:
                BenchCommand::Scaling {
                    json, updates, repeats, quick, dir, stage: Stage::Student, teacher, dashboard, ..
                },
        } => {
            anyhow::ensure!(
                !dashboard,
                "bench scaling --dashboard times the teacher stage only (leave out --stage student)"
            );
            let dir = dir.unwrap_or_else(crate::bench::scaling::default_dir);
            let report = crate::bench::scaling::run_student(updates as usize, repeats as usize, quick, &dir, &teacher)?;
            print!("{}", report.table());
            if let Some(path) = json {
                save_report(&path, &report)?;
            }
            Ok(())
        }
        Command::Bench { which: BenchCommand::Scaling { json, updates, repeats, quick, dir, remote: true, .. } } => {
            let dir = dir.unwrap_or_else(crate::bench::scaling::default_dir);
            let report = crate::bench::remote::run(updates as usize, repeats as usize, quick, &dir)?;
            print!("{}", report.table());
            if let Some(path) = json {
                save_report(&path, &report)?;
            }
            Ok(())
        }
        Command::Bench {
            which:
                BenchCommand::Scaling { json, plot, updates, repeats, quick, dir, stage: Stage::Teacher, dashboard, .. },
        } => {
            let dir = dir.unwrap_or_else(crate::bench::scaling::default_dir);
            let report = crate::bench::scaling::run(
                updates as usize,
                repeats as usize,
                quick,
                &dir,
                plot.as_deref(),
                dashboard,
            )?;
            print!("{}", report.table());
            if let Some(path) = json {
                save_report(&path, &report)?;
            }
            Ok(())
        }
        Command::Bench { which: BenchCommand::Sim { json, quick, envs, config } } => {
            let config = match config {
                Some(path) => SimConfig::read(&path)?,
                None => SimConfig::default(),
            };
            let report = crate::bench::sim::run(config, envs as usize, quick)?;
            print!("{}", report.table());
            if let Some(path) = json {
                save_report(&path, &report)?;
            }
            Ok(())
        }
    }
}

/// The actor and learner processes are the orchestrator's children: if it dies (even by SIGKILL),
/// the kernel sends them SIGTERM, so they stop cleanly instead of running on as orphans.
fn die_with_parent() -> anyhow::Result<()> {
    nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM)
        .context("cannot ask to be stopped with the orchestrator")?;
    // The orchestrator may have died before the request above took effect.
    if nix::unistd::getppid() == nix::unistd::Pid::from_raw(1) {
        anyhow::bail!("the orchestrator that started this process is gone");
    }
    Ok(())
}

/// `quadtrack clean`: removes what dead runs left; runs with a live process are left alone.
fn clean(run: Option<String>) -> anyhow::Result<()> {
    let scopes = match run {
        Some(run) => vec![Scope::new(&run)?],
        None => Scope::existing(),
    };
    if scopes.is_empty() {
        eprintln!("nothing to clean");
    }
    for scope in scopes {
        let run = scope.run().to_owned();
        let Some(_claim) = scope.claim()? else {
            eprintln!("run {run}: its orchestrator is running; left alone");
            continue;
        };
        let alive = scope.alive_nodes()?;
        if alive > 0 {
            eprintln!("run {run}: {alive} processes are alive; left alone");
            continue;
        }
        let removed = scope.clean()?;
        eprintln!("run {run}: removed {} leftover files and its iceoryx2 root", removed.len());
    }
    Ok(())
}

/// Writes a command's report as JSON and says where.
fn save_report(path: &Path, value: &impl serde::Serialize) -> anyhow::Result<()> {
    crate::files::write_json(path, value)?;
    eprintln!("wrote {}", path.display());
    Ok(())
}

/// The safetensors bytes of the policy saved in `dir`, with its config and stage as metadata.
fn export<M: Learnable>(dir: &Path) -> anyhow::Result<Vec<u8>> {
    let (config, state) = checkpoint::load::<M>(dir, &Device::flex().autodiff())
        .with_context(|| format!("cannot load {}", dir.display()))?;
    let mut metadata = std::collections::HashMap::new();
    metadata.insert("config".to_string(), toml::to_string(&config)?);
    metadata.insert("policy".to_string(), M::STAGE.to_string());
    Ok(learner::export::to_safetensors(&state.model, &state.obs_rms, metadata)?)
}

/// The task a policy trained on `config` is tested on: its own, or with a scenario's changes.
pub fn scenario_task(config: &TrainConfig, scenario: Option<&Path>) -> anyhow::Result<SimConfig> {
    Ok(match scenario {
        Some(path) => {
            Scenario::read(path)?.apply(&config.sim).with_context(|| format!("scenario {}", path.display()))?
        }
        None => config.sim.clone(),
    })
}

/// Evaluates the policy saved in `dir` on fresh episodes, in `scenario` if one is given.
pub fn evaluate<M: Learnable>(
    dir: &Path,
    episodes: usize,
    deterministic: bool,
    seed: u64,
    scenario: Option<&Path>,
) -> anyhow::Result<actor::eval::EvalReport> {
    let (mut config, state) = checkpoint::load::<M>(dir, &Device::flex().autodiff())
        .with_context(|| format!("cannot load {}", dir.display()))?;
    config.sim = scenario_task(&config, scenario)?;
    // Drawn only on a terminal.
    let view = crate::console::View::new(&format!("eval {}", M::STAGE), episodes as u64, "episodes", 0);
    let mut on_episode = |done: usize| view.set_position(done as u64);
    Ok(actor::eval::evaluate_trained_observed(
        &config,
        &state.model,
        &state.obs_rms,
        episodes,
        deterministic,
        seed,
        &mut on_episode,
    )?)
}
