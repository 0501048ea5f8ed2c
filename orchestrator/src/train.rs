//! `quadtrack train`: the single-process reference runs (teacher with PPO, student with the
//! paper's variant PPO or the PPO baseline), a log line per update, a CSV of the learning curve
//! and a checkpoint at the end (and every `run.checkpoint_every` updates).

use std::fs::File;
use std::io::Write;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use burn::module::Module;
use burn::tensor::Device;
use learner::checkpoint::{load_student, load_teacher, save_student, save_teacher};
use learner::config::{StudentAlgorithm, TrainConfig};
use learner::student::{Teacher, init_student, train_student};
use learner::train::{UpdateLog, init_teacher, train_teacher};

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
}

fn read_config(path: &Path) -> anyhow::Result<TrainConfig> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read config {}", path.display()))?;
    TrainConfig::from_toml_str(&text).with_context(|| format!("config {}", path.display()))
}

/// Prints, appends to the curve and saves periodic checkpoints, for either stage.
struct Progress {
    start: Instant,
    start_step: u64,
    log_every: usize,
    curve: File,
    curve_path: PathBuf,
    error: Option<anyhow::Error>,
}

impl Progress {
    fn new(out: &Path, config: &TrainConfig, start_step: u64, what: &str) -> anyhow::Result<Progress> {
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        let curve_path = out.join("curve.csv");
        let mut curve = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&curve_path)
            .with_context(|| format!("cannot open {}", curve_path.display()))?;
        if curve.metadata().map(|m| m.len() == 0).unwrap_or(true) {
            writeln!(
                curve,
                "update,global_step,wall_s,mean_return,mean_length,episodes,policy_loss,value_loss,entropy,approx_kl,clipfrac,r_visibility,r_safe_distance,r_occlusion,r_collision"
            )?;
        }
        eprintln!(
            "training the {what}: {} envs x {} steps, {} updates, {} steps; machine: {}",
            config.ppo.num_envs,
            config.ppo.num_steps,
            config.num_updates(),
            config.ppo.total_timesteps,
            crate::machine::Machine::current()
        );
        Ok(Progress {
            start: Instant::now(),
            start_step,
            log_every: config.run.log_every,
            curve,
            curve_path,
            error: None,
        })
    }

    fn record(&mut self, log: &UpdateLog) -> ControlFlow<()> {
        let wall = self.start.elapsed().as_secs_f64();
        let sps = (log.global_step - self.start_step) as f64 / wall.max(1e-9);
        if log.update.is_multiple_of(self.log_every) {
            let ret = log.mean_return.map_or("     n/a".into(), |r| format!("{r:8.2}"));
            let len = log.mean_length.map_or("  n/a".into(), |l| format!("{l:5.0}"));
            eprintln!(
                "update {:5} step {:9} return {ret} len {len} eps {:4} pi {:+.4} v {:.4} ent {:.3} kl {:.4} clip {:.3} | {:6.0} steps/s",
                log.update,
                log.global_step,
                log.episodes,
                log.policy_loss,
                log.value_loss,
                log.entropy,
                log.approx_kl,
                log.clipfrac,
                sps
            );
        }
        let opt = |x: Option<f64>| x.map_or(String::new(), |v| v.to_string());
        let [rv, rs, ro, rc] = log.reward_terms;
        let line = format!(
            "{},{},{:.3},{},{},{},{},{},{},{},{},{rv},{rs},{ro},{rc}",
            log.update,
            log.global_step,
            wall,
            opt(log.mean_return),
            opt(log.mean_length),
            log.episodes,
            log.policy_loss,
            log.value_loss,
            log.entropy,
            log.approx_kl,
            log.clipfrac
        );
        if let Err(e) = writeln!(self.curve, "{line}") {
            self.error =
                Some(anyhow::Error::from(e).context(format!("cannot append to {}", self.curve_path.display())));
            return ControlFlow::Break(());
        }
        ControlFlow::Continue(())
    }

    /// Saves a periodic checkpoint when one is due; stops the run if saving fails.
    fn checkpoint(
        &mut self,
        due: bool,
        save: impl FnOnce() -> Result<(), learner::checkpoint::CheckpointError>,
    ) -> ControlFlow<()> {
        if due && let Err(e) = save() {
            self.error = Some(e.into());
            return ControlFlow::Break(());
        }
        ControlFlow::Continue(())
    }

    fn finish(self) -> anyhow::Result<()> {
        match self.error {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}

/// Runs `quadtrack train`.
pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    let device = Device::flex().autodiff();
    match args.stage {
        Stage::Teacher => run_teacher(&args, &device),
        Stage::Student => run_student(&args, &device),
    }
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
    let mut progress = Progress::new(&args.out, &config, state.global_step, "teacher")?;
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
    let mut progress = Progress::new(&args.out, &config, state.global_step, "student")?;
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
