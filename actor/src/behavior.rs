//! What the executed actions are, beyond the acting policy's samples: the one place where the
//! student's variant PPO differs from plain PPO on the actor's side.

use burn::tensor::Device;
use nets::config::AdvantageValues;
use nets::policy::{Decision, Teacher, log_prob, sample};
use rand::Rng;
use rand_pcg::Pcg64;
use sim::ACTION_LEN;

/// One step's choice, for every environment of the actor.
pub struct Choice<'a> {
    /// Raw state observations (empty unless [`Behavior::reads_state`]).
    pub state: &'a [f32],
    /// The acting policy's means and values.
    pub policy: &'a Decision,
    /// The acting policy's log standard deviations.
    pub log_std: &'a [f32],
    /// Log-densities of the sampled actions under the acting policy.
    pub logp: &'a [f32],
    /// The sampled actions; replaced where another action is executed.
    pub actions: &'a mut [f32],
    /// Out: log-densities of the executed actions under the acting policy (π_θk).
    pub logp_behavior: &'a mut [f32],
    /// Out: their log-densities under the teacher (π_ξ); empty where the chunk has no such field.
    pub logp_teacher: &'a mut [f32],
    /// Out: the teacher's mean actions at the states, `[envs, ACTION_LEN]`; empty as `logp_teacher`.
    pub teacher_means: &'a mut [f32],
    /// Out: the teacher's log standard deviations there, `[envs, ACTION_LEN]`; empty as `logp_teacher`.
    pub teacher_log_std: &'a mut [f32],
    /// Out: the values the advantages are computed from.
    pub values: &'a mut [f32],
}

/// How an actor's executed actions come about, and which value function its advantages use.
pub trait Behavior {
    /// Whether it reads the state observations, which student chunks do not carry.
    fn reads_state(&self) -> bool;

    /// Called as each chunk starts, with ε of the acting policy's version.
    fn start_chunk(&mut self, eps: f64);

    /// Decides the executed actions of one step and records their densities and values.
    fn choose(&mut self, choice: Choice<'_>, rng: &mut Pcg64);

    /// Values of raw state rows under the value function the advantages use, when that is not
    /// the acting policy's own (`None`).
    fn values(&self, state: &[f32]) -> Option<Vec<f32>>;

    /// Normalises raw state rows in place as the teacher saw them, for the student's state
    /// critic (called only where [`Behavior::reads_state`]).
    fn normalise_state(&self, state: &mut [f32]);
}

/// Plain PPO: the policy's samples are executed and its own values bootstrap the advantages.
pub struct OnPolicy;

impl Behavior for OnPolicy {
    fn reads_state(&self) -> bool {
        false
    }

    fn start_chunk(&mut self, _eps: f64) {}

    fn choose(&mut self, choice: Choice<'_>, _rng: &mut Pcg64) {
        choice.logp_behavior.copy_from_slice(choice.logp);
        choice.logp_teacher.fill(0.0);
        choice.teacher_means.fill(0.0);
        choice.teacher_log_std.fill(0.0);
        choice.values.copy_from_slice(&choice.policy.values);
    }

    fn values(&self, _state: &[f32]) -> Option<Vec<f32>> {
        None
    }

    fn normalise_state(&self, _state: &mut [f32]) {}
}

/// The paper's variant PPO (Algorithm 1) and DAgger: each environment executes the frozen
/// teacher's sampled action with probability ε, else the student's; both log-densities of the
/// executed action are recorded, and the teacher's action distribution at the state (for the
/// distillation term); the advantages come from the teacher's value function V_ξ (or, with
/// [`AdvantageValues::Student`], from the student's own).
pub struct TeacherMixing {
    teacher: Teacher,
    advantage_values: AdvantageValues,
    log_std: Vec<f32>,
    eps: f64,
    device: Device,
    teacher_actions: Vec<f32>,
    teacher_logp: Vec<f32>,
}

impl TeacherMixing {
    /// Mixes in `teacher`, run on `device`; the advantages use `advantage_values`.
    pub fn new(teacher: Teacher, advantage_values: AdvantageValues, device: Device) -> TeacherMixing {
        let log_std = nets::policy::ActorCritic::log_std_host(&teacher.model);
        TeacherMixing {
            teacher,
            advantage_values,
            log_std,
            eps: 0.0,
            device,
            teacher_actions: Vec::new(),
            teacher_logp: Vec::new(),
        }
    }
}

impl Behavior for TeacherMixing {
    fn reads_state(&self) -> bool {
        true
    }

    fn start_chunk(&mut self, eps: f64) {
        self.eps = eps;
    }

    fn choose(&mut self, c: Choice<'_>, rng: &mut Pcg64) {
        let n = c.logp.len();
        let teacher = self.teacher.decide(c.state, &self.device);
        self.teacher_actions.resize(n * ACTION_LEN, 0.0);
        self.teacher_logp.resize(n, 0.0);
        sample(&teacher.means, &self.log_std, rng, &mut self.teacher_actions, &mut self.teacher_logp);
        for e in 0..n {
            let a = e * ACTION_LEN..(e + 1) * ACTION_LEN;
            if rng.random::<f64>() < self.eps {
                c.actions[a.clone()].copy_from_slice(&self.teacher_actions[a.clone()]);
            }
            c.logp_behavior[e] = log_prob(&c.policy.means[a.clone()], c.log_std, &c.actions[a.clone()]);
            c.logp_teacher[e] = log_prob(&teacher.means[a.clone()], &self.log_std, &c.actions[a.clone()]);
            c.teacher_log_std[a].copy_from_slice(&self.log_std);
        }
        c.teacher_means.copy_from_slice(&teacher.means);
        c.values.copy_from_slice(match self.advantage_values {
            AdvantageValues::Teacher => &teacher.values,
            AdvantageValues::Student => &c.policy.values,
        });
    }

    fn values(&self, state: &[f32]) -> Option<Vec<f32>> {
        match self.advantage_values {
            AdvantageValues::Teacher => Some(self.teacher.decide(state, &self.device).values),
            AdvantageValues::Student => None,
        }
    }

    fn normalise_state(&self, state: &mut [f32]) {
        self.teacher.normalise(state);
    }
}
