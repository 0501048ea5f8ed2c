//! The training configuration every process reads: one struct per concern, TOML, saved beside
//! every checkpoint. It lives with the networks because it configures them and how they act and
//! learn; actors and the learner read the same file.

use serde::{Deserialize, Serialize};
use sim::config::{ConfigError, TomlConfig, require};
use sim::{SimConfig, SimModel};

use crate::model::{CnnConfig, CriticInput, MlpConfig};

/// PPO hyperparameters, CleanRL's block (`ppo_continuous_action.py`), for many vectorised envs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Environments stepped together.
    pub num_envs: usize,
    /// Steps per environment per rollout; a rollout holds `num_envs * num_steps` samples.
    pub num_steps: usize,
    /// Environment steps to train for, over all environments (from 10^15 on: until stopped).
    pub total_timesteps: u64,
    /// Adam learning rate (at the start, when annealed).
    pub learning_rate: f64,
    /// Anneal the learning rate linearly to 0 over the run.
    pub anneal_lr: bool,
    /// Discount factor γ.
    pub gamma: f64,
    /// GAE λ.
    pub gae_lambda: f64,
    /// Minibatches per epoch.
    pub num_minibatches: usize,
    /// Epochs over each rollout.
    pub update_epochs: usize,
    /// Early stop: an update ends, before the step of the minibatch that shows it, once a
    /// minibatch's approximate KL divergence from the policy that collected the batch exceeds
    /// this (as Stable-Baselines3's `target_kl`, which stops at 1.5 times its value; here the
    /// value is the threshold itself). Left out: every epoch runs, as CleanRL's default.
    pub target_kl: Option<f64>,
    /// Normalise advantages within each minibatch.
    pub norm_adv: bool,
    /// Surrogate clipping coefficient ε.
    pub clip_coef: f64,
    /// Clip the value loss around the old values, with the same coefficient.
    pub clip_vloss: bool,
    /// Entropy bonus coefficient.
    pub ent_coef: f64,
    /// Value loss coefficient.
    pub vf_coef: f64,
    /// Global gradient-norm clip.
    pub max_grad_norm: f64,
    /// Normalise observations with running statistics (saved with the model).
    pub normalize_obs: bool,
    /// Divide rewards by the running standard deviation of the discounted return.
    pub scale_rewards: bool,
    /// Adam's epsilon.
    pub adam_epsilon: f64,
}

/// The defaults are CleanRL's, but for the recipe's two changes (`docs/teacher-recipe.md`): 2
/// epochs over each rollout instead of 5, over 16M steps instead of 20M. The learner is the
/// bottleneck, so fewer passes buy more samples in the same wall clock, and over 5 seeds that
/// trained better teachers than 5 epochs over 20M on every seed (with the reward's extra
/// collision penalty, [`sim::config::RewardConfig`], every seed at -0.95 or above).
impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            num_envs: 64,
            num_steps: 64,
            total_timesteps: 16_000_000,
            learning_rate: 3e-4,
            anneal_lr: true,
            gamma: 0.99,
            gae_lambda: 0.95,
            num_minibatches: 4,
            update_epochs: 2,
            target_kl: None,
            norm_adv: true,
            clip_coef: 0.2,
            clip_vloss: true,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            normalize_obs: true,
            scale_rewards: true,
            adam_epsilon: 1e-5,
        }
    }
}

/// A `ppo.total_timesteps` from which a run counts as unlimited: it trains until stopped (10^15
/// steps would take 30 years at a million a second).
pub const UNLIMITED_STEPS: u64 = 1_000_000_000_000_000;

/// Which value function the variant PPO's advantages are computed from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AdvantageValues {
    /// The frozen teacher's V_ξ, as Algorithm 1 (line 10) says.
    Teacher,
    /// The student's own value head, trained on the student's returns, as plain PPO.
    Student,
}

/// How the student stage learns (paper Algorithm 1, and the baselines it is compared with).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StudentAlgorithm {
    /// The paper's variant PPO: teacher actions with probability ε, advantages from the
    /// teacher's value function, importance-weighted clipped surrogate (Eq. 6).
    VariantPpo,
    /// Standard PPO on the student's observations without a teacher (the paper's
    /// vision-standard baselines; set `sim.reward.visibility_weight` to 1 or 0.1).
    Ppo,
    /// Pure imitation (DAgger, Ross et al., 2011): the actors' ε-mixed rollouts, ε playing
    /// DAgger's β, and a loss of the distillation term alone (and the value head's), no policy
    /// gradient.
    Dagger,
}

impl StudentAlgorithm {
    /// Whether its actors mix in the teacher (and so record the teacher's action distribution
    /// at every state they visit).
    pub fn mixes_teacher(self) -> bool {
        matches!(self, StudentAlgorithm::VariantPpo | StudentAlgorithm::Dagger)
    }
}

/// How the distillation term measures the student's action distribution against the teacher's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DistillLoss {
    /// The squared distance of the means (the teacher's clipped to the action box [-1, 1], the
    /// box the simulator clamps actions to) plus that of the log standard deviations, summed
    /// over the action dimensions: the stable choice for continuous actions (rl_games PR 378).
    Mse,
    /// KL(π_ξ ‖ π_θ) of the two diagonal Gaussians (the teacher's mean clipped as for `mse`):
    /// the mean error is weighed by 1/σ_θ², so it pulls hard once the student is confident.
    Kl,
}

/// The denominator of the importance weight.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BehaviorDensity {
    /// π_ξ, as the paper treats every sample as the teacher's (Eq. 4-6).
    Teacher,
    /// ε π_ξ + (1 - ε) π_θk, the true density of the mixed behaviour (beyond the paper).
    Mixture,
}

/// The student stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StudentConfig {
    /// The objective.
    pub algorithm: StudentAlgorithm,
    /// Probability ε of executing the teacher's action, at the start of the run.
    pub eps_start: f64,
    /// ε at the end of the run, reached linearly; equal to `eps_start` for a constant ε.
    pub eps_end: f64,
    /// Importance weights are clipped to at most this. The paper gives no value; without a clip
    /// one sample the teacher would rarely take can dominate a minibatch.
    pub is_weight_max: f64,
    /// The variant PPO's dual clip c (Ye et al., 2020): a sample with a negative advantage
    /// contributes at least c A to the surrogate, however far its ratio π_θ / π_θk has grown
    /// (teacher-executed actions the student found unlikely make huge ratios); 0 turns it off,
    /// otherwise it must be > 1. Plain PPO, on its own samples, has no such ratios and no dual clip.
    pub dual_clip: f64,
    /// The value function the variant PPO's advantages (and its value targets) come from.
    pub advantage_values: AdvantageValues,
    /// The weight's denominator.
    pub behavior_density: BehaviorDensity,
    /// Weight of the distillation term (the student's action distribution pulled toward the
    /// teacher's at every sample) at the start of the run; 0 leaves the variant PPO's loss as
    /// without it. `dagger` needs it above 0; plain `ppo`, which has no teacher, does not use it.
    pub distill_weight_start: f64,
    /// Its weight at the end of the run, reached linearly; equal to the start for a constant one.
    pub distill_weight_end: f64,
    /// How the distillation term compares the two distributions.
    pub distill_loss: DistillLoss,
    /// Reinforcement learning after DAgger: the objective from the hand-over on, `"variant_ppo"`
    /// (teacher actions at `fine_tune_eps`, importance-weighted) or `"ppo"` (the student's own
    /// actions alone), with `algorithm = "dagger"` before it. Left out: `algorithm` for the
    /// whole run. Through the whole run the actors keep recording the teacher's actions, which
    /// the distillation term, annealed after the hand-over, reads.
    pub fine_tune: Option<StudentAlgorithm>,
    /// Environment steps of DAgger before the hand-over to `fine_tune` (below
    /// `ppo.total_timesteps`); ε falls from `eps_start` to `eps_end` over them, and the
    /// distillation term weighs `distill_weight_start` until the hand-over, then falls linearly to
    /// `distill_weight_end` at the end of the run.
    pub handover_steps: u64,
    /// ε of the fine-tuning variant PPO (plain PPO executes no teacher action).
    pub fine_tune_eps: f64,
    /// Updates after the hand-over over which the policy gradient's coefficient rises linearly
    /// from 0 to 1 (rl_games' `ppo_coef` schedule); 0 turns it on whole at the hand-over.
    pub policy_gradient_ramp_updates: usize,
    /// Weight of the anchor against forgetting: the squared distance of the student's mean
    /// actions from those of its own policy at the hand-over (summed over the action dimensions,
    /// averaged over the samples), in every fine-tuning update; 0: none.
    pub anchor_weight: f64,
}

/// Epochs over each rollout of a student that takes its teacher's config (`quadtrack train
/// --stage student` without `--config`). The CNN's update is the student pipeline's
/// bottleneck, and 3 epochs instead of 5 trained a student as good in two thirds of the wall
/// time for the variant PPO (`configs/experiments/student-defaults.toml`, README "The variant
/// PPO's settings"; DAgger's runs in Fig. 9 used 5). The teacher's own default is 2.
pub const STUDENT_UPDATE_EPOCHS: usize = 3;

/// Environment steps of a student that takes its teacher's config: the budget of every student
/// of Fig. 9 and of the shipped ones (360 updates of the default rollout), well past the 0.1-0.2M
/// steps in which DAgger comes within 0.5 of its teacher (`docs/results.md`). The teacher's own
/// budget, 16M steps, would keep a student's run going for hours on 2 cores.
pub const STUDENT_TOTAL_TIMESTEPS: u64 = 1_474_560;

/// The defaults are the method that met the goal of a student within 0.5 of its teacher soonest
/// (README, "Fig. 9 that decides"): DAgger on the ε-mixed rollouts, ε falling from 0.5 to 0, the
/// distillation term (MSE) at weight 1. The variant PPO's fields keep the values that taught it
/// best before (the true mixture density, the student's own values; `docs/student-lab.md`); the
/// paper's Algorithm 1 as written is `algorithm = "variant_ppo"`, `advantage_values = "teacher"`,
/// `behavior_density = "teacher"`, `distill_weight_start = distill_weight_end = 0` and a constant ε.
impl Default for StudentConfig {
    fn default() -> Self {
        StudentConfig {
            algorithm: StudentAlgorithm::Dagger,
            eps_start: 0.5,
            eps_end: 0.0,
            is_weight_max: 5.0,
            dual_clip: 3.0,
            advantage_values: AdvantageValues::Student,
            behavior_density: BehaviorDensity::Mixture,
            distill_weight_start: 1.0,
            distill_weight_end: 1.0,
            distill_loss: DistillLoss::Mse,
            fine_tune: None,
            handover_steps: 0,
            fine_tune_eps: 0.1,
            policy_gradient_ramp_updates: 0,
            anchor_weight: 0.0,
        }
    }
}

impl StudentConfig {
    /// Whether the student's loss has the distillation term at some point of its run (the
    /// learner then keeps the teacher's action distributions of every sample).
    pub fn distills(&self) -> bool {
        self.algorithm.mixes_teacher() && (self.distill_weight_start > 0.0 || self.distill_weight_end > 0.0)
    }
}

/// Which network a run trains.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// The teacher's MLP on the state observation.
    pub teacher: MlpConfig,
    /// The student's CNN on the depth image and proprioception.
    pub student: CnnConfig,
}

/// Bookkeeping of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Seed of the environments, the initial weights and the action noise.
    pub seed: u64,
    /// Print a log line every this many updates.
    pub log_every: usize,
    /// Save a checkpoint every this many updates (and at the end); 0: none by count.
    pub checkpoint_every: usize,
    /// Also save one whenever this many seconds of wall clock have passed since the last save,
    /// so a crash loses at most about this much training; 0: none by time.
    pub checkpoint_interval_s: f64,
    /// Evaluate the policy alone (mean action, no teacher) every this many updates, as
    /// `quadtrack eval` does, into `curve.csv`'s `eval_*` columns; 0 never.
    pub eval_every: usize,
    /// Episodes of each evaluation during training.
    pub eval_episodes: usize,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            seed: 1,
            log_every: 1,
            checkpoint_every: 0,
            checkpoint_interval_s: 60.0,
            eval_every: 50,
            eval_episodes: 32,
        }
    }
}

/// The multi-process runtime (the serial runner needs none of it: its one actor collects right
/// after each update).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeConfig {
    /// Chunks whose oldest acting policy is more than this many updates behind the learner are
    /// dropped (and counted) instead of trained on.
    pub max_policy_lag: u64,
    /// An actor starts a chunk only when the learner has taken all but this many minus one of
    /// the chunks it sent: 1 (all of them) keeps one chunk in collection while the learner
    /// trains; more queue up at the learner (their lag grows); 0 also waits for a new policy
    /// after each chunk, so collection never overlaps training, like the serial runner.
    pub actor_run_ahead: u64,
    /// `actor_run_ahead` for an actor on another host than the learner's: over a network a
    /// chunk's way to the learner and the table of chunks taken's way back take milliseconds
    /// (through shared memory, microseconds), which a second chunk in collection hides.
    pub remote_actor_run_ahead: u64,
    /// Restarts allowed per actor before the orchestrator gives up on it.
    pub actor_restarts: u32,
    /// Restarts of the learner (from the run's latest checkpoint) before the orchestrator gives
    /// up and stops the run.
    pub learner_restarts: u32,
    /// An actor or learner silent (no heartbeat) for this many seconds is treated as hung and restarted or stopped.
    pub heartbeat_timeout_s: f64,
    /// The learner stops with an error when, for this many seconds, it accepted no chunk and made
    /// no update (every chunk rejected, or none arriving), instead of waiting for ever.
    pub progress_timeout_s: f64,
    /// The scheduling niceness of the actor processes (0 to 19, as `nice`): above 0 they yield
    /// the cores to the learner while it computes and fill its idle time instead of slowing its
    /// parallel steps; a learner that waits for chunks leaves them the cores.
    pub actor_nice: i32,
    /// Threads of each actor process's pool (its environments and its network's inference); 0
    /// shares a host's cores evenly among its actor processes, at least one each.
    pub actor_threads: usize,
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        RuntimeConfig {
            max_policy_lag: 2,
            actor_run_ahead: 1,
            remote_actor_run_ahead: 2,
            actor_restarts: 3,
            learner_restarts: 3,
            heartbeat_timeout_s: 60.0,
            progress_timeout_s: 300.0,
            actor_nice: 19,
            actor_threads: 0,
        }
    }
}

/// A whole training run: what is simulated, what learns, how.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// The simulator.
    pub sim: SimConfig,
    /// The networks.
    pub model: ModelConfig,
    /// PPO.
    pub ppo: PpoConfig,
    /// The student stage (unused by a teacher run).
    pub student: StudentConfig,
    /// Bookkeeping.
    pub run: RunConfig,
    /// The multi-process runtime.
    pub runtime: RuntimeConfig,
}

impl TomlConfig for TrainConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        TrainConfig::validate(self)
    }
}

impl TrainConfig {
    /// The config of a student without a config of its own, from its teacher's: the teacher's
    /// world (simulator, networks, PPO), with the default student settings, since the `[student]`
    /// table a teacher was saved with played no part in its training, and the student's epochs
    /// per update ([`STUDENT_UPDATE_EPOCHS`]) and budget ([`STUDENT_TOTAL_TIMESTEPS`]).
    pub fn for_student(self) -> TrainConfig {
        let ppo =
            PpoConfig { update_epochs: STUDENT_UPDATE_EPOCHS, total_timesteps: STUDENT_TOTAL_TIMESTEPS, ..self.ppo };
        TrainConfig { student: StudentConfig::default(), ppo, ..self }
    }

    /// Checks every constraint, reporting the first broken one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.sim.validate()?;
        let p = &self.ppo;
        require(p.num_envs >= 1, "ppo.num_envs", "must be >= 1", p.num_envs)?;
        require(p.num_steps >= 1, "ppo.num_steps", "must be >= 1", p.num_steps)?;
        require(p.num_minibatches >= 1, "ppo.num_minibatches", "must be >= 1", p.num_minibatches)?;
        require(
            p.num_envs * p.num_steps >= p.num_minibatches,
            "ppo.num_minibatches",
            "must be <= ppo.num_envs * ppo.num_steps",
            p.num_minibatches,
        )?;
        require(p.update_epochs >= 1, "ppo.update_epochs", "must be >= 1", p.update_epochs)?;
        require(
            p.learning_rate.is_finite() && p.learning_rate > 0.0,
            "ppo.learning_rate",
            "must be > 0",
            p.learning_rate,
        )?;
        require((0.0..=1.0).contains(&p.gamma), "ppo.gamma", "must be in [0, 1]", p.gamma)?;
        require((0.0..=1.0).contains(&p.gae_lambda), "ppo.gae_lambda", "must be in [0, 1]", p.gae_lambda)?;
        require(p.clip_coef.is_finite() && p.clip_coef > 0.0, "ppo.clip_coef", "must be > 0", p.clip_coef)?;
        if let Some(kl) = p.target_kl {
            require(kl.is_finite() && kl > 0.0, "ppo.target_kl", "must be > 0 (leave it out for no early stop)", kl)?;
        }

        for (field, value) in [("ppo.ent_coef", p.ent_coef), ("ppo.vf_coef", p.vf_coef)] {
            require(value.is_finite() && value >= 0.0, field, "must be >= 0", value)?;
        }
        require(
            p.max_grad_norm.is_finite() && p.max_grad_norm > 0.0,
            "ppo.max_grad_norm",
            "must be > 0",
            p.max_grad_norm,
        )?;
        require(p.adam_epsilon.is_finite() && p.adam_epsilon > 0.0, "ppo.adam_epsilon", "must be > 0", p.adam_epsilon)?;
        let st = &self.student;
        require((0.0..=1.0).contains(&st.eps_start), "student.eps_start", "must be in [0, 1]", st.eps_start)?;
        require((0.0..=1.0).contains(&st.eps_end), "student.eps_end", "must be in [0, 1]", st.eps_end)?;
        require(
            st.dual_clip == 0.0 || (st.dual_clip.is_finite() && st.dual_clip > 1.0),
            "student.dual_clip",
            "must be 0 (off) or > 1",
            st.dual_clip,
        )?;
        require(
            st.is_weight_max.is_finite() && st.is_weight_max > 0.0,
            "student.is_weight_max",
            "must be > 0",
            st.is_weight_max,
        )?;
        for (field, value) in [
            ("student.distill_weight_start", st.distill_weight_start),
            ("student.distill_weight_end", st.distill_weight_end),
        ] {
            require(value.is_finite() && value >= 0.0, field, "must be >= 0", value)?;
            // After a hand-over the policy gradient trains too, so the term may fall to 0 there.
            let dagger_reads_it = field == "student.distill_weight_start" || st.fine_tune.is_none();
            if st.algorithm == StudentAlgorithm::Dagger && dagger_reads_it {
                require(
                    value > 0.0,
                    field,
                    "must be > 0 with student.algorithm = \"dagger\", whose loss it is",
                    value,
                )?;
            }
        }
        if let Some(fine_tune) = st.fine_tune {
            require(
                st.algorithm == StudentAlgorithm::Dagger,
                "student.fine_tune",
                "needs student.algorithm = \"dagger\", the phase before the hand-over",
                fine_tune,
            )?;
            require(
                fine_tune != StudentAlgorithm::Dagger,
                "student.fine_tune",
                "must be \"variant_ppo\" or \"ppo\" (reinforcement learning after DAgger)",
                fine_tune,
            )?;
            // The hand-over's update must be one of the run's, and not its first.
            let handover = st.handover_steps / self.batch_size() as u64;
            require(
                handover >= 1 && handover < self.num_updates() as u64,
                "student.handover_steps",
                "must be at least one update (ppo.num_envs x ppo.num_steps) and leave one of ppo.total_timesteps' updates after it",
                st.handover_steps,
            )?;
        }
        require(
            (0.0..=1.0).contains(&st.fine_tune_eps),
            "student.fine_tune_eps",
            "must be in [0, 1]",
            st.fine_tune_eps,
        )?;
        require(
            st.anchor_weight.is_finite() && st.anchor_weight >= 0.0,
            "student.anchor_weight",
            "must be >= 0",
            st.anchor_weight,
        )?;
        // The state critic reads the state normalised as the teacher normalises it, which only
        // actors that mix in the teacher have.
        if self.model.student.critic == CriticInput::State {
            require(
                st.algorithm.mixes_teacher(),
                "model.student.critic",
                "= \"state\" needs student.algorithm = \"variant_ppo\" or \"dagger\", which mix in the teacher",
                st.algorithm,
            )?;
        }
        require(self.run.log_every >= 1, "run.log_every", "must be >= 1", self.run.log_every)?;
        require(self.run.eval_episodes >= 1, "run.eval_episodes", "must be >= 1", self.run.eval_episodes)?;
        let interval = self.run.checkpoint_interval_s;
        require(interval.is_finite() && interval >= 0.0, "run.checkpoint_interval_s", "must be >= 0", interval)?;
        let rt = &self.runtime;
        require(
            rt.heartbeat_timeout_s.is_finite() && rt.heartbeat_timeout_s > 0.0,
            "runtime.heartbeat_timeout_s",
            "must be > 0",
            rt.heartbeat_timeout_s,
        )?;
        require(
            rt.progress_timeout_s.is_finite() && rt.progress_timeout_s > 0.0,
            "runtime.progress_timeout_s",
            "must be > 0",
            rt.progress_timeout_s,
        )?;
        require((0..=19).contains(&rt.actor_nice), "runtime.actor_nice", "must be in 0..=19", rt.actor_nice)?;
        Ok(())
    }

    /// Samples per rollout.
    pub fn batch_size(&self) -> usize {
        self.ppo.num_envs * self.ppo.num_steps
    }

    /// The environment steps the run trains for (its updates' batches), or None for a run that
    /// trains until it is stopped: one whose `ppo.total_timesteps` is at least
    /// [`UNLIMITED_STEPS`] (the soak's).
    pub fn budget_steps(&self) -> Option<u64> {
        (self.ppo.total_timesteps < UNLIMITED_STEPS).then(|| (self.num_updates() * self.batch_size()) as u64)
    }

    /// The update from which `student.fine_tune` trains, or None for a run of one objective.
    pub fn handover_update(&self) -> Option<usize> {
        let st = &self.student;
        st.fine_tune.map(|_| st.handover_steps as usize / self.batch_size())
    }

    /// Whether update `update` is past a hand-over to `student.fine_tune`.
    pub fn fine_tuning_at(&self, update: usize) -> bool {
        self.handover_update().is_some_and(|handover| update >= handover)
    }

    /// The student's objective at update `update`: `fine_tune` from the hand-over on, else
    /// `algorithm`.
    pub fn algorithm_at(&self, update: usize) -> StudentAlgorithm {
        match self.student.fine_tune {
            Some(fine_tune) if self.fine_tuning_at(update) => fine_tune,
            _ => self.student.algorithm,
        }
    }

    /// ε at update `update` of the run: linear from `eps_start` to `eps_end` over the run, or
    /// over its DAgger phase and then `fine_tune_eps` (the variant PPO) or 0 (plain PPO).
    pub fn eps_at(&self, update: usize) -> f64 {
        let st = &self.student;
        match self.handover_update() {
            None => linear(st.eps_start, st.eps_end, update, self.num_updates()),
            Some(handover) if update < handover => linear(st.eps_start, st.eps_end, update, handover),
            Some(_) if self.algorithm_at(update) == StudentAlgorithm::VariantPpo => st.fine_tune_eps,
            Some(_) => 0.0,
        }
    }

    /// The distillation term's weight at update `update` of the run: linear from
    /// `distill_weight_start` to `distill_weight_end` over the run, or `distill_weight_start`
    /// until the hand-over and linear to `distill_weight_end` after it.
    pub fn distill_weight_at(&self, update: usize) -> f64 {
        let (start, end) = (self.student.distill_weight_start, self.student.distill_weight_end);
        match self.handover_update() {
            None => linear(start, end, update, self.num_updates()),
            Some(handover) if update < handover => start,
            Some(handover) => linear(start, end, update - handover, self.num_updates() - handover),
        }
    }

    /// The policy gradient's coefficient at update `update`: 0 in a DAgger phase, rising to 1
    /// over `policy_gradient_ramp_updates` after a hand-over, 1 otherwise.
    pub fn policy_gradient_at(&self, update: usize) -> f64 {
        match (self.algorithm_at(update), self.handover_update()) {
            (StudentAlgorithm::Dagger, _) => 0.0,
            (_, Some(handover)) => {
                let ramp = self.student.policy_gradient_ramp_updates;
                ((update - handover + 1) as f64 / ramp.max(1) as f64).min(1.0)
            }
            (_, None) => 1.0,
        }
    }

    /// The anchor's weight at update `update`: `anchor_weight` after a hand-over, else 0.
    pub fn anchor_weight_at(&self, update: usize) -> f64 {
        if self.fine_tuning_at(update) { self.student.anchor_weight } else { 0.0 }
    }

    /// Rollout-and-update iterations the run takes.
    pub fn num_updates(&self) -> usize {
        (self.ppo.total_timesteps as usize / self.batch_size()).max(1)
    }

    /// The validated simulator of this config.
    pub fn sim_model(&self) -> Result<SimModel, ConfigError> {
        SimModel::new(self.sim.clone())
    }
}

/// `start` at update 0 of `updates`, `end` at the last, linear in between (and `end` after).
fn linear(start: f64, end: f64, update: usize, updates: usize) -> f64 {
    let frac = update as f64 / (updates.max(2) - 1) as f64;
    // `end` itself from the last update on, which `start + (end - start)` can miss by a rounding.
    if frac >= 1.0 { end } else { start + (end - start) * frac }
}
