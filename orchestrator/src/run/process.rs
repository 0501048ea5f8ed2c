//! The shells of the run's other processes, `quadtrack actor` and `quadtrack learner`, which
//! `quadtrack train` starts from its own executable: each reads its config, joins the run's
//! iceoryx2 scope, runs the actor or learner component and writes its summary file.

use std::path::{Path, PathBuf};

use anyhow::Context;
use burn::module::Module;
use burn::tensor::Device;
use learner::checkpoint;
use learner::{Learnable, LearnerSummary, Mode, RunState};
use link::ipc::{IpcActorLink, IpcLearnerLink, Scope};
use link::joined::JoinedLearnerLink;
use link::net::{Endpoint, NetActorLink, NetLearnerLink};
use link::wire::{PolicyId, RolloutLayout, encode_weights};
use nets::policy::Teacher;
use nets::snapshot::snapshot;
use nets::{CnnActorCritic, MlpActorCritic, Stage, TrainConfig};
use sim::TomlConfig;

use crate::run::bookkeeping::train_with_progress;
use crate::run::router::{listening_router, router};
use crate::watch::console::Display;

/// Command-line arguments of an actor process.
#[derive(Debug, Clone, clap::Args)]
pub struct ActorArgs {
    /// The run to join (names its iceoryx2 scope).
    #[arg(long)]
    pub run: String,
    /// The run's training config (TOML), as the learner reads it.
    #[arg(long)]
    pub config: PathBuf,
    /// This actor's id, 0-based and unique in the run.
    #[arg(long)]
    pub id: u32,
    /// Environments this actor runs.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub envs: u32,
    /// Which policy the run trains: teacher or student.
    #[arg(long)]
    pub stage: Stage,
    /// The teacher checkpoint the student's variant PPO mixes in.
    #[arg(long)]
    pub teacher: Option<PathBuf>,
    /// Write the final counters to this JSON file.
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// Join over the network through the run's router at this endpoint (an actor of `quadtrack
    /// actors` on another host) instead of over this machine's shared memory.
    #[arg(long)]
    pub connect: Option<Endpoint>,
    /// The number of this actor's host in the run (with --connect).
    #[arg(long, default_value_t = 0, requires = "connect")]
    pub host_index: u32,
    /// The security file of this machine's zenoh sessions (with --connect).
    #[arg(long, requires = "connect")]
    pub security: Option<PathBuf>,
    /// Threads of this actor's pool (what its launcher passes: [`actor_threads`] of the run's
    /// config and the host's actor count); one per core if not given.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub threads: Option<u32>,
}

/// The threads of each of a host's `local_actors` actor processes: `runtime.actor_threads`, or
/// when that is 0 the host's cores shared evenly among them (at least one each), so that they
/// do not make more threads than cores between them.
pub fn actor_threads(runtime: &nets::config::RuntimeConfig, local_actors: usize) -> u32 {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = if runtime.actor_threads > 0 { runtime.actor_threads } else { cores / local_actors.max(1) };
    threads.max(1) as u32
}

impl ActorArgs {
    /// The command line (after the executable) that starts an actor process with these
    /// arguments: the one place the orchestrator and `quadtrack actors` spell it.
    pub fn command_line(&self) -> Vec<String> {
        let mut args = vec![
            "actor".to_string(),
            "--run".into(),
            self.run.clone(),
            "--config".into(),
            self.config.display().to_string(),
            "--id".into(),
            self.id.to_string(),
            "--envs".into(),
            self.envs.to_string(),
            "--stage".into(),
            self.stage.to_string(),
        ];
        if let Some(threads) = self.threads {
            args.extend(["--threads".to_string(), threads.to_string()]);
        }
        let paths = [("--teacher", &self.teacher), ("--summary", &self.summary)];
        for (flag, path) in paths {
            if let Some(path) = path {
                args.extend([flag.to_string(), path.display().to_string()]);
            }
        }
        if let Some(endpoint) = &self.connect {
            args.extend(["--connect".to_string(), endpoint.to_string()]);
            args.extend(["--host-index".to_string(), self.host_index.to_string()]);
            if let Some(file) = &self.security {
                args.extend(["--security".to_string(), file.display().to_string()]);
            }
        }
        args
    }
}

/// Command-line arguments of a learner process.
#[derive(Debug, Clone, clap::Args)]
pub struct LearnerArgs {
    /// The run to serve (names its iceoryx2 scope).
    #[arg(long)]
    pub run: String,
    /// The run's training config (TOML).
    #[arg(long)]
    pub config: PathBuf,
    /// Directory for checkpoints and the learning curve.
    #[arg(long)]
    pub out: PathBuf,
    /// Which policy to train: teacher or student (the variant PPO or the PPO baseline, as the
    /// config says).
    #[arg(long)]
    pub stage: Stage,
    /// Continue from the checkpoint in `--out` instead of starting fresh.
    #[arg(long)]
    pub resume: bool,
    /// The student's teacher checkpoint, whose reward scale a fresh student run takes.
    #[arg(long)]
    pub teacher: Option<PathBuf>,
    /// Write the final counters to this JSON file.
    #[arg(long)]
    pub summary: Option<PathBuf>,
    /// Receive and discard chunks without training (for `bench scaling`): each full batch still
    /// counts as an update and publishes a new version, so actors run as in training.
    #[arg(long)]
    pub collect_only: bool,
    /// Which learner process of the run this is: 0 for the first, one more for each restart
    /// (the first of its policies' names, so the actors tell a restarted learner's versions
    /// from the earlier ones).
    #[arg(long, default_value_t = 0)]
    pub generation: u32,
    /// A log line every this many updates (0: none, when the orchestrator draws the terminal
    /// view); the config's `run.log_every` when absent.
    #[arg(long)]
    pub log_every: Option<usize>,
    /// Also take chunks from remote actors: the run's router listens on this machine at this
    /// endpoint (`train --listen`), and the learner listens for the actors at its port + 1.
    #[arg(long)]
    pub listen: Option<Endpoint>,
    /// The security file of this machine's zenoh sessions (with --listen).
    #[arg(long, requires = "listen")]
    pub security: Option<PathBuf>,
}

/// The behaviour of a stage's actors: the teacher mixing of the variant PPO and DAgger, or plain PPO.
pub fn behavior_for(
    config: &TrainConfig,
    stage: Stage,
    teacher: Option<&Path>,
) -> anyhow::Result<Box<dyn actor::Behavior>> {
    if stage == Stage::Teacher || !config.student.algorithm.mixes_teacher() {
        return Ok(Box::new(actor::OnPolicy));
    }
    let Some(dir) = teacher else {
        anyhow::bail!(
            "a student that mixes in its teacher (student.algorithm \"variant_ppo\" or \"dagger\") needs --teacher DIR (or set student.algorithm = \"ppo\" for the baseline)"
        );
    };
    let teacher = load_teacher(dir)?;
    Ok(Box::new(actor::TeacherMixing::new(teacher, config.student.advantage_values, Device::flex())))
}

/// The frozen teacher saved in `dir`.
pub fn load_teacher(dir: &Path) -> anyhow::Result<Teacher> {
    let (config, state) = checkpoint::load::<MlpActorCritic>(dir, &Device::flex())
        .with_context(|| format!("cannot load the teacher {}", dir.display()))?;
    Ok(Teacher { model: state.model.valid(), obs_rms: state.obs_rms, normalize_obs: config.ppo.normalize_obs })
}

/// `quadtrack actor`: an actor process of a run, which stops with the orchestrator.
pub fn actor_process(args: &ActorArgs) -> anyhow::Result<()> {
    die_with_parent()?;
    let summary = run_actor(args)?;
    link::log_line(format_args!("{} steps in {} chunks", summary.metrics.env_steps, summary.metrics.chunks_sent));
    Ok(())
}

/// `quadtrack learner`: the learner process of a run, which stops with the orchestrator.
pub fn learner_process(args: &LearnerArgs) -> anyhow::Result<()> {
    die_with_parent()?;
    let summary = run_learner(args)?;
    link::log_line(format_args!("{} updates, {} env steps", summary.metrics.updates, summary.metrics.global_step));
    Ok(())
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

/// Acts until the learner finishes or a stop is requested.
fn run_actor(args: &ActorArgs) -> anyhow::Result<actor::ActorSummary> {
    let config = TrainConfig::read(&args.config)?;
    take_actor_share(config.runtime.actor_nice, args.threads)?;
    let envs = args.envs as usize;
    let behavior = behavior_for(&config, args.stage, args.teacher.as_deref())?;
    let pixels = (config.sim.camera.width_px * config.sim.camera.height_px) as usize;
    let layout = RolloutLayout::new(args.stage, config.ppo.num_steps, envs, pixels);
    let scope = Scope::new(&args.run)?;
    let summary = match &args.connect {
        None => act_over(&config, args, behavior, &mut IpcActorLink::connect(&scope, args.id, layout.len())?)?,
        Some(endpoint) => {
            let router = router(endpoint, args.security.as_deref())?;
            let mut config = config.clone();
            config.runtime.actor_run_ahead = config.runtime.remote_actor_run_ahead;
            act_over(
                &config,
                args,
                behavior,
                &mut NetActorLink::connect(&router, &args.run, args.id, args.host_index)?,
            )?
        }
    };
    if let Some(path) = &args.summary {
        crate::files::write_json(path, &summary)?;
    }
    Ok(summary)
}

/// Gives this actor process its share of the machine: its niceness (`runtime.actor_nice`),
/// then its thread pool of `threads` (rayon's default without), whose threads take the niceness
/// of the thread that makes them (on Linux a niceness belongs to a thread). Must run before
/// anything uses rayon.
fn take_actor_share(nice: i32, threads: Option<u32>) -> anyhow::Result<()> {
    if nice != 0 {
        // SAFETY: setpriority takes plain integers and touches no memory of ours; who = 0 is the
        // calling thread.
        let status = unsafe { nix::libc::setpriority(nix::libc::PRIO_PROCESS, 0, nice) };
        anyhow::ensure!(
            status == 0,
            "cannot set the actor's niceness to {nice} (runtime.actor_nice): {}",
            std::io::Error::last_os_error()
        );
    }
    if let Some(threads) = threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads as usize)
            .build_global()
            .context("cannot make the actor's thread pool")?;
    }
    Ok(())
}

fn act_over(
    config: &TrainConfig,
    args: &ActorArgs,
    behavior: Box<dyn actor::Behavior>,
    link: &mut impl link::ActorLink,
) -> anyhow::Result<actor::ActorSummary> {
    let envs = args.envs as usize;
    Ok(match args.stage {
        Stage::Teacher => actor::act::<MlpActorCritic>(config, args.id, envs, behavior, link)?,
        Stage::Student => actor::act::<CnnActorCritic>(config, args.id, envs, behavior, link)?,
    })
}

/// Serves the run's scope, trains and checkpoints into `--out`.
fn run_learner(args: &LearnerArgs) -> anyhow::Result<LearnerSummary> {
    let config = TrainConfig::read(&args.config)?;
    let summary = match args.stage {
        Stage::Teacher => serve::<MlpActorCritic>(args, &config)?,
        Stage::Student => serve::<CnnActorCritic>(args, &config)?,
    };
    if let Some(path) = &args.summary {
        crate::files::write_json(path, &summary)?;
    }
    Ok(summary)
}

fn serve<M: Learnable>(args: &LearnerArgs, config: &TrainConfig) -> anyhow::Result<LearnerSummary> {
    let device = Device::flex().autodiff();
    let state = initial_state::<M>(config, args.resume.then_some(&args.out), args.teacher.as_deref(), &device)?;
    let weights_len =
        encode_weights(&snapshot(&state.model.valid(), &state.obs_rms, &state.return_rms)?, PolicyId::default(), 0)
            .1
            .len();
    let scope = Scope::new(&args.run)?;
    // Room to spare in case the encoding of the statistics grows by a few bytes.
    let local = IpcLearnerLink::connect(&scope, weights_len + 4096)?;
    match &args.listen {
        None => serve_over(args, config, state, &device, local),
        Some(endpoint) => {
            let router = listening_router(endpoint, args.security.as_deref())?;
            let remote = NetLearnerLink::connect(&router, &args.run)?;
            serve_over(args, config, state, &device, JoinedLearnerLink::new(local, remote))
        }
    }
}

fn serve_over<M: Learnable, L: link::LearnerLink>(
    args: &LearnerArgs,
    config: &TrainConfig,
    state: RunState<M>,
    device: &Device,
    mut link: L,
) -> anyhow::Result<LearnerSummary> {
    let mode = if args.collect_only { Mode::CollectOnly } else { Mode::Train };
    let machine = format!("pid {}", std::process::id());
    let what = format!("{} (multi-process learner)", args.stage);
    let display = match args.log_every {
        Some(0) => Display::Quiet,
        Some(every) => Display::Lines(every),
        None => Display::Lines(config.run.log_every),
    };
    let (_, summary) =
        train_with_progress::<M, _>(config, state, &args.out, &what, &machine, display, |state, on_update| {
            Ok(learner::learn(config, state, device, &mut link, mode, args.generation, on_update)?)
        })?;
    Ok(summary)
}

/// The config of a student without a config of its own, from the checkpoint of its teacher
/// ([`TrainConfig::for_student`]).
pub fn student_config_of(teacher: &Path) -> anyhow::Result<TrainConfig> {
    let config = checkpoint::load_config(teacher)
        .with_context(|| format!("cannot read the teacher's config in {}", teacher.display()))?;
    Ok(config.for_student())
}

/// The state saved in `resume`, or a fresh one for `config`; a fresh student takes the reward
/// scale of its `teacher` (required), frozen, so that V_ξ and its rewards share one scale, and a
/// state critic starts as the teacher's value function (`model.student.critic_from_teacher`).
pub fn initial_state<M: Learnable>(
    config: &TrainConfig,
    resume: Option<&PathBuf>,
    teacher: Option<&Path>,
    device: &Device,
) -> anyhow::Result<RunState<M>> {
    if let Some(dir) = resume {
        return Ok(checkpoint::load::<M>(dir, device)
            .with_context(|| format!("cannot resume from {}", dir.display()))?
            .1);
    }
    let mut state = RunState::<M>::init(config, device)?;
    if M::STAGE == Stage::Student {
        let Some(dir) = teacher else {
            anyhow::bail!("the student stage needs --teacher DIR: its rewards are scaled as its teacher's were");
        };
        let teacher = student_teacher(config, dir, device)?;
        state.return_rms = teacher.return_rms;
        state.model = state.model.start_from_teacher(&teacher.model, config)?;
    }
    Ok(state)
}

/// The teacher saved in `dir`, on `device`, checked fit to teach a student of `config`: the
/// student must scale rewards if and only if its teacher did, since it divides its rewards by the
/// teacher's return statistics.
fn student_teacher(config: &TrainConfig, dir: &Path, device: &Device) -> anyhow::Result<RunState<MlpActorCritic>> {
    let (teacher_config, teacher) = checkpoint::load::<MlpActorCritic>(dir, device)
        .with_context(|| format!("cannot load the teacher {}", dir.display()))?;
    anyhow::ensure!(
        teacher_config.ppo.scale_rewards == config.ppo.scale_rewards,
        "ppo.scale_rewards is {} but the teacher in {} was trained with {}: the student's rewards must be on its teacher's scale",
        config.ppo.scale_rewards,
        dir.display(),
        teacher_config.ppo.scale_rewards
    );
    Ok(teacher)
}
