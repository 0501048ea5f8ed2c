//! `quadtrack train`: either stage over the multi-process runtime ([`crate::run::launch`]), or in this
//! process with the serial runner ([`crate::run::serial`]) over the same actor and learner; a log line
//! per update, a CSV of the learning curve and a checkpoint at the end (and every
//! `run.checkpoint_every` updates and every `run.checkpoint_interval_s` seconds).

use std::path::PathBuf;

use anyhow::Context;
use burn::tensor::Device;
use learner::Learnable;
use learner::checkpoint::load_config;
use nets::{CnnActorCritic, MlpActorCritic, Stage, TrainConfig};
use sim::TomlConfig;

/// Arguments of `quadtrack train`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Which policy to train: teacher or student.
    #[arg(long, default_value_t = Stage::Teacher)]
    pub stage: Stage,
    /// Training config (TOML). Defaults: the built-in config for a teacher, the teacher's for a student.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Directory for the checkpoint and the learning curve.
    #[arg(long, default_value = "runs/teacher")]
    pub out: PathBuf,
    /// Overrides `ppo.total_timesteps`.
    #[arg(long)]
    pub total_timesteps: Option<u64>,
    /// Continues the run saved in this checkpoint directory (its config is used).
    #[arg(long, conflicts_with = "config")]
    pub resume: Option<PathBuf>,
    /// The teacher checkpoint the student stage learns from.
    #[arg(long)]
    pub teacher: Option<PathBuf>,
    /// Actor processes of the multi-process runtime on this machine (0 only with --listen).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(0..=64))]
    pub actors: u32,
    /// Also take actors on other hosts: listen on this endpoint (tcp/ADDR:PORT, for example
    /// tcp/0.0.0.0:7447) for `quadtrack actors --connect` (docs/remote.md).
    #[arg(long, conflicts_with = "in_process")]
    pub listen: Option<link::net::Endpoint>,
    /// Remote actors expected: `ppo.num_envs` is split over the local and these (without it,
    /// each remote actor runs as many environments as a local one, adding to the run's).
    #[arg(long, default_value_t = 0, requires = "listen")]
    pub remote_actors: u32,
    /// The security file (TOML: TLS certificates, users) of the run's router (docs/remote.md);
    /// without it the router's port admits anyone who reaches it, unencrypted.
    #[arg(long, requires = "listen")]
    pub security: Option<PathBuf>,
    /// Train in this process with the serial runner (one actor, one learner) instead.
    #[arg(long)]
    pub in_process: bool,
    /// Name of the run's iceoryx2 scope (default: from the process id and time).
    #[arg(long)]
    pub run: Option<String>,
    /// Seconds between throughput reports (lines, `throughput.csv` rows, the view's status).
    #[arg(long, default_value_t = 5.0)]
    pub report_every: f64,
    /// How the run shows its progress.
    #[command(flatten)]
    pub display: crate::watch::console::DisplayArgs,
    /// A live dashboard of the run (with --in-process, of its files only: the serial runner has
    /// no processes to watch).
    #[command(flatten)]
    pub serve: crate::watch::dashboard::ServeArgs,
}

/// Runs `quadtrack train`.
pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    let out = args.resume.clone().unwrap_or_else(|| args.out.clone());
    let student = args.stage == Stage::Student;
    let mut config = match (&args.resume, &args.config, &args.teacher) {
        (Some(dir), _, _) => load_config(dir).with_context(|| format!("cannot resume from {}", dir.display()))?,
        (None, Some(path), _) => TrainConfig::read(path)?,
        (None, None, Some(teacher)) if student => crate::run::process::student_config_of(teacher)?,
        (None, None, _) => TrainConfig::default(),
    };
    if let Some(steps) = args.total_timesteps {
        config.ppo.total_timesteps = steps;
    }
    config.validate()?;
    let actors = if args.in_process { 1 } else { args.actors as usize };
    crate::run::footprint::check_run_fits(&config, args.stage, actors)?;
    // Fail here, with the path named, rather than in every actor.
    let behavior = crate::run::process::behavior_for(&config, args.stage, args.teacher.as_deref())?;
    let addr = args
        .serve
        .dashboard
        .as_deref()
        .map(|addr| crate::watch::dashboard::parse_addr(addr, args.serve.dashboard_public))
        .transpose()?;
    let live = (addr.is_some() && !args.in_process).then(crate::watch::dashboard::Live::default);
    // Served from before the run until its end, so a viewer sees it finish.
    let _dashboard = match addr {
        Some(addr) => {
            let source = crate::watch::dashboard::Source {
                dirs: vec![out.clone()],
                live: live.clone(),
                experiments: Vec::new(),
            };
            let dashboard = crate::watch::dashboard::Dashboard::serve(addr, source)?;
            eprintln!("dashboard at {}", dashboard.url());
            Some(dashboard)
        }
        None => None,
    };
    if args.in_process {
        return match args.stage {
            Stage::Teacher => run_serial::<MlpActorCritic>(&args, &config, &out, behavior),
            Stage::Student => run_serial::<CnnActorCritic>(&args, &config, &out, behavior),
        };
    }
    drop(behavior);
    run_multi_process(&args, &config, out, live)
}

/// A default run name: unique on this machine at this time.
fn run_name() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    format!("r{}-{}", std::process::id(), secs % 1_000_000)
}

fn run_multi_process(
    args: &TrainArgs,
    config: &TrainConfig,
    out: PathBuf,
    live: Option<crate::watch::dashboard::Live>,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.report_every.is_finite() && args.report_every > 0.0,
        "--report-every must be a positive number of seconds"
    );
    let options = crate::run::launch::LaunchOptions {
        run: args.run.clone().unwrap_or_else(run_name),
        exe: std::env::current_exe().context("cannot find this executable to start the actors and the learner")?,
        out: out.clone(),
        actors: args.actors as usize,
        resume: args.resume.is_some(),
        report_every: std::time::Duration::from_secs_f64(args.report_every),
        display: args.display.display(config.run.log_every),
        collect_only: false,
        stage: args.stage,
        teacher: args.teacher.clone().filter(|_| args.stage == Stage::Student),
        live,
        listen: args
            .listen
            .as_ref()
            .map(|endpoint| crate::run::router::listening_router(endpoint, args.security.as_deref()))
            .transpose()?,
        remote_actors: args.remote_actors as usize,
    };
    eprintln!(
        "training the {} over {} actor processes: {} envs x {} steps per update, {}; machine: {}",
        args.stage,
        options.actors,
        config.ppo.num_envs,
        config.ppo.num_steps,
        crate::watch::progress::budget_words(config),
        crate::machine::Machine::current()
    );
    let report = crate::run::launch::launch(config, &options)?;
    let learner = report.learner.unwrap_or_default();
    eprintln!(
        "done in {:.0} s: {} updates, {} env steps ({:.0} steps/s); chunks {} used, {} stale, {} rejected, {} missing; checkpoint in {}",
        report.wall_s,
        learner.updates,
        learner.global_step,
        report.mean_steps_per_s,
        learner.chunks_received,
        learner.chunks_stale,
        learner.chunks_rejected,
        learner.chunks_missing,
        out.display()
    );
    Ok(())
}

fn run_serial<M: Learnable>(
    args: &TrainArgs,
    config: &TrainConfig,
    out: &std::path::Path,
    behavior: Box<dyn actor::Behavior>,
) -> anyhow::Result<()> {
    let device = Device::flex().autodiff();
    let state =
        crate::run::process::initial_state::<M>(config, args.resume.as_ref(), args.teacher.as_deref(), &device)?;
    let machine = crate::machine::Machine::current().to_string();
    let what = format!("{} (serial runner)", args.stage);
    let display = args.display.display(config.run.log_every);
    crate::run::bookkeeping::train_with_progress::<M, _>(
        config,
        state,
        out,
        &what,
        &machine,
        display,
        |state, on_update| Ok(crate::run::serial::train(config, state, behavior, &device, on_update)?),
    )?;
    eprintln!("saved checkpoint to {}", out.display());
    Ok(())
}
