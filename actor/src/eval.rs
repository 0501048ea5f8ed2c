//! Evaluation of a trained policy, teacher or student: complete episodes on fresh seeds, with
//! the mean action or sampled ones, and how they ended. `quadtrack eval` and the evaluation
//! during training ([`evaluate_trained`]) are the same function of the weights and the seed;
//! [`record_episode`] keeps one episode's every moment for pictures.

use burn::tensor::Device;
use nets::normalize::RunningMeanStd;
use nets::policy::{ActorCritic, ObsRows, sample};
use nets::{Stage, TrainConfig};
use rand::SeedableRng;
use rand_pcg::Pcg64;
use sim::math::{Vec2, Vec3};
use sim::obstacles::Sphere;
pub use sim::reward::Ending;
use sim::{ACTION_LEN, Env, ObsBuffers, OwnedBuffers, RewardTerms, SimConfig, SimModel, VecEnv};

use crate::ActorError;

/// What an evaluation found.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct EvalReport {
    /// Episodes completed.
    pub episodes: usize,
    /// Mean undiscounted return.
    pub mean_return: f64,
    /// Standard deviation of the return.
    pub std_return: f64,
    /// Mean episode length in control steps.
    pub mean_length: f64,
    /// Fraction of episodes that reached the time limit.
    pub truncated_fraction: f64,
    /// Fraction that ended in a collision.
    pub collision_fraction: f64,
    /// Fraction that ended by leaving the distance band.
    pub distance_fraction: f64,
    /// Fraction of steps with the line of sight occluded.
    pub occluded_step_fraction: f64,
    /// Every episode's return, in the order the episodes ended.
    pub returns: Vec<f64>,
}

/// The seed of evaluation episodes unless told otherwise (its streams are not training's).
pub const EVAL_SEED: u64 = 1_000_003;

/// Environments evaluated side by side for a stage: the batch the network sees per step.
pub fn eval_envs(stage: Stage) -> usize {
    match stage {
        Stage::Teacher => 64,
        Stage::Student => 32,
    }
}

/// Evaluates a trained policy as the run's config says it acts: its observation statistics if
/// the config normalises, [`eval_envs`] environments, `episodes` episodes seeded from `seed`.
pub fn evaluate_trained<P: ActorCritic>(
    config: &TrainConfig,
    model: &P,
    obs_rms: &RunningMeanStd,
    episodes: usize,
    deterministic: bool,
    seed: u64,
) -> Result<EvalReport, ActorError> {
    evaluate_trained_observed(config, model, obs_rms, episodes, deterministic, seed, &mut |_| {})
}

/// [`evaluate_trained`], calling `on_episode` with the number of episodes finished so far each
/// time one ends (for a progress bar).
pub fn evaluate_trained_observed<P: ActorCritic>(
    config: &TrainConfig,
    model: &P,
    obs_rms: &RunningMeanStd,
    episodes: usize,
    deterministic: bool,
    seed: u64,
    on_episode: &mut dyn FnMut(usize),
) -> Result<EvalReport, ActorError> {
    let rms = config.ppo.normalize_obs.then_some(obs_rms);
    let episodes = Episodes { count: episodes, envs: eval_envs(P::STAGE), deterministic, seed };
    evaluate_observed(&config.sim, model, rms, episodes, on_episode)
}

/// Runs `episodes` fresh episodes of `model` (either stage) in at most `envs` parallel
/// environments seeded from `seed`, normalising its features with `obs_rms` if given; with
/// `deterministic`, the mean action is executed, else a sample. Each environment contributes its
/// first episodes, as many as the others (one more for the first `episodes % envs`), so that
/// short episodes are not over-counted by finishing first.
pub fn evaluate<P: ActorCritic>(
    sim: &SimConfig,
    model: &P,
    obs_rms: Option<&RunningMeanStd>,
    episodes: usize,
    envs: usize,
    deterministic: bool,
    seed: u64,
) -> Result<EvalReport, ActorError> {
    evaluate_observed(sim, model, obs_rms, Episodes { count: episodes, envs, deterministic, seed }, &mut |_| {})
}

fn evaluate_observed<P: ActorCritic>(
    sim: &SimConfig,
    model: &P,
    obs_rms: Option<&RunningMeanStd>,
    episodes: Episodes,
    on_episode: &mut dyn FnMut(usize),
) -> Result<EvalReport, ActorError> {
    let envs = episodes.envs.clamp(1, episodes.count.max(1));
    let policy = model.valid();
    let means = |obs: &OwnedBuffers| mean_actions(&policy, obs_rms, obs, envs);
    let stages = (P::STAGE == Stage::Teacher, P::STAGE == Stage::Student);
    evaluate_with(sim, stages, policy.log_std_host(), means, Episodes { envs, ..episodes }, on_episode)
}

/// What an evaluation runs: how many episodes in how many environments side by side, with the
/// mean action or sampled ones, seeded from what.
struct Episodes {
    count: usize,
    envs: usize,
    deterministic: bool,
    seed: u64,
}

/// The mean actions of `policy` for the `envs` observations in `obs`, its features normalised
/// with `obs_rms` if given: what the policy does when it acts deterministically.
fn mean_actions<P: ActorCritic>(
    policy: &P,
    obs_rms: Option<&RunningMeanStd>,
    obs: &OwnedBuffers,
    envs: usize,
) -> Vec<f32> {
    let mut features = match P::STAGE {
        Stage::Teacher => obs.teacher.clone(),
        Stage::Student => obs.proprio.clone(),
    };
    if let Some(rms) = obs_rms {
        rms.normalise_in_place(&mut features);
    }
    let rows = match P::STAGE {
        Stage::Teacher => ObsRows { state: &features, depth: &[], proprio: &[] },
        Stage::Student => ObsRows { state: &[], depth: &obs.depth, proprio: &features },
    };
    policy.decide(rows, envs, &Device::flex()).means
}

/// The evaluation loop; `means` maps the batch's observations to the policy's mean actions.
#[allow(clippy::too_many_arguments)] // private, called from `evaluate` only
fn evaluate_with(
    sim: &SimConfig,
    (teacher, student): (bool, bool),
    log_std: Vec<f32>,
    mut means: impl FnMut(&OwnedBuffers) -> Vec<f32>,
    Episodes { count: episodes, envs, deterministic, seed }: Episodes,
    on_episode: &mut dyn FnMut(usize),
) -> Result<EvalReport, ActorError> {
    let quota: Vec<usize> = (0..envs).map(|e| episodes / envs + usize::from(e < episodes % envs)).collect();
    let mut counted = vec![0usize; envs];
    let mut batch = VecEnv::new(SimModel::new(sim.clone())?, envs, seed);
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut out = OwnedBuffers::new(&batch, teacher, student);
    let (mut actions, mut logp) = (vec![0.0f32; envs * ACTION_LEN], vec![0.0f32; envs]);
    let (mut returns, mut lengths) = (vec![0.0f64; envs], vec![0usize; envs]);
    let mut done: Vec<(f64, usize)> = Vec::new();
    let (mut truncations, mut collisions, mut distance, mut occluded, mut steps) = (0, 0, 0, 0usize, 0usize);
    batch.observe(ObsBuffers { teacher: &mut out.teacher, proprio: &mut out.proprio, depth: &mut out.depth })?;
    while done.len() < episodes {
        let means = means(&out);
        if deterministic {
            actions.copy_from_slice(&means);
        } else {
            sample(&means, &log_std, &mut rng, &mut actions, &mut logp);
        }
        batch.step(&actions, out.step_buffers())?;
        let (terms, terminated, truncated) = (&out.reward_terms, &out.terminated, &out.truncated);
        for e in 0..envs {
            // An environment that has run its share steps on, unrecorded.
            if counted[e] == quota[e] {
                continue;
            }
            // The paper's R, without the learning-only shaping, so that runs trained with and
            // without it are scored alike.
            returns[e] += terms[e].total() as f64;
            lengths[e] += 1;
            steps += 1;
            occluded += (terms[e].occlusion < 0.0) as usize;
            if terminated[e] == 1 || truncated[e] == 1 {
                counted[e] += 1;
                done.push((returns[e], lengths[e]));
                on_episode(done.len());
                match Ending::of(&terms[e], truncated[e] == 1) {
                    Ending::TimeLimit => truncations += 1,
                    Ending::Collision => collisions += 1,
                    Ending::DistanceBand => distance += 1,
                }
                (returns[e], lengths[e]) = (0.0, 0);
            }
        }
    }
    let n = done.len() as f64;
    let mean_return = done.iter().map(|d| d.0).sum::<f64>() / n;
    Ok(EvalReport {
        episodes: done.len(),
        mean_return,
        std_return: (done.iter().map(|d| (d.0 - mean_return).powi(2)).sum::<f64>() / n).sqrt(),
        mean_length: done.iter().map(|d| d.1 as f64).sum::<f64>() / n,
        truncated_fraction: truncations as f64 / n,
        collision_fraction: collisions as f64 / n,
        distance_fraction: distance as f64 / n,
        occluded_step_fraction: occluded as f64 / steps.max(1) as f64,
        returns: done.iter().map(|d| d.0).collect(),
    })
}

/// Where things were at one moment of a recorded episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Moment {
    /// The tracker's position.
    pub tracker: Vec3,
    /// The target's centre.
    pub target: Vec3,
    /// Where the target was driving to.
    pub goal: Vec2,
}

/// One episode of a trained policy, step by step: what `quadtrack render` draws.
#[derive(Debug, Clone)]
pub struct EpisodeRecord {
    /// The episode's obstacles.
    pub obstacles: Vec<Sphere>,
    /// The moment before the first step, then the one after every step.
    pub moments: Vec<Moment>,
    /// Every step's reward, term by term.
    pub rewards: Vec<RewardTerms>,
    /// For a student, the depth image (normalised, row-major) each step acted on; empty for a teacher.
    pub depth: Vec<Vec<f32>>,
    /// How it ended.
    pub ending: Ending,
}

impl EpisodeRecord {
    /// The undiscounted return.
    pub fn episode_return(&self) -> f64 {
        self.rewards.iter().map(|r| r.total() as f64).sum()
    }
}

/// Records the first episode of environment 0 of an evaluation seeded with `seed` (the episode
/// `quadtrack eval --seed` starts with), the policy acting as `evaluate_trained` lets it.
pub fn record_episode<P: ActorCritic>(
    config: &TrainConfig,
    model: &P,
    obs_rms: &RunningMeanStd,
    deterministic: bool,
    seed: u64,
) -> Result<EpisodeRecord, ActorError> {
    let rms = config.ppo.normalize_obs.then_some(obs_rms);
    let policy = model.valid();
    let log_std = policy.log_std_host();
    let student = P::STAGE == Stage::Student;
    let mut batch = VecEnv::new(SimModel::new(config.sim.clone())?, 1, seed);
    let mut out = OwnedBuffers::new(&batch, !student, student);
    let mut rng = Pcg64::seed_from_u64(seed);
    let (mut actions, mut logp) = ([0.0f32; ACTION_LEN], [0.0f32]);
    batch.observe(ObsBuffers { teacher: &mut out.teacher, proprio: &mut out.proprio, depth: &mut out.depth })?;
    let moment = |env: &Env, model: &SimModel| Moment {
        tracker: env.quad.position,
        target: env.target_position(model),
        goal: env.target.goal,
    };
    // A copy of the environment stepped in lockstep (the simulator is deterministic) keeps the
    // episode's last moment, which the batch replaces with the next episode's start.
    let mut shadow = batch.envs()[0].clone();
    let mut record = EpisodeRecord {
        obstacles: shadow.obstacles.clone(),
        moments: vec![moment(&shadow, batch.model())],
        rewards: Vec::new(),
        depth: Vec::new(),
        ending: Ending::TimeLimit,
    };
    loop {
        let means = mean_actions(&policy, rms, &out, 1);
        if deterministic {
            actions.copy_from_slice(&means);
        } else {
            sample(&means, &log_std, &mut rng, &mut actions, &mut logp);
        }
        if student {
            record.depth.push(out.depth.clone());
        }
        batch.step(&actions, out.step_buffers())?;
        shadow.step(batch.model(), &actions);
        record.rewards.push(out.reward_terms[0]);
        record.moments.push(moment(&shadow, batch.model()));
        let (terminated, truncated) = (out.terminated[0] == 1, out.truncated[0] == 1);
        if terminated || truncated {
            record.ending = Ending::of(&out.reward_terms[0], truncated);
            return Ok(record);
        }
    }
}

/// A short rollout of a policy's mean actions from a known seed: the raw observations it saw and
/// the means it gave. Shipped inside an export, it lets any other runtime of the policy (the
/// Python package, an ONNX graph on a drone) check itself against this one, and the Python
/// environment check its episodes against this simulator's.
#[derive(Debug, Clone)]
pub struct Probe {
    /// Environments side by side.
    pub envs: usize,
    /// Control steps recorded.
    pub steps: usize,
    /// The seed the environments were built with.
    pub seed: u64,
    /// The teacher's state rows, `[steps * envs, TEACHER_LEN]` (empty for a student).
    pub teacher: Vec<f32>,
    /// The student's proprioception rows, `[steps * envs, PROPRIO_LEN]` (empty for a teacher).
    pub proprio: Vec<f32>,
    /// The student's depth images, `[steps * envs, height * width]` (empty for a teacher).
    pub depth: Vec<f32>,
    /// The policy's mean actions, `[steps * envs, ACTION_LEN]`: also the actions executed.
    pub means: Vec<f32>,
}

/// Runs `steps` control steps of `model`'s mean actions in `envs` environments seeded with
/// `seed`, normalising as the run's config says, and keeps what went in and came out.
pub fn probe<P: ActorCritic>(
    config: &TrainConfig,
    model: &P,
    obs_rms: &RunningMeanStd,
    envs: usize,
    steps: usize,
    seed: u64,
) -> Result<Probe, ActorError> {
    let rms = config.ppo.normalize_obs.then_some(obs_rms);
    let policy = model.valid();
    let (teacher, student) = (P::STAGE == Stage::Teacher, P::STAGE == Stage::Student);
    let mut batch = VecEnv::new(SimModel::new(config.sim.clone())?, envs, seed);
    let mut out = OwnedBuffers::new(&batch, teacher, student);
    let mut probe = Probe { envs, steps, seed, teacher: vec![], proprio: vec![], depth: vec![], means: vec![] };
    batch.observe(ObsBuffers { teacher: &mut out.teacher, proprio: &mut out.proprio, depth: &mut out.depth })?;
    for _ in 0..steps {
        let means = mean_actions(&policy, rms, &out, envs);
        probe.teacher.extend_from_slice(&out.teacher);
        probe.proprio.extend_from_slice(&out.proprio);
        probe.depth.extend_from_slice(&out.depth);
        batch.step(&means, out.step_buffers())?;
        probe.means.extend_from_slice(&means);
    }
    Ok(probe)
}
