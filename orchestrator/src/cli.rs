//! Command-line parsing and dispatch: each command's arguments and implementation live in the
//! module of its concern.

use clap::{Parser, Subcommand};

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
    Train(crate::run::train::TrainArgs),
    /// Removes the shared memory and iceoryx2 files that killed runs left behind.
    Clean(crate::run::clean::CleanArgs),
    /// Joins a run whose learner machine listens (`quadtrack train --listen`) and runs actor
    /// processes on this host for it, restarting those that fail, until the run ends.
    Actors(crate::run::remote::ActorsArgs),
    /// An actor process of a run (started by `quadtrack train`).
    #[command(hide = true)]
    Actor(crate::run::process::ActorArgs),
    /// The learner process of a run (started by `quadtrack train`).
    #[command(hide = true)]
    Learner(crate::run::process::LearnerArgs),
    /// Evaluates a checkpoint (teacher or student) on fresh episodes and prints how they went.
    Eval(crate::report::eval::EvalArgs),
    /// Draws one test episode of a checkpoint: the paths from above, distance, altitude and
    /// reward over time, a student's depth images; optionally an animated GIF.
    Render(crate::report::render::RenderArgs),
    /// Exports a checkpoint's policy as safetensors for PyTorch users.
    Export(crate::report::export::ExportArgs),
    /// Plots learning curves (`curve.csv` of `quadtrack train`) into a PNG.
    Plot(crate::report::plot::PlotArgs),
    /// Lists the runs under a directory: stage, steps, budget, last returns, wall clock, finished.
    Runs(crate::report::runs::RunsArgs),
    /// Serves the web dashboard of finished runs from their files, their curves overlaid.
    Dashboard(crate::watch::dashboard::DashboardArgs),
    /// Runs an experiment file (configs over seeds, one run after another with the serial
    /// runner), then writes its report: a table, a JSON file and a figure.
    Experiment(crate::report::experiment::ExperimentArgs),
    /// Trains while killing and stopping random actors and the learner, then reports the faults,
    /// restarts, steps lost, recovery times, memory and files (`soak-report.md` in `--out`).
    Soak(crate::measure::soak::SoakArgs),
    /// Runs a benchmark and prints its table (and JSON with --json).
    Bench {
        /// Which benchmark.
        #[command(subcommand)]
        which: crate::measure::bench::BenchCommand,
    },
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Train(args) => crate::run::train::run(args),
        Command::Clean(args) => crate::run::clean::run(args),
        Command::Actors(args) => crate::run::remote::run_actors(&args),
        Command::Actor(args) => crate::run::process::actor_process(&args),
        Command::Learner(args) => crate::run::process::learner_process(&args),
        Command::Plot(args) => crate::report::plot::run(args),
        Command::Dashboard(args) => crate::watch::dashboard::run(args),
        Command::Experiment(args) => crate::report::experiment::run(args),
        Command::Soak(args) => crate::measure::soak::run(args).map(drop),
        Command::Runs(args) => crate::report::runs::run(args),
        Command::Export(args) => crate::report::export::run(args),
        Command::Render(args) => crate::report::render::run(args),
        Command::Eval(args) => crate::report::eval::run(args),
        Command::Bench { which } => crate::measure::bench::run(which),
    }
}
