//! A batch of environments stepped together, with auto-reset, writing into caller-owned buffers.
//!
//! Every buffer is struct-of-arrays, environment-major: observation `i` of a batch occupies
//! `[i * len, (i + 1) * len)`. That is the layout of one time step of a rollout, so an actor can
//! hand in slices of a loaned shared-memory sample and nothing is copied. An observation buffer
//! may be empty, and then that observation is not computed (the teacher state costs little; the
//! depth image is most of a student step). With the `parallel` feature the environments run on
//! rayon's current thread pool; each environment owns its random stream, so results are
//! bit-identical whatever the number of threads.

use crate::env::{Env, SimModel, StepOutcome};
use crate::obs::{PROPRIO_LEN, TEACHER_LEN};
use crate::quadrotor::ACTION_LEN;
use crate::reward::RewardTerms;

/// Observation buffers for a whole batch; each is empty (not wanted) or exactly batch-sized.
#[derive(Debug)]
pub struct ObsBuffers<'a> {
    /// Teacher states, `n * TEACHER_LEN`.
    pub teacher: &'a mut [f32],
    /// Proprioception blocks, `n * PROPRIO_LEN`.
    pub proprio: &'a mut [f32],
    /// Depth images, `n * camera pixels`.
    pub depth: &'a mut [f32],
}

/// Everything one batch step writes.
#[derive(Debug)]
pub struct StepBuffers<'a> {
    /// Observations after the step; for an environment whose episode ended, its next episode's first.
    pub obs: ObsBuffers<'a>,
    /// Last observations of episodes that ended this step (for bootstrapping on truncation);
    /// written only at those environments, and only for the kinds `obs` asks for. May be empty.
    pub final_obs: ObsBuffers<'a>,
    /// Reward of each environment, `n`.
    pub reward: &'a mut [f32],
    /// Reward terms of each environment, `n`.
    pub reward_terms: &'a mut [RewardTerms],
    /// 1 where the episode terminated, else 0, `n`.
    pub terminated: &'a mut [u8],
    /// 1 where the episode was truncated at the time limit, else 0, `n`.
    pub truncated: &'a mut [u8],
}

/// A buffer of the wrong size.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("buffer `{buffer}` holds {got} elements; expected {expected}")]
pub struct BufferError {
    /// Which buffer.
    pub buffer: &'static str,
    /// Its required length.
    pub expected: String,
    /// Its length.
    pub got: usize,
}

/// A batch of environments sharing one model.
#[derive(Debug, Clone)]
pub struct VecEnv {
    model: SimModel,
    envs: Vec<Env>,
}

/// Per-environment views of [`ObsBuffers`].
struct EnvObs<'a> {
    teacher: &'a mut [f32],
    proprio: &'a mut [f32],
    depth: &'a mut [f32],
}

impl EnvObs<'_> {
    fn write(&mut self, model: &SimModel, env: &Env) {
        if !self.teacher.is_empty() {
            env.write_teacher(model, self.teacher);
        }
        if !self.proprio.is_empty() {
            env.write_proprio(model, self.proprio);
        }
        if !self.depth.is_empty() {
            env.render_depth(model, self.depth);
        }
    }
}

impl VecEnv {
    /// `n` environments of a run seeded with `run_seed`, each at the start of its first episode.
    pub fn new(model: SimModel, n: usize, run_seed: u64) -> VecEnv {
        let envs = (0..n as u32).map(|i| Env::new(&model, run_seed, i)).collect();
        VecEnv { model, envs }
    }

    /// The shared model.
    pub fn model(&self) -> &SimModel {
        &self.model
    }

    /// The environments, for inspection.
    pub fn envs(&self) -> &[Env] {
        &self.envs
    }

    /// Environments in the batch.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// True for an empty batch.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    fn check(&self, name: &'static str, len: usize, per_env: usize, optional: bool) -> Result<(), BufferError> {
        let want = self.envs.len() * per_env;
        if len == want || (optional && len == 0) {
            Ok(())
        } else {
            let expected = if optional { format!("0 or {want}") } else { want.to_string() };
            Err(BufferError { buffer: name, expected, got: len })
        }
    }

    fn check_obs(&self, prefix: &'static [&'static str; 3], obs: &ObsBuffers<'_>) -> Result<(), BufferError> {
        self.check(prefix[0], obs.teacher.len(), TEACHER_LEN, true)?;
        self.check(prefix[1], obs.proprio.len(), PROPRIO_LEN, true)?;
        self.check(prefix[2], obs.depth.len(), self.model.camera.pixels(), true)
    }

    /// Writes every environment's current observation.
    pub fn observe(&self, obs: ObsBuffers<'_>) -> Result<(), BufferError> {
        self.check_obs(&["obs.teacher", "obs.proprio", "obs.depth"], &obs)?;
        let model = &self.model;
        let depth_len = model.camera.pixels();
        let n = self.envs.len();
        let views = per_env_seq(obs.teacher, TEACHER_LEN, n)
            .zip(per_env_seq(obs.proprio, PROPRIO_LEN, n))
            .zip(per_env_seq(obs.depth, depth_len, n));
        for (env, ((teacher, proprio), depth)) in self.envs.iter().zip(views) {
            EnvObs { teacher, proprio, depth }.write(model, env);
        }
        Ok(())
    }

    /// Steps every environment with its action (`n * ACTION_LEN` floats), resetting those whose
    /// episode ended, and writes the results.
    pub fn step(&mut self, actions: &[f32], out: StepBuffers<'_>) -> Result<(), BufferError> {
        self.check("actions", actions.len(), ACTION_LEN, false)?;
        self.check_obs(&["obs.teacher", "obs.proprio", "obs.depth"], &out.obs)?;
        self.check_obs(&["final_obs.teacher", "final_obs.proprio", "final_obs.depth"], &out.final_obs)?;
        self.check("reward", out.reward.len(), 1, false)?;
        self.check("reward_terms", out.reward_terms.len(), 1, false)?;
        self.check("terminated", out.terminated.len(), 1, false)?;
        self.check("truncated", out.truncated.len(), 1, false)?;
        step_all(&self.model, &mut self.envs, actions, out);
        Ok(())
    }
}

/// One environment's step: act, score, and on an episode's end record its final observation
/// and start the next.
#[allow(clippy::too_many_arguments)]
fn step_one(
    model: &SimModel,
    env: &mut Env,
    action: &[f32],
    mut obs: EnvObs<'_>,
    final_obs: EnvObs<'_>,
    reward: &mut f32,
    terms: &mut RewardTerms,
    terminated: &mut u8,
    truncated: &mut u8,
) {
    let action: &[f32; ACTION_LEN] = action.try_into().expect("actions are chunked by ACTION_LEN");
    let StepOutcome { terms: step_terms, terminated: ended, truncated: timed_out } = env.step(model, action);
    *reward = step_terms.learning_signal();
    *terms = step_terms;
    *terminated = ended as u8;
    *truncated = timed_out as u8;
    if ended || timed_out {
        // Only the kinds of observation the caller asked for in `obs` are recorded as final.
        let mut final_obs = EnvObs {
            teacher: if obs.teacher.is_empty() { &mut [] } else { final_obs.teacher },
            proprio: if obs.proprio.is_empty() { &mut [] } else { final_obs.proprio },
            depth: if obs.depth.is_empty() { &mut [] } else { final_obs.depth },
        };
        final_obs.write(model, env);
        env.reset(model);
    }
    obs.write(model, env);
}

/// `n` per-environment chunks of `buf`, or `n` empty slices when `buf` is empty.
fn per_env_seq<T>(buf: &mut [T], len: usize, n: usize) -> impl Iterator<Item = &mut [T]> {
    let chunks = if buf.is_empty() { 0 } else { n };
    buf.chunks_mut(len.max(1)).chain(std::iter::repeat_with(<&mut [T]>::default).take(n - chunks))
}

#[cfg(not(feature = "parallel"))]
fn step_all(model: &SimModel, envs: &mut [Env], actions: &[f32], out: StepBuffers<'_>) {
    let n = envs.len();
    let depth_len = model.camera.pixels();
    let obs = per_env_seq(out.obs.teacher, TEACHER_LEN, n)
        .zip(per_env_seq(out.obs.proprio, PROPRIO_LEN, n))
        .zip(per_env_seq(out.obs.depth, depth_len, n));
    let final_obs = per_env_seq(out.final_obs.teacher, TEACHER_LEN, n)
        .zip(per_env_seq(out.final_obs.proprio, PROPRIO_LEN, n))
        .zip(per_env_seq(out.final_obs.depth, depth_len, n));
    let scalars = out
        .reward
        .iter_mut()
        .zip(out.reward_terms.iter_mut())
        .zip(out.terminated.iter_mut().zip(out.truncated.iter_mut()));
    for (
        (((env, action), ((teacher, proprio), depth)), ((f_teacher, f_proprio), f_depth)),
        ((reward, terms), (terminated, truncated)),
    ) in envs.iter_mut().zip(actions.chunks_exact(ACTION_LEN)).zip(obs).zip(final_obs).zip(scalars)
    {
        let obs = EnvObs { teacher, proprio, depth };
        let final_obs = EnvObs { teacher: f_teacher, proprio: f_proprio, depth: f_depth };
        step_one(model, env, action, obs, final_obs, reward, terms, terminated, truncated);
    }
}

/// Most environments one rayon task steps. Rayon's adaptive splitting leaves about two leaf
/// tasks per thread, so the thread that finishes first idles for up to a quarter of a batch
/// step (an environment that resets costs several steps); small leaves let it steal the rest.
#[cfg(feature = "parallel")]
const PARALLEL_ENVS_PER_TASK: usize = 4;

#[cfg(feature = "parallel")]
fn step_all(model: &SimModel, envs: &mut [Env], actions: &[f32], out: StepBuffers<'_>) {
    use rayon::prelude::*;
    /// `n` per-environment chunks of `buf`, or `n` empty slices when `buf` is empty.
    fn per_env<T: Send>(buf: &mut [T], len: usize, n: usize) -> impl IndexedParallelIterator<Item = &mut [T]> {
        let chunks = if buf.is_empty() { 0 } else { n };
        buf.par_chunks_mut(len.max(1)).chain((0..n - chunks).into_par_iter().map(|_| <&mut [T]>::default()))
    }
    let n = envs.len();
    let depth_len = model.camera.pixels();
    let obs = (
        per_env(out.obs.teacher, TEACHER_LEN, n),
        per_env(out.obs.proprio, PROPRIO_LEN, n),
        per_env(out.obs.depth, depth_len, n),
    );
    let final_obs = (
        per_env(out.final_obs.teacher, TEACHER_LEN, n),
        per_env(out.final_obs.proprio, PROPRIO_LEN, n),
        per_env(out.final_obs.depth, depth_len, n),
    );
    let scalars = (
        out.reward.par_iter_mut(),
        out.reward_terms.par_iter_mut(),
        out.terminated.par_iter_mut(),
        out.truncated.par_iter_mut(),
    );
    (envs.par_iter_mut(), actions.par_chunks_exact(ACTION_LEN))
        .into_par_iter()
        .zip(obs.into_par_iter())
        .zip(final_obs.into_par_iter())
        .zip(scalars.into_par_iter())
        .with_max_len(PARALLEL_ENVS_PER_TASK)
        .for_each(
            |(
                (((env, action), (teacher, proprio, depth)), (f_teacher, f_proprio, f_depth)),
                (reward, terms, terminated, truncated),
            )| {
                let obs = EnvObs { teacher, proprio, depth };
                let final_obs = EnvObs { teacher: f_teacher, proprio: f_proprio, depth: f_depth };
                step_one(model, env, action, obs, final_obs, reward, terms, terminated, truncated);
            },
        );
}

/// Owned buffers for a whole batch, for callers that keep results in ordinary memory (tests,
/// benchmarks, evaluation, the actor's current step) rather than in a shared-memory sample.
#[derive(Debug, Clone)]
pub struct OwnedBuffers {
    /// Teacher states (empty unless asked for).
    pub teacher: Vec<f32>,
    /// Proprioception blocks (empty unless the student's observation is asked for).
    pub proprio: Vec<f32>,
    /// Depth images (empty unless the student's observation is asked for).
    pub depth: Vec<f32>,
    /// Final teacher states of episodes that ended.
    pub final_teacher: Vec<f32>,
    /// Final proprioception of episodes that ended.
    pub final_proprio: Vec<f32>,
    /// Final depth images of episodes that ended.
    pub final_depth: Vec<f32>,
    /// Rewards.
    pub reward: Vec<f32>,
    /// Reward terms.
    pub reward_terms: Vec<RewardTerms>,
    /// Termination flags.
    pub terminated: Vec<u8>,
    /// Truncation flags.
    pub truncated: Vec<u8>,
}

impl OwnedBuffers {
    /// Buffers for `envs`'s batch with the teacher's and/or the student's observations.
    pub fn new(envs: &VecEnv, teacher: bool, student: bool) -> OwnedBuffers {
        let n = envs.len();
        let sized = |wanted: bool, len: usize| vec![0.0f32; if wanted { n * len } else { 0 }];
        let pixels = envs.model().camera.pixels();
        OwnedBuffers {
            teacher: sized(teacher, TEACHER_LEN),
            proprio: sized(student, PROPRIO_LEN),
            depth: sized(student, pixels),
            final_teacher: sized(teacher, TEACHER_LEN),
            final_proprio: sized(student, PROPRIO_LEN),
            final_depth: sized(student, pixels),
            reward: vec![0.0; n],
            reward_terms: vec![RewardTerms::default(); n],
            terminated: vec![0; n],
            truncated: vec![0; n],
        }
    }

    /// Views for [`VecEnv::step`].
    pub fn step_buffers(&mut self) -> StepBuffers<'_> {
        StepBuffers {
            obs: ObsBuffers { teacher: &mut self.teacher, proprio: &mut self.proprio, depth: &mut self.depth },
            final_obs: ObsBuffers {
                teacher: &mut self.final_teacher,
                proprio: &mut self.final_proprio,
                depth: &mut self.final_depth,
            },
            reward: &mut self.reward,
            reward_terms: &mut self.reward_terms,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
        }
    }
}
