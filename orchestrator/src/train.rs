//! `quadtrack train`: the single-process teacher run, with a log line per update, a CSV of the
//! learning curve and a checkpoint at the end.

use std::io::Write;
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use burn::tensor::Device;
use learner::config::TrainConfig;

/// Arguments of `quadtrack train`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Training config (TOML); the defaults when absent.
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
}

/// Runs `quadtrack train`.
pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    let device = Device::flex().autodiff();
    let (mut config, state) = match &args.resume {
        Some(dir) => learner::checkpoint::load_teacher(dir, &device).with_context(|| format!("cannot resume from {}", dir.display()))?,
        None => {
            let config = match &args.config {
                Some(path) => {
                    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read config {}", path.display()))?;
                    TrainConfig::from_toml_str(&text).with_context(|| format!("config {}", path.display()))?
                }
                None => TrainConfig::default(),
            };
            let state = learner::train::init_teacher(&config, &device)?;
            (config, state)
        }
    };
    if let Some(steps) = args.total_timesteps {
        config.ppo.total_timesteps = steps;
    }
    config.validate()?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let curve_path = args.out.join("curve.csv");
    let mut curve = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&curve_path)
        .with_context(|| format!("cannot open {}", curve_path.display()))?;
    if curve.metadata().map(|m| m.len() == 0).unwrap_or(true) {
        writeln!(curve, "update,global_step,wall_s,mean_return,mean_length,episodes,policy_loss,value_loss,entropy,approx_kl,clipfrac")?;
    }
    eprintln!(
        "training the teacher: {} envs x {} steps, {} updates, {} steps; machine: {}",
        config.ppo.num_envs,
        config.ppo.num_steps,
        config.num_updates(),
        config.ppo.total_timesteps,
        crate::machine::Machine::current()
    );
    let start = Instant::now();
    let start_step = state.global_step;
    let mut write_error = None;
    let every = config.run.checkpoint_every;
    let out = args.out.clone();
    let config_for_saves = config.clone();
    let state = learner::train::train_teacher(&config, state, &device, |log, state| {
        let wall = start.elapsed().as_secs_f64();
        let sps = (log.global_step - start_step) as f64 / wall.max(1e-9);
        if log.update % config.run.log_every == 0 {
            let ret = log.mean_return.map_or("     n/a".into(), |r| format!("{r:8.2}"));
            let len = log.mean_length.map_or("  n/a".into(), |l| format!("{l:5.0}"));
            eprintln!(
                "update {:5} step {:9} return {ret} len {len} eps {:4} pi {:+.4} v {:.4} ent {:.3} kl {:.4} clip {:.3} | {:6.0} steps/s",
                log.update, log.global_step, log.episodes, log.policy_loss, log.value_loss, log.entropy, log.approx_kl, log.clipfrac, sps
            );
        }
        let line = format!(
            "{},{},{:.3},{},{},{},{},{},{},{},{}",
            log.update,
            log.global_step,
            wall,
            log.mean_return.map_or(String::new(), |r| r.to_string()),
            log.mean_length.map_or(String::new(), |l| l.to_string()),
            log.episodes,
            log.policy_loss,
            log.value_loss,
            log.entropy,
            log.approx_kl,
            log.clipfrac
        );
        if let Err(e) = writeln!(curve, "{line}") {
            write_error = Some(anyhow::Error::from(e).context(format!("cannot append to {}", curve_path.display())));
            return ControlFlow::Break(());
        }
        if every > 0 && log.update % every == 0 {
            if let Err(e) = learner::checkpoint::save_teacher(&out, &config_for_saves, state) {
                write_error = Some(e.into());
                return ControlFlow::Break(());
            }
        }
        ControlFlow::Continue(())
    })?;
    if let Some(e) = write_error {
        return Err(e);
    }
    learner::checkpoint::save_teacher(&args.out, &config, &state)?;
    eprintln!("saved checkpoint to {} after {:.0} s", args.out.display(), start.elapsed().as_secs_f64());
    Ok(())
}
