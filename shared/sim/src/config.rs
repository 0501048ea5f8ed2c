//! The simulator's configuration: one serde struct per concern, TOML on disk, validated once.
//!
//! Every default is the reference value of the simulator's specification (the Flightmare
//! quadrotor, the paper's task). [`SimConfig::from_toml_str`] rejects unknown keys and values outside their
//! constraints with an error naming the field; [`crate::SimModel::new`] turns a validated config
//! into the derived quantities the hot loops use.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Everything that defines the tracking task and its physics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Quadrotor body, motors and body-rate controller.
    pub quadrotor: QuadrotorConfig,
    /// The 2D target vehicle.
    pub target: TargetConfig,
    /// Random spherical obstacles and the arena they fill.
    pub obstacles: ObstacleConfig,
    /// The body-fixed depth camera.
    pub camera: CameraConfig,
    /// Weights and thresholds of the paper's reward (Eq. 8-13).
    pub reward: RewardConfig,
    /// Episode length and spawn placement.
    pub episode: EpisodeConfig,
    /// Ranges the task is drawn from anew for each episode (every draw off by default).
    pub randomize: RandomizeConfig,
    /// What the teacher's state observation shows of the obstacles.
    pub state: StateConfig,
}

/// The teacher's state observation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct StateConfig {
    /// How far the obstacle slots see, in metres: a farther obstacle's centre reads as this far
    /// away in its own direction (unset: as far as it is).
    pub obstacle_range_m: Option<f64>,
}

/// Per-episode draws of the task, each from the episode's own seeded generator (so a run stays a
/// function of its seed), each uniform over its `[low, high]`, and each off when absent: with
/// none set, every episode is laid out exactly as without this section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RandomizeConfig {
    /// Obstacles per episode, an integer in `[low, high]` (instead of `obstacles.count`).
    pub obstacle_count: Option<[u32; 2]>,
    /// A factor on both of `obstacles.radius_min_m` and `radius_max_m`.
    pub obstacle_radius_scale: Option<[f64; 2]>,
    /// A factor on both sides of `obstacles.arena_size_m`.
    pub arena_scale: Option<[f64; 2]>,
    /// The target's `target.speed_max_m_s`.
    pub target_speed_max_m_s: Option<[f64; 2]>,
    /// The target's `target.accel_max_m_s2`.
    pub target_accel_max_m_s2: Option<[f64; 2]>,
    /// The tracker's `episode.spawn_distance_m` from the target.
    pub spawn_distance_m: Option<[f64; 2]>,
    /// A factor on `quadrotor.mass_kg`.
    pub mass_scale: Option<[f64; 2]>,
    /// A factor on every axis of `quadrotor.inertia_kg_m2`.
    pub inertia_scale: Option<[f64; 2]>,
    /// A factor on `quadrotor.motor_time_constant_s`.
    pub motor_time_constant_scale: Option<[f64; 2]>,
    /// A factor on `quadrotor.thrust_coefficient_n_s2`.
    pub thrust_coefficient_scale: Option<[f64; 2]>,
    /// A factor on every axis of the body-rate controller's `quadrotor.rate_gain_per_s`.
    pub rate_gain_scale: Option<[f64; 2]>,
    /// Control steps between a policy's action and the step that applies it, an integer in
    /// `[low, high]` within 0..=[`MAX_ACTION_LATENCY_STEPS`] (instead of the quadrotor's own,
    /// [`QuadrotorConfig::action_latency_steps`]).
    pub action_latency_steps: Option<[u32; 2]>,
    /// A factor on `quadrotor.collision_radius_m`, the sphere that must not touch an obstacle (a
    /// policy sees no radius, so that one trained with a range above 1 keeps a margin).
    pub collision_radius_scale: Option<[f64; 2]>,
}

/// The longest delay, in control steps, between an action and the step that applies it.
pub const MAX_ACTION_LATENCY_STEPS: u32 = 2;

/// The parts of the task an episode draws: the config's own, or drawn from [`RandomizeConfig`].
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeTask {
    /// The target vehicle.
    pub target: TargetConfig,
    /// The obstacles and the arena.
    pub obstacles: ObstacleConfig,
    /// The tracker's distance from the target at the start.
    pub spawn_distance_m: f64,
    /// The tracker quadrotor: its body, motors, controller and action latency.
    pub quadrotor: QuadrotorConfig,
}

impl EpisodeTask {
    /// The config's own task, nothing drawn.
    pub fn nominal(config: &SimConfig) -> EpisodeTask {
        EpisodeTask {
            target: config.target.clone(),
            obstacles: config.obstacles.clone(),
            spawn_distance_m: config.episode.spawn_distance_m,
            quadrotor: config.quadrotor.clone(),
        }
    }
}

/// Sets one drawn value of a range into a config (to check the task at the range's ends).
type ApplyDraw = fn(&mut SimConfig, f64);

impl RandomizeConfig {
    /// Whether any draw is on.
    pub fn any(&self) -> bool {
        *self != RandomizeConfig::default()
    }

    /// Whether any draw of the quadrotor's body, motors or controller is on (latency aside).
    pub fn draws_dynamics(&self) -> bool {
        [
            self.mass_scale,
            self.inertia_scale,
            self.motor_time_constant_scale,
            self.thrust_coefficient_scale,
            self.rate_gain_scale,
        ]
        .iter()
        .any(Option::is_some)
    }

    /// The task of one episode of `config`, its draws from `rng` in a fixed order; the config's
    /// own task, drawing nothing, when no range is set.
    pub fn draw(&self, config: &SimConfig, rng: &mut impl rand::Rng) -> EpisodeTask {
        let mut task = EpisodeTask::nominal(config);
        let mut uniform = |[low, high]: [f64; 2]| low + rng.random::<f64>() * (high - low);
        let integer = |[low, high]: [u32; 2], uniform: &mut dyn FnMut([f64; 2]) -> f64| {
            low + (uniform([0.0, f64::from(high - low + 1)]) as u32).min(high - low)
        };
        if let Some(range) = self.obstacle_count {
            task.obstacles.count = integer(range, &mut uniform);
        }
        if let Some(range) = self.obstacle_radius_scale {
            let scale = uniform(range);
            task.obstacles.radius_min_m *= scale;
            task.obstacles.radius_max_m *= scale;
        }
        if let Some(range) = self.arena_scale {
            let scale = uniform(range);
            task.obstacles.arena_size_m = task.obstacles.arena_size_m.map(|side| side * scale);
        }
        if let Some(range) = self.target_speed_max_m_s {
            task.target.speed_max_m_s = uniform(range);
        }
        if let Some(range) = self.target_accel_max_m_s2 {
            task.target.accel_max_m_s2 = uniform(range);
        }
        if let Some(range) = self.spawn_distance_m {
            task.spawn_distance_m = uniform(range);
        }
        let q = &mut task.quadrotor;
        if let Some(range) = self.mass_scale {
            q.mass_kg *= uniform(range);
        }
        if let Some(range) = self.inertia_scale {
            let scale = uniform(range);
            q.inertia_kg_m2 = q.inertia_kg_m2.map(|j| j * scale);
        }
        if let Some(range) = self.motor_time_constant_scale {
            q.motor_time_constant_s *= uniform(range);
        }
        if let Some(range) = self.thrust_coefficient_scale {
            q.thrust_coefficient_n_s2 *= uniform(range);
        }
        if let Some(range) = self.rate_gain_scale {
            let scale = uniform(range);
            q.rate_gain_per_s = q.rate_gain_per_s.map(|k| k * scale);
        }
        if let Some(range) = self.action_latency_steps {
            q.set_action_latency_steps(integer(range, &mut uniform));
        }
        if let Some(range) = self.collision_radius_scale {
            q.collision_radius_m *= uniform(range);
        }
        task
    }

    /// Checks that every range is ordered and finite, and that the task at each end of every
    /// range is a valid task of `config` (the field named is the range's).
    fn validate(&self, config: &SimConfig) -> Result<(), ConfigError> {
        let ordered = |r: [f64; 2]| r[0].is_finite() && r[1].is_finite() && r[0] <= r[1];
        let float_ranges: [(&'static str, Option<[f64; 2]>, ApplyDraw); 11] = [
            ("randomize.obstacle_radius_scale", self.obstacle_radius_scale, |c, x| {
                c.obstacles.radius_min_m *= x;
                c.obstacles.radius_max_m *= x;
            }),
            ("randomize.arena_scale", self.arena_scale, |c, x| {
                c.obstacles.arena_size_m = c.obstacles.arena_size_m.map(|side| side * x)
            }),
            ("randomize.target_speed_max_m_s", self.target_speed_max_m_s, |c, x| c.target.speed_max_m_s = x),
            ("randomize.target_accel_max_m_s2", self.target_accel_max_m_s2, |c, x| c.target.accel_max_m_s2 = x),
            ("randomize.spawn_distance_m", self.spawn_distance_m, |c, x| c.episode.spawn_distance_m = x),
            ("randomize.mass_scale", self.mass_scale, |c, x| c.quadrotor.mass_kg *= x),
            ("randomize.inertia_scale", self.inertia_scale, |c, x| {
                c.quadrotor.inertia_kg_m2 = c.quadrotor.inertia_kg_m2.map(|j| j * x)
            }),
            ("randomize.motor_time_constant_scale", self.motor_time_constant_scale, |c, x| {
                c.quadrotor.motor_time_constant_s *= x
            }),
            ("randomize.thrust_coefficient_scale", self.thrust_coefficient_scale, |c, x| {
                c.quadrotor.thrust_coefficient_n_s2 *= x
            }),
            ("randomize.rate_gain_scale", self.rate_gain_scale, |c, x| {
                c.quadrotor.rate_gain_per_s = c.quadrotor.rate_gain_per_s.map(|k| k * x)
            }),
            ("randomize.collision_radius_scale", self.collision_radius_scale, |c, x| {
                c.quadrotor.collision_radius_m *= x
            }),
        ];
        for (field, range, apply) in float_ranges {
            let Some(range) = range else { continue };
            require(ordered(range) && range[0] > 0.0, field, "must be [low, high] with 0 < low <= high", range)?;
            for end in range {
                let mut at_end = config.clone();
                at_end.randomize = RandomizeConfig::default();
                apply(&mut at_end, end);
                at_end.validate().map_err(|error| ConfigError::Constraint {
                    field,
                    constraint: "must give a valid task at both ends",
                    value: format!("{range:?}: {error}"),
                })?;
            }
        }
        if let Some([low, high]) = self.obstacle_count {
            require(low <= high, "randomize.obstacle_count", "must be [low, high] with low <= high", [low, high])?;
        }
        if let Some([low, high]) = self.action_latency_steps {
            require(
                low <= high && high <= MAX_ACTION_LATENCY_STEPS,
                "randomize.action_latency_steps",
                "must be [low, high] with low <= high <= 2 (the delay buffer's length)",
                [low, high],
            )?;
        }
        // The heaviest quadrotor with the weakest rotors must still lift itself.
        let (mass, thrust) =
            (self.mass_scale.map_or(1.0, |r| r[1]), self.thrust_coefficient_scale.map_or(1.0, |r| r[0]));
        let q = &config.quadrotor;
        require(
            mass * q.mass_kg * q.gravity_m_s2 / 4.0
                < thrust * q.thrust_coefficient_n_s2 * q.motor_speed_max_rad_s.powi(2),
            "randomize.mass_scale",
            "must leave rotor thrust to hover at the highest mass with the lowest thrust_coefficient_scale",
            self.mass_scale,
        )?;
        Ok(())
    }
}

/// Quadrotor dynamics and low-level control (Flightmare `dev/version_22`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QuadrotorConfig {
    /// Control period: one policy action is held for this long.
    pub control_dt_s: f64,
    /// Longest RK4 sub-step; the control period is split into equal sub-steps no longer than this.
    pub max_substep_s: f64,
    /// Gravitational acceleration, pointing down world z.
    pub gravity_m_s2: f64,
    /// Total mass.
    pub mass_kg: f64,
    /// Diagonal of the inertia tensor about the body axes (x, y, z).
    pub inertia_kg_m2: [f64; 3],
    /// Rotor positions (x, y) in the body frame, in motor order FR, BL, BR, FL.
    pub rotor_xy_m: [[f64; 2]; 4],
    /// Time constant of the first-order motor speed response.
    pub motor_time_constant_s: f64,
    /// Lowest motor speed.
    pub motor_speed_min_rad_s: f64,
    /// Highest motor speed; with the thrust coefficient it sets the largest rotor thrust.
    pub motor_speed_max_rad_s: f64,
    /// Thrust per squared motor speed, T = k1 w^2.
    pub thrust_coefficient_n_s2: f64,
    /// Yaw reaction torque per unit of rotor thrust.
    pub yaw_torque_per_thrust_m: f64,
    /// Largest commanded body rates about x, y, z.
    pub body_rate_max_rad_s: [f64; 3],
    /// Proportional gain of the body-rate controller about x, y, z.
    pub rate_gain_per_s: [f64; 3],
    /// Radius of the sphere used for collisions with obstacles and the ground.
    pub collision_radius_m: f64,
    /// Start every episode with the motors at hover speed (true) or at rest, as Flightmare does.
    pub spawn_motors_at_hover: bool,
    /// Apply each action one control step late, with no thrust and no body rate at an episode's
    /// first step, as Flightmare's `VisionEnv` (the env the paper trained in) does; false applies
    /// it at once, as Flightmare's `QuadrotorEnv`.
    pub action_one_step_late: bool,
    /// Further control steps of delay before an action is applied (a slower link or flight
    /// controller), held zero-thrust at an episode's start like the late action; with
    /// `action_one_step_late`, at most 2 in all ([`MAX_ACTION_LATENCY_STEPS`]).
    pub extra_action_latency_steps: u32,
}

impl QuadrotorConfig {
    /// Control steps between a policy's action and the step that applies it.
    pub fn action_latency_steps(&self) -> u32 {
        u32::from(self.action_one_step_late) + self.extra_action_latency_steps
    }

    /// Sets the latency to `steps` control steps: the late action for the first, extra steps
    /// beyond it.
    pub fn set_action_latency_steps(&mut self, steps: u32) {
        self.action_one_step_late = steps > 0;
        self.extra_action_latency_steps = steps.saturating_sub(1);
    }
}

impl Default for QuadrotorConfig {
    fn default() -> Self {
        QuadrotorConfig {
            control_dt_s: 0.02,
            max_substep_s: 0.0025,
            gravity_m_s2: 9.81,
            mass_kg: 0.752,
            inertia_kg_m2: [0.0025, 0.0021, 0.0043],
            rotor_xy_m: [[0.075, -0.10], [-0.075, 0.10], [-0.075, -0.10], [0.075, 0.10]],
            motor_time_constant_s: 0.033,
            motor_speed_min_rad_s: 150.0,
            motor_speed_max_rad_s: 2800.0,
            thrust_coefficient_n_s2: 1.562522e-6,
            yaw_torque_per_thrust_m: 0.022,
            body_rate_max_rad_s: [6.0, 6.0, 2.0],
            rate_gain_per_s: [20.0, 20.0, 40.0],
            collision_radius_m: 0.2,
            spawn_motors_at_hover: true,
            action_one_step_late: true,
            extra_action_latency_steps: 0,
        }
    }
}

/// The target: a 2D vehicle at a fixed altitude driven by per-axis acceleration commands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TargetConfig {
    /// Fixed altitude of the target's centre.
    pub altitude_m: f64,
    /// Largest acceleration command per horizontal axis.
    pub accel_max_m_s2: f64,
    /// Largest speed per horizontal axis.
    pub speed_max_m_s: f64,
    /// Radius of the target's sphere, for collisions, occlusion and the depth image.
    pub radius_m: f64,
    /// Extra distance the target keeps between its sphere and every obstacle.
    pub clearance_m: f64,
    /// Proportional gain of the per-axis goal controller.
    pub position_gain_per_s2: f64,
    /// Velocity damping gain of the per-axis goal controller.
    pub damping_gain_per_s: f64,
    /// Distance to the goal at which the target draws its next goal.
    pub goal_tolerance_m: f64,
    /// Goals drawn per attempt to find one whose whole path keeps clear of obstacles.
    pub goal_attempts: u32,
    /// Longest path, in control steps, that the goal planner simulates before it gives up on a goal.
    pub max_leg_steps: u32,
}

impl Default for TargetConfig {
    fn default() -> Self {
        TargetConfig {
            altitude_m: 1.0,
            accel_max_m_s2: 2.0,
            speed_max_m_s: 2.0,
            radius_m: 0.3,
            clearance_m: 0.1,
            position_gain_per_s2: 1.0,
            damping_gain_per_s: 2.0,
            goal_tolerance_m: 0.5,
            goal_attempts: 16,
            max_leg_steps: 1500,
        }
    }
}

/// Random spheres filling a rectangular arena centred on the world origin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObstacleConfig {
    /// Spheres per episode.
    pub count: u32,
    /// Smallest sphere radius.
    pub radius_min_m: f64,
    /// Largest sphere radius.
    pub radius_max_m: f64,
    /// Arena extent along world x and y; centres are uniform over it.
    pub arena_size_m: [f64; 2],
    /// Lowest height of a sphere's centre.
    pub centre_height_min_m: f64,
    /// Highest height of a sphere's centre.
    pub centre_height_max_m: f64,
}

impl Default for ObstacleConfig {
    fn default() -> Self {
        ObstacleConfig {
            count: 20,
            radius_min_m: 0.3,
            radius_max_m: 1.0,
            arena_size_m: [30.0, 30.0],
            centre_height_min_m: 0.0,
            centre_height_max_m: 3.0,
        }
    }
}

/// A pinhole depth camera at the body origin, looking along body x.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Image width in pixels.
    pub width_px: u32,
    /// Image height in pixels.
    pub height_px: u32,
    /// Horizontal field of view; the vertical one follows from the aspect ratio.
    pub hfov_deg: f64,
    /// Nearest measurable depth; nearer surfaces read as this depth.
    pub min_range_m: f64,
    /// Farthest measurable depth; depths are divided by it, and no hit reads as 1.
    pub max_range_m: f64,
    /// The errors of a stereo depth sensor laid over the exact image (all off by default).
    pub noise: DepthNoiseConfig,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            width_px: 64,
            height_px: 48,
            hfov_deg: 90.0,
            min_range_m: 0.1,
            max_range_m: 10.0,
            noise: DepthNoiseConfig::default(),
        }
    }
}

/// A stereo depth sensor's errors: Gaussian noise whose deviation grows with the square of the
/// depth (as a stereo pair's does, its disparity error being constant), pixels missing beside
/// nearer surfaces and beyond the range the sensor matches, and depths in steps. A missing pixel
/// reads 0, as a real sensor's does, or the far end of the range (`missing_reads`). Each part is
/// off at its default; the noise of an image is a function of the episode's seed and the step,
/// so a run stays a function of its seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct DepthNoiseConfig {
    /// The noise's deviation at zero depth.
    pub sigma_m: f64,
    /// The growth of the deviation with the squared depth: σ(z) = sigma_m + sigma_per_m * z^2.
    pub sigma_per_m: f64,
    /// Depths are rounded to a multiple of this (0: not rounded).
    pub quantisation_m: f64,
    /// Pixels whose exact depth is beyond this are missing (absent: none; the sky, which no ray
    /// hits, is at `max_range_m`).
    pub dropout_beyond_m: Option<f64>,
    /// The chance that a pixel at a depth edge (below) is missing.
    pub edge_dropout: f64,
    /// A pixel is at an edge where it is further than its right neighbour by more than this: the
    /// band beside a nearer surface that a stereo pair's right camera cannot see (its reference
    /// camera being the left one).
    pub edge_jump_m: f64,
    /// What a missing pixel reads: `"zero"`, as a stereo sensor reports it, or `"far"`, the far
    /// end of the range, as a driver's filter that reads an unmatched pixel as nothing near.
    pub missing_reads: MissingDepth,
}

/// What a missing pixel of a noisy depth image reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum MissingDepth {
    /// 0, nearer than anything the camera can see, as the sensor reports it.
    #[default]
    Zero,
    /// 1, the far end of the range, as the sky reads.
    Far,
}

impl MissingDepth {
    /// The normalised depth a missing pixel reads.
    pub fn normalised(self) -> f32 {
        match self {
            MissingDepth::Zero => 0.0,
            MissingDepth::Far => 1.0,
        }
    }
}

impl DepthNoiseConfig {
    /// Whether any part of the noise is on.
    pub fn is_on(&self) -> bool {
        self.sigma_m > 0.0
            || self.sigma_per_m > 0.0
            || self.quantisation_m > 0.0
            || self.dropout_beyond_m.is_some()
            || self.edge_dropout > 0.0
    }

    fn validate(&self, camera: &CameraConfig) -> Result<(), ConfigError> {
        for (field, value) in [
            ("camera.noise.sigma_m", self.sigma_m),
            ("camera.noise.sigma_per_m", self.sigma_per_m),
            ("camera.noise.quantisation_m", self.quantisation_m),
            ("camera.noise.edge_jump_m", self.edge_jump_m),
        ] {
            require(value.is_finite() && value >= 0.0, field, "must be >= 0", value)?;
        }
        require(
            (0.0..=1.0).contains(&self.edge_dropout),
            "camera.noise.edge_dropout",
            "must be a probability in [0, 1]",
            self.edge_dropout,
        )?;
        require(
            self.edge_dropout == 0.0 || self.edge_jump_m > 0.0,
            "camera.noise.edge_jump_m",
            "must be > 0 where camera.noise.edge_dropout is",
            self.edge_jump_m,
        )?;
        if let Some(beyond) = self.dropout_beyond_m {
            require(
                beyond.is_finite() && beyond > camera.min_range_m,
                "camera.noise.dropout_beyond_m",
                "must be > camera.min_range_m",
                beyond,
            )?;
        }
        Ok(())
    }
}

/// The reward of Eq. 8-13 with the spec's choices where the paper gives no value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// Weight w of the visibility terms (Eq. 9); the paper uses 1 and, for a baseline, 0.1.
    pub visibility_weight: f64,
    /// Scale of the exponential visibility penalties (0.2 in Eq. 10 and 11).
    pub visibility_scale: f64,
    /// Lower bound d_l of the safe tracking distance.
    pub distance_min_m: f64,
    /// Upper bound d_u of the safe tracking distance.
    pub distance_max_m: f64,
    /// Penalty for leaving the safe distance band (Eq. 12); it also ends the episode.
    pub safe_distance_penalty: f64,
    /// Penalty for touching an obstacle or the ground (Eq. 13); it also ends the episode.
    pub collision_penalty: f64,
    /// Penalty for each step the line of sight is occluded; not terminal.
    pub occlusion_penalty: f64,
    /// Margin added to obstacle radii for the occlusion test (paper Fig. 4).
    pub occlusion_margin_m: f64,
    /// Shaping beyond the paper's R, for learning only: within this distance of an obstacle's
    /// surface or the ground (from the tracker's collision sphere), each step costs up to
    /// `clearance_penalty`; 0 leaves the term out.
    pub clearance_m: f64,
    /// The clearance term's cost per step at contact; it falls linearly to 0 at `clearance_m`.
    pub clearance_penalty: f64,
    /// Shaping beyond the paper's R, for learning only: added to `collision_penalty` in the
    /// reward the learner trains on, while evaluations score collisions as the paper does. The
    /// default, 20, is the teacher recipe's: it halved the collisions of 2-epoch teachers on
    /// each of 5 seeds (`docs/teacher-recipe.md`).
    pub extra_collision_penalty: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig {
            visibility_weight: 1.0,
            visibility_scale: 0.2,
            distance_min_m: 1.0,
            distance_max_m: 4.0,
            safe_distance_penalty: 10.0,
            collision_penalty: 10.0,
            occlusion_penalty: 0.5,
            occlusion_margin_m: 0.3,
            clearance_m: 0.0,
            clearance_penalty: 0.0,
            extra_collision_penalty: 20.0,
        }
    }
}

/// Episode length and where things start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EpisodeConfig {
    /// Control steps before the episode is truncated (not terminated).
    pub max_steps: u32,
    /// Horizontal distance of the tracker's spawn from the target's.
    pub spawn_distance_m: f64,
    /// Height of the tracker's spawn.
    pub tracker_spawn_height_m: f64,
    /// Obstacles keep this clearance from the segment joining the two spawn points.
    pub spawn_clearance_m: f64,
    /// The target spawns this far inside the arena's edges.
    pub target_spawn_margin_m: f64,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        EpisodeConfig {
            max_steps: 500,
            spawn_distance_m: 2.0,
            tracker_spawn_height_m: 1.5,
            spawn_clearance_m: 1.0,
            target_spawn_margin_m: 5.0,
        }
    }
}

/// Why a configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The text is not valid TOML or does not fit the schema (an unknown key, a wrong type).
    #[error("invalid config: {}", one_line(.0))]
    Parse(toml::de::Error),
    /// A value breaks a constraint; names the field, the constraint and the value.
    #[error("invalid config: `{field}` {constraint} (got {value})")]
    Constraint {
        /// Dotted path of the field, as written in TOML.
        field: &'static str,
        /// What the value must satisfy.
        constraint: &'static str,
        /// The offending value, formatted.
        value: String,
    },
    /// A size would allocate more memory than the machine has available ([`crate::footprint`]).
    #[error(
        "`{field}` = {value} needs {} of memory, more than the {} available",
        crate::footprint::bytes_words(*.needed),
        crate::footprint::bytes_words(*.available)
    )]
    Memory {
        /// Dotted path of the size, as written in TOML (or the argument's name).
        field: &'static str,
        /// The size asked for, formatted (with the sizes it is multiplied by, where there are).
        value: String,
        /// Bytes it would allocate.
        needed: u64,
        /// Bytes of memory available.
        available: u64,
    },
    /// An override names a key the config does not have, or gives a value of the wrong type.
    #[error("invalid config: `{field}` {problem}")]
    Override {
        /// Dotted path of the key, as written in TOML.
        field: String,
        /// What is wrong with it.
        problem: String,
    },
}

/// A TOML error on one line: its message, where, and the source line it points at (quoted),
/// without the gutter and caret lines it draws, so that every error of the command line stays one line.
fn one_line(error: &toml::de::Error) -> String {
    let text = error.to_string();
    let parts: Vec<String> = text
        .lines()
        .map(str::trim)
        .filter(|line| !line.is_empty() && !line.starts_with('|'))
        .map(|line| match line.split_once(" | ") {
            Some((number, source)) if number.chars().all(|c| c.is_ascii_digit()) => format!("`{}`", source.trim()),
            _ => line.to_string(),
        })
        .collect();
    parts.join(", ")
}

// The TOML error is shown in the message, so it is not also chained as a source (which would
// print it twice under anyhow's `{:#}`).
impl From<toml::de::Error> for ConfigError {
    fn from(error: toml::de::Error) -> Self {
        ConfigError::Parse(error)
    }
}

/// Fails with [`ConfigError::Constraint`] naming `field` unless `ok`: the one way every config of
/// the workspace reports a broken constraint.
pub fn require(
    ok: bool,
    field: &'static str,
    constraint: &'static str,
    value: impl std::fmt::Debug,
) -> Result<(), ConfigError> {
    if ok { Ok(()) } else { Err(ConfigError::Constraint { field, constraint, value: format!("{value:?}") }) }
}

fn positive(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

fn all_positive(xs: &[f64]) -> bool {
    xs.iter().all(|&x| positive(x))
}

/// A config file that could not be read, or whose content was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigFileError {
    /// The file could not be read.
    #[error("cannot read config {path}: {error}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        error: std::io::Error,
    },
    /// The file's content is not a valid config.
    #[error("config {path}: {error}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Why it was refused.
        error: ConfigError,
    },
}

/// A config that lives in a TOML file: parsed with unknown keys refused, then validated. Every
/// config file of the workspace is read through [`TomlConfig::read`].
pub trait TomlConfig: Sized + serde::de::DeserializeOwned {
    /// Checks every constraint, reporting the first broken one.
    fn validate(&self) -> Result<(), ConfigError>;

    /// Parses TOML and validates it.
    fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let config: Self = toml::from_str(text)?;
        config.validate()?;
        Ok(config)
    }

    /// Reads, parses and validates the file at `path`.
    fn read(path: &Path) -> Result<Self, ConfigFileError> {
        let text =
            std::fs::read_to_string(path).map_err(|error| ConfigFileError::Read { path: path.to_path_buf(), error })?;
        Self::from_toml_str(&text).map_err(|error| ConfigFileError::Invalid { path: path.to_path_buf(), error })
    }
}

/// Writes every key of `overrides` into `base`, tables merged key by key: the one way a config is
/// changed by a partial file (a scenario, an experiment's `set`). A key of `base` (which holds a
/// whole config, defaults included) must keep its type (an integer may stand for a float); a key
/// `base` lacks, which may be an optional field left out, is added and its path pushed on `added`,
/// for the typed config to accept or refuse. `prefix` is the dotted path of `base`, for the errors.
pub fn merge_overrides(
    base: &mut toml::Table,
    overrides: &toml::Table,
    prefix: &str,
    added: &mut Vec<String>,
) -> Result<(), ConfigError> {
    for (key, new) in overrides {
        let field = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
        let refuse = |problem: String| ConfigError::Override { field: field.clone(), problem };
        let Some(old) = base.get_mut(key) else {
            base.insert(key.clone(), new.clone());
            added.push(field);
            continue;
        };
        match (old, new) {
            (toml::Value::Table(old), toml::Value::Table(new)) => merge_overrides(old, new, &field, added)?,
            (old @ toml::Value::Float(_), toml::Value::Integer(i)) => *old = toml::Value::Float(*i as f64),
            (old, new) if std::mem::discriminant(old) == std::mem::discriminant(new) => *old = new.clone(),
            (old, new) => {
                return Err(refuse(format!("must be {}, not {}", old.type_str(), new.type_str())));
            }
        }
    }
    Ok(())
}

/// `config` with `overrides` merged in ([`merge_overrides`]), then validated.
pub fn with_overrides<C: TomlConfig + Serialize>(config: &C, overrides: &toml::Table) -> Result<C, ConfigError> {
    let mut table = toml::Table::try_from(config).expect("a config serialises to a TOML table");
    let mut added = Vec::new();
    merge_overrides(&mut table, overrides, "", &mut added)?;
    let config: C = toml::Value::Table(table).try_into().map_err(|error| match added.first() {
        Some(field) => ConfigError::Override {
            field: field.clone(),
            problem: format!("is not a key of this config, or not of its type ({})", one_line(&error)),
        },
        None => ConfigError::Parse(error),
    })?;
    config.validate()?;
    Ok(config)
}

/// A test scenario: changes to the task a trained policy is evaluated or shown on, read from a
/// TOML file of `[obstacles]`, `[target]` and `[episode]` keys, and, to perturb the quadrotor and
/// its sensor as the real one may differ from the trained one, `[quadrotor]` keys and the depth
/// camera's `[camera.noise]`. The rest of the camera and the reward stay the policy's own, since
/// its networks and its values were made for them.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    overrides: toml::Table,
}

impl Scenario {
    /// The tables a scenario may change.
    pub const TABLES: [&'static str; 5] = ["obstacles", "target", "episode", "quadrotor", "camera"];

    /// Parses a scenario; keys are checked against a config when applied.
    pub fn from_toml_str(text: &str) -> Result<Scenario, ConfigError> {
        let overrides: toml::Table = toml::from_str(text)?;
        for (key, value) in &overrides {
            if !Scenario::TABLES.contains(&key.as_str()) || !value.is_table() {
                return Err(ConfigError::Override {
                    field: key.clone(),
                    problem: "cannot be set by a scenario, which changes only the [obstacles], [target], [episode], \
                              [quadrotor] and [camera.noise] tables"
                        .into(),
                });
            }
        }
        if let Some(camera) = overrides.get("camera").and_then(toml::Value::as_table)
            && let Some(key) = camera.keys().find(|key| *key != "noise")
        {
            return Err(ConfigError::Override {
                field: format!("camera.{key}"),
                problem: "cannot be set by a scenario: the policy's networks were made for its camera; only \
                          [camera.noise] can change"
                    .into(),
            });
        }
        Ok(Scenario { overrides })
    }

    /// Reads a scenario file.
    pub fn read(path: &Path) -> Result<Scenario, ConfigFileError> {
        let text =
            std::fs::read_to_string(path).map_err(|error| ConfigFileError::Read { path: path.to_path_buf(), error })?;
        Scenario::from_toml_str(&text).map_err(|error| ConfigFileError::Invalid { path: path.to_path_buf(), error })
    }

    /// `sim` with this scenario's changes, validated.
    pub fn apply(&self, sim: &SimConfig) -> Result<SimConfig, ConfigError> {
        with_overrides(sim, &self.overrides)
    }
}

impl TomlConfig for SimConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        SimConfig::validate(self)
    }
}

impl SimConfig {
    /// Checks every constraint, reporting the first broken one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let q = &self.quadrotor;
        require(positive(q.control_dt_s), "quadrotor.control_dt_s", "must be > 0", q.control_dt_s)?;
        require(
            positive(q.max_substep_s) && q.max_substep_s <= q.control_dt_s,
            "quadrotor.max_substep_s",
            "must be > 0 and <= quadrotor.control_dt_s",
            q.max_substep_s,
        )?;
        require(
            q.control_dt_s / q.max_substep_s <= 1000.0,
            "quadrotor.max_substep_s",
            "must split a control step into at most 1000 sub-steps",
            q.max_substep_s,
        )?;
        require(
            q.gravity_m_s2.is_finite() && q.gravity_m_s2 >= 0.0,
            "quadrotor.gravity_m_s2",
            "must be >= 0",
            q.gravity_m_s2,
        )?;
        require(positive(q.mass_kg), "quadrotor.mass_kg", "must be > 0", q.mass_kg)?;
        require(
            all_positive(&q.inertia_kg_m2),
            "quadrotor.inertia_kg_m2",
            "must be > 0 on every axis",
            q.inertia_kg_m2,
        )?;
        require(
            q.rotor_xy_m.iter().flatten().all(|x| x.is_finite()),
            "quadrotor.rotor_xy_m",
            "must be finite",
            q.rotor_xy_m,
        )?;
        require(
            positive(q.motor_time_constant_s),
            "quadrotor.motor_time_constant_s",
            "must be > 0",
            q.motor_time_constant_s,
        )?;
        require(
            q.motor_speed_min_rad_s.is_finite() && q.motor_speed_min_rad_s >= 0.0,
            "quadrotor.motor_speed_min_rad_s",
            "must be >= 0",
            q.motor_speed_min_rad_s,
        )?;
        require(
            positive(q.motor_speed_max_rad_s) && q.motor_speed_max_rad_s > q.motor_speed_min_rad_s,
            "quadrotor.motor_speed_max_rad_s",
            "must be > quadrotor.motor_speed_min_rad_s",
            q.motor_speed_max_rad_s,
        )?;
        require(
            positive(q.thrust_coefficient_n_s2),
            "quadrotor.thrust_coefficient_n_s2",
            "must be > 0",
            q.thrust_coefficient_n_s2,
        )?;
        require(
            positive(q.yaw_torque_per_thrust_m),
            "quadrotor.yaw_torque_per_thrust_m",
            "must be > 0",
            q.yaw_torque_per_thrust_m,
        )?;
        require(
            all_positive(&q.body_rate_max_rad_s),
            "quadrotor.body_rate_max_rad_s",
            "must be > 0 on every axis",
            q.body_rate_max_rad_s,
        )?;
        require(
            all_positive(&q.rate_gain_per_s),
            "quadrotor.rate_gain_per_s",
            "must be > 0 on every axis",
            q.rate_gain_per_s,
        )?;
        require(positive(q.collision_radius_m), "quadrotor.collision_radius_m", "must be > 0", q.collision_radius_m)?;
        require(
            q.action_latency_steps() <= MAX_ACTION_LATENCY_STEPS,
            "quadrotor.extra_action_latency_steps",
            "must keep the delay within 2 control steps, action_one_step_late's included",
            q.extra_action_latency_steps,
        )?;
        let hover_thrust = q.mass_kg * q.gravity_m_s2 / 4.0;
        let max_thrust = q.thrust_coefficient_n_s2 * q.motor_speed_max_rad_s.powi(2);
        require(
            hover_thrust < max_thrust,
            "quadrotor.motor_speed_max_rad_s",
            "must give more rotor thrust than hover needs",
            q.motor_speed_max_rad_s,
        )?;

        let t = &self.target;
        require(
            t.altitude_m.is_finite() && t.altitude_m > t.radius_m,
            "target.altitude_m",
            "must be > target.radius_m (the target flies above the ground)",
            t.altitude_m,
        )?;
        require(positive(t.accel_max_m_s2), "target.accel_max_m_s2", "must be > 0", t.accel_max_m_s2)?;
        require(positive(t.speed_max_m_s), "target.speed_max_m_s", "must be > 0", t.speed_max_m_s)?;
        require(positive(t.radius_m), "target.radius_m", "must be > 0", t.radius_m)?;
        require(
            t.clearance_m.is_finite() && t.clearance_m >= 0.0,
            "target.clearance_m",
            "must be >= 0",
            t.clearance_m,
        )?;
        require(
            positive(t.position_gain_per_s2),
            "target.position_gain_per_s2",
            "must be > 0",
            t.position_gain_per_s2,
        )?;
        require(positive(t.damping_gain_per_s), "target.damping_gain_per_s", "must be > 0", t.damping_gain_per_s)?;
        require(positive(t.goal_tolerance_m), "target.goal_tolerance_m", "must be > 0", t.goal_tolerance_m)?;
        require(t.goal_attempts >= 1, "target.goal_attempts", "must be >= 1", t.goal_attempts)?;
        require(t.max_leg_steps >= 1, "target.max_leg_steps", "must be >= 1", t.max_leg_steps)?;

        let o = &self.obstacles;
        require(o.count <= 1024, "obstacles.count", "must be <= 1024", o.count)?;
        require(positive(o.radius_min_m), "obstacles.radius_min_m", "must be > 0", o.radius_min_m)?;
        require(
            o.radius_max_m.is_finite() && o.radius_max_m >= o.radius_min_m,
            "obstacles.radius_max_m",
            "must be >= obstacles.radius_min_m",
            o.radius_max_m,
        )?;
        require(all_positive(&o.arena_size_m), "obstacles.arena_size_m", "must be > 0 on both axes", o.arena_size_m)?;
        require(
            o.centre_height_min_m.is_finite(),
            "obstacles.centre_height_min_m",
            "must be finite",
            o.centre_height_min_m,
        )?;
        require(
            o.centre_height_max_m.is_finite() && o.centre_height_max_m >= o.centre_height_min_m,
            "obstacles.centre_height_max_m",
            "must be >= obstacles.centre_height_min_m",
            o.centre_height_max_m,
        )?;

        let c = &self.camera;
        require(c.width_px >= 1 && c.width_px <= 4096, "camera.width_px", "must be in 1..=4096", c.width_px)?;
        require(c.height_px >= 1 && c.height_px <= 4096, "camera.height_px", "must be in 1..=4096", c.height_px)?;
        require(
            c.hfov_deg.is_finite() && c.hfov_deg > 0.0 && c.hfov_deg < 180.0,
            "camera.hfov_deg",
            "must be in (0, 180)",
            c.hfov_deg,
        )?;
        require(positive(c.min_range_m), "camera.min_range_m", "must be > 0", c.min_range_m)?;
        require(
            c.max_range_m.is_finite() && c.max_range_m > c.min_range_m,
            "camera.max_range_m",
            "must be > camera.min_range_m",
            c.max_range_m,
        )?;

        c.noise.validate(c)?;

        let r = &self.reward;
        for (field, value) in [
            ("reward.visibility_weight", r.visibility_weight),
            ("reward.visibility_scale", r.visibility_scale),
            ("reward.safe_distance_penalty", r.safe_distance_penalty),
            ("reward.collision_penalty", r.collision_penalty),
            ("reward.occlusion_penalty", r.occlusion_penalty),
            ("reward.occlusion_margin_m", r.occlusion_margin_m),
            ("reward.clearance_m", r.clearance_m),
            ("reward.clearance_penalty", r.clearance_penalty),
            ("reward.extra_collision_penalty", r.extra_collision_penalty),
        ] {
            require(value.is_finite() && value >= 0.0, field, "must be >= 0", value)?;
        }
        require(positive(r.distance_min_m), "reward.distance_min_m", "must be > 0", r.distance_min_m)?;
        require(
            r.distance_max_m.is_finite() && r.distance_max_m > r.distance_min_m,
            "reward.distance_max_m",
            "must be > reward.distance_min_m (d_u > d_l)",
            r.distance_max_m,
        )?;

        let e = &self.episode;
        require(e.max_steps >= 1, "episode.max_steps", "must be >= 1", e.max_steps)?;
        require(positive(e.spawn_distance_m), "episode.spawn_distance_m", "must be > 0", e.spawn_distance_m)?;
        require(
            (self.reward.distance_min_m..=self.reward.distance_max_m).contains(&e.spawn_distance_m),
            "episode.spawn_distance_m",
            "must lie in the reward's distance band [reward.distance_min_m, reward.distance_max_m] (an episode outside it ends at once)",
            e.spawn_distance_m,
        )?;
        require(
            e.tracker_spawn_height_m.is_finite() && e.tracker_spawn_height_m > q.collision_radius_m,
            "episode.tracker_spawn_height_m",
            "must be > quadrotor.collision_radius_m (the tracker spawns above the ground)",
            e.tracker_spawn_height_m,
        )?;
        require(
            e.spawn_clearance_m.is_finite() && e.spawn_clearance_m >= 0.0,
            "episode.spawn_clearance_m",
            "must be >= 0",
            e.spawn_clearance_m,
        )?;
        require(
            e.target_spawn_margin_m.is_finite()
                && e.target_spawn_margin_m >= 0.0
                && 2.0 * e.target_spawn_margin_m < o.arena_size_m[0].min(o.arena_size_m[1]),
            "episode.target_spawn_margin_m",
            "must be >= 0 and leave room inside the arena",
            e.target_spawn_margin_m,
        )?;
        if let Some(range) = self.state.obstacle_range_m {
            require(positive(range), "state.obstacle_range_m", "must be > 0", range)?;
        }
        self.randomize.validate(self)?;
        Ok(())
    }
}
