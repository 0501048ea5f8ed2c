//! `quadtrack train`: the teacher over the multi-process runtime ([`crate::launch`]), or the
//! single-process reference runs (teacher with PPO, student with the paper's variant PPO or the
//! PPO baseline); a log line per update, a CSV of the learning curve and a checkpoint at the end
//! (and every `run.checkpoint_every` updates).

use std::path::{Path, PathBuf};

use anyhow::Context;
use burn::module::Module;
use burn::tensor::Device;
use learner::checkpoint::{load_student, load_teacher, save_student, save_teacher};
use learner::config::{StudentAlgorithm, TrainConfig};
use learner::progress::Progress;
use learner::student::{Teacher, init_student, train_student};
use learner::train::{init_teacher, train_teacher};

/// Which policy a run trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Stage {
    /// The state-based teacher, with PPO.
    Teacher,
    /// The depth-based student, with `student.algorithm` (variant PPO needs `--teacher`).
    Student,
}

/// Arguments of `quadtrack train`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Which policy to train.
    #[arg(long, value_enum, default_value_t = Stage::Teacher)]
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
    /// Actor processes of the multi-process runtime.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub actors: u32,
    /// Train in this process with the single-process reference trainer instead.
    #[arg(long)]
    pub in_process: bool,
    /// Name of the run's iceoryx2 scope (default: from the process id and time).
    #[arg(long)]
    pub run: Option<String>,
    /// Seconds between throughput lines.
    #[arg(long, default_value_t = 5.0)]
    pub report_every: f64,
}

fn read_config(path: &Path) -> anyhow::Result<TrainConfig> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read config {}", path.display()))?;
    TrainConfig::from_toml_str(&text).with_context(|| format!("config {}", path.display()))
}

/// Runs `quadtrack train`.
pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    let device = Device::flex().autodiff();
    match (args.stage, args.in_process) {
        (_, false) => run_multi_process(&args),
        (Stage::Teacher, true) => run_teacher(&args, &device),
        (Stage::Student, true) => run_student(&args, &device),
    }
}

/// A default run name: unique on this machine at this time.
fn run_name() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    format!("r{}-{}", std::process::id(), secs % 1_000_000)
}

fn run_multi_process(args: &TrainArgs) -> anyhow::Result<()> {
    let (out, resume) = match &args.resume {
        Some(dir) => (dir.clone(), true),
        None => (args.out.clone(), false),
    };
    let student = args.stage == Stage::Student;
    let mut config = match (resume, &args.config, &args.teacher) {
        (true, _, _) => {
            learner::checkpoint::load_config(&out).with_context(|| format!("cannot resume from {}", out.display()))?
        }
        (false, Some(path), _) => read_config(path)?,
        // A student without a config of its own learns in its teacher's world.
        (false, None, Some(teacher)) if student => learner::checkpoint::load_config(teacher)
            .with_context(|| format!("cannot read the teacher's config in {}", teacher.display()))?,
        (false, None, _) => TrainConfig::default(),
    };
    if student && config.student.algorithm == StudentAlgorithm::VariantPpo {
        let Some(teacher) = &args.teacher else {
            anyhow::bail!(
                "the variant PPO student stage needs --teacher DIR (or set student.algorithm = \"ppo\" for the baseline)"
            );
        };
        // Fail here, with the path named, rather than in every actor.
        load_teacher(teacher, &Device::flex())
            .with_context(|| format!("cannot load the teacher {}", teacher.display()))?;
    }
    if let Some(steps) = args.total_timesteps {
        config.ppo.total_timesteps = steps;
    }
    config.validate()?;
    anyhow::ensure!(
        args.report_every.is_finite() && args.report_every > 0.0,
        "--report-every must be a positive number of seconds"
    );
    let options = crate::launch::LaunchOptions {
        run: args.run.clone().unwrap_or_else(run_name),
        exe: std::env::current_exe().context("cannot find this executable to start the actors and the learner")?,
        out: out.clone(),
        actors: args.actors as usize,
        resume,
        report_every: std::time::Duration::from_secs_f64(args.report_every),
        quiet: false,
        collect_only: false,
        student: student.then(|| args.teacher.clone()),
    };
    eprintln!(
        "training the {} over {} actor processes: {} envs x {} steps per update, {} steps; machine: {}",
        if student { "student" } else { "teacher" },
        options.actors,
        config.ppo.num_envs,
        config.ppo.num_steps,
        config.ppo.total_timesteps,
        crate::machine::Machine::current()
    );
    let report = crate::launch::launch(&config, &options)?;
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

fn run_teacher(args: &TrainArgs, device: &Device) -> anyhow::Result<()> {
    let (mut config, state) = match &args.resume {
        Some(dir) => load_teacher(dir, device).with_context(|| format!("cannot resume from {}", dir.display()))?,
        None => {
            let config = args.config.as_deref().map(read_config).transpose()?.unwrap_or_default();
            let state = init_teacher(&config, device)?;
            (config, state)
        }
    };
    if let Some(steps) = args.total_timesteps {
        config.ppo.total_timesteps = steps;
    }
    config.validate()?;
    let machine = crate::machine::Machine::current().to_string();
    let mut progress = Progress::new(&args.out, &config, state.global_step, "teacher", &machine)?;
    let every = config.run.checkpoint_every;
    let state = train_teacher(&config, state, device, |log, state| {
        progress.record(log)?;
        progress.checkpoint(every > 0 && log.update % every == 0, || save_teacher(&args.out, &config, state))
    })?;
    progress.finish()?;
    save_teacher(&args.out, &config, &state)?;
    eprintln!("saved checkpoint to {}", args.out.display());
    Ok(())
}

fn run_student(args: &TrainArgs, device: &Device) -> anyhow::Result<()> {
    let teacher = match &args.teacher {
        Some(dir) => {
            let (config, state) =
                load_teacher(dir, device).with_context(|| format!("cannot load the teacher {}", dir.display()))?;
            Some((config, state))
        }
        None => None,
    };
    let (mut config, state) = match &args.resume {
        Some(dir) => load_student(dir, device).with_context(|| format!("cannot resume from {}", dir.display()))?,
        None => {
            let config = match (&args.config, &teacher) {
                (Some(path), _) => read_config(path)?,
                (None, Some((teacher_config, _))) => teacher_config.clone(),
                (None, None) => TrainConfig::default(),
            };
            let state = init_student(&config, device)?;
            (config, state)
        }
    };
    if let Some(steps) = args.total_timesteps {
        config.ppo.total_timesteps = steps;
    }
    config.validate()?;
    if config.student.algorithm == StudentAlgorithm::VariantPpo && teacher.is_none() {
        anyhow::bail!(
            "the variant PPO student stage needs --teacher DIR (or set student.algorithm = \"ppo\" for the baseline)"
        );
    }
    let teacher = teacher.map(|(teacher_config, state)| Teacher {
        model: state.model.valid(),
        obs_rms: state.obs_rms,
        normalize_obs: teacher_config.ppo.normalize_obs,
    });
    let machine = crate::machine::Machine::current().to_string();
    let mut progress = Progress::new(&args.out, &config, state.global_step, "student", &machine)?;
    let every = config.run.checkpoint_every;
    let state = train_student(&config, state, teacher.as_ref(), device, |log, state| {
        progress.record(log)?;
        progress.checkpoint(every > 0 && log.update % every == 0, || save_student(&args.out, &config, state))
    })?;
    progress.finish()?;
    save_student(&args.out, &config, &state)?;
    eprintln!("saved checkpoint to {}", args.out.display());
    Ok(())
}
