//! One tracking episode at a time: spawn, step, observe. A pure function of (model, seed, actions).

use rand_pcg::Pcg64;

use crate::camera::{Camera, CameraPose, view_angles};
use crate::config::{ConfigError, EpisodeTask, MAX_ACTION_LATENCY_STEPS, SimConfig};
use crate::depth_noise::DepthNoise;
use crate::math::{Real, Vec2, Vec3};
use crate::obs::{self, OBSTACLE_SLOT_LEN, OBSTACLE_SLOTS, ProprioInputs, TEACHER_OBSTACLES, TEACHER_PROPRIO};
use crate::obstacles::{self, Sphere};
use crate::quadrotor::{Action, Command, QuadState, QuadrotorModel};
use crate::reward::{self, RewardTerms, StepGeometry};
use crate::target::{self, Blocker, TargetState};

/// A validated config with every derived quantity computed once.
#[derive(Debug, Clone)]
pub struct SimModel {
    /// The validated configuration this model was built from.
    pub config: SimConfig,
    /// Derived quadrotor constants.
    pub quadrotor: QuadrotorModel,
    /// Derived camera intrinsics and tables.
    pub camera: Camera,
    /// The depth sensor's noise model, where the config turns it on.
    pub depth_noise: Option<DepthNoise>,
    /// Obstacles keep this far (beyond their radius) from the segment joining the spawn points:
    /// the configured spawn clearance, but never less than the target or tracker needs.
    spawn_keep_out_m: Real,
}

impl SimModel {
    /// Validates `config` and derives the model.
    pub fn new(config: SimConfig) -> Result<SimModel, ConfigError> {
        config.validate()?;
        let spawn_keep_out_m = config
            .episode
            .spawn_clearance_m
            .max(config.target.radius_m + config.target.clearance_m)
            // The largest collision sphere an episode may draw, so that none starts touching.
            .max(config.quadrotor.collision_radius_m * config.randomize.collision_radius_scale.map_or(1.0, |r| r[1]));
        Ok(SimModel {
            quadrotor: QuadrotorModel::new(&config.quadrotor),
            camera: Camera::new(&config.camera),
            depth_noise: DepthNoise::new(&config.camera),
            spawn_keep_out_m,
            config,
        })
    }

    /// Length of one control step.
    pub fn control_dt_s(&self) -> Real {
        self.config.quadrotor.control_dt_s
    }
}

/// The seed of episode `episode` of environment `env_index` in a run seeded with `run_seed`:
/// every random draw of that episode comes from it.
pub fn episode_rng(run_seed: u64, env_index: u32, episode: u32) -> Pcg64 {
    const STREAM: u128 = 0x5851_f42d_4c95_7f2d_1405_7b7e_f767_814f;
    Pcg64::new(((run_seed as u128) << 64) | ((env_index as u128) << 32) | episode as u128, STREAM)
}

/// What one control step produced besides the new state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// The reward, term by term.
    pub terms: RewardTerms,
    /// The episode ended in a terminal state (collision, distance band): do not bootstrap.
    pub terminated: bool,
    /// The episode hit its time limit without terminating: bootstrap from the final state.
    pub truncated: bool,
}

/// The seed of the depth noise of step `step` of an episode: a stream of its own beside the
/// episode's, so that turning the noise on changes no other draw.
fn image_rng(run_seed: u64, env_index: u32, episode: u32, step: u32) -> Pcg64 {
    const STREAM: u128 = 0x2f8e_5c3b_91d7_4a06_e1b3_6c4f_0a9d_8257;
    Pcg64::new(((run_seed as u128) << 64) | ((env_index as u128) << 32) | episode as u128, STREAM + step as u128)
}

/// An episode's draws from the config's `randomize` ranges, kept out of line.
#[derive(Debug, Clone)]
struct Drawn {
    task: EpisodeTask,
    /// The drawn quadrotor's derived constants, where its dynamics are drawn.
    quadrotor: Option<QuadrotorModel>,
}

/// The quadrotor of an episode: drawn, or the model's.
fn quadrotor_of<'m>(drawn: Option<&'m Drawn>, model: &'m SimModel) -> &'m QuadrotorModel {
    drawn.and_then(|drawn| drawn.quadrotor.as_ref()).unwrap_or(&model.quadrotor)
}

/// One environment: the tracker, the target, the obstacles and the episode's random stream.
#[derive(Debug, Clone)]
pub struct Env {
    /// The tracker quadrotor.
    pub quad: QuadState,
    /// The target vehicle.
    pub target: TargetState,
    /// This episode's obstacles.
    pub obstacles: Vec<Sphere>,
    blockers: Vec<Blocker>,
    /// The commands of the actions not yet applied, oldest first: as many as the episode's
    /// quadrotor has steps of latency ([`crate::config::QuadrotorConfig::action_latency_steps`]).
    pending: [Command; MAX_ACTION_LATENCY_STEPS as usize],
    /// Control steps taken in this episode.
    pub step_count: u32,
    /// Index of the current episode of this environment, from 0.
    pub episode: u32,
    run_seed: u64,
    env_index: u32,
    rng: Pcg64,
    /// This episode's task when it is drawn from the config's `randomize` ranges; None: the
    /// config's own (kept out of line, so that an environment stays as small as without it).
    drawn: Option<Box<Drawn>>,
}

impl Env {
    /// Environment `env_index` of a run seeded with `run_seed`, at the start of its episode 0.
    pub fn new(model: &SimModel, run_seed: u64, env_index: u32) -> Env {
        let count = model.config.randomize.obstacle_count.map_or(model.config.obstacles.count, |r| r[1]) as usize;
        let mut env = Env {
            quad: model.quadrotor.hovering(Vec3::zeros(), 0.0, true),
            target: TargetState {
                position: Vec2::zeros(),
                velocity: Vec2::zeros(),
                goal: Vec2::zeros(),
                replan_cooldown: 0,
            },
            obstacles: Vec::with_capacity(count),
            blockers: Vec::with_capacity(count),
            pending: [model.quadrotor.zero_command(); MAX_ACTION_LATENCY_STEPS as usize],
            step_count: 0,
            episode: 0,
            run_seed,
            env_index,
            rng: episode_rng(run_seed, env_index, 0),
            drawn: None,
        };
        env.spawn(model);
        env
    }

    /// Ends the current episode and starts the next one of this environment.
    pub fn reset(&mut self, model: &SimModel) {
        self.episode = self.episode.wrapping_add(1);
        self.spawn(model);
    }

    /// Lays out the current episode from its seed (no allocation once the vectors have grown).
    fn spawn(&mut self, model: &SimModel) {
        let c = &model.config;
        self.rng = episode_rng(self.run_seed, self.env_index, self.episode);
        let rng = &mut self.rng;
        use rand::Rng;
        // Drawn first, and only where a range is set: without one the episode is as before.
        if c.randomize.any() {
            let task = c.randomize.draw(c, rng);
            let quadrotor = c.randomize.draws_dynamics().then(|| QuadrotorModel::new(&task.quadrotor));
            match &mut self.drawn {
                Some(drawn) => **drawn = Drawn { task, quadrotor },
                None => self.drawn = Some(Box::new(Drawn { task, quadrotor })),
            }
        }
        let nominal;
        let task = match &self.drawn {
            Some(drawn) => &drawn.task,
            None => {
                nominal = EpisodeTask::nominal(c);
                &nominal
            }
        };
        let margin = c.episode.target_spawn_margin_m;
        let [size_x, size_y] = task.obstacles.arena_size_m;
        let target_xy = Vec2::new(
            (rng.random::<Real>() - 0.5) * (size_x - 2.0 * margin),
            (rng.random::<Real>() - 0.5) * (size_y - 2.0 * margin),
        );
        let bearing = rng.random::<Real>() * std::f64::consts::TAU;
        let offset = Vec2::new(bearing.cos(), bearing.sin()) * task.spawn_distance_m;
        let tracker = Vec3::new(target_xy.x + offset.x, target_xy.y + offset.y, c.episode.tracker_spawn_height_m);
        let target_world = Vec3::new(target_xy.x, target_xy.y, c.target.altitude_m);
        obstacles::generate(&task.obstacles, &target_world, &tracker, model.spawn_keep_out_m, rng, &mut self.obstacles);
        target::blockers(&task.target, &self.obstacles, &mut self.blockers);
        self.target = TargetState { position: target_xy, velocity: Vec2::zeros(), goal: target_xy, replan_cooldown: 0 };
        let arena = task.obstacles.arena_size_m;
        target::plan(&task.target, model.control_dt_s(), arena, &self.blockers, rng, &mut self.target);
        let yaw = (-offset.y).atan2(-offset.x);
        let quadrotor = quadrotor_of(self.drawn.as_deref(), model);
        self.quad = quadrotor.hovering(tracker, yaw, c.quadrotor.spawn_motors_at_hover);
        self.pending = [quadrotor.zero_command(); MAX_ACTION_LATENCY_STEPS as usize];
        self.step_count = 0;
    }

    /// The command this step applies with `latency` steps of it: `wanted` itself without
    /// latency, else the oldest pending one, `wanted` joining the queue.
    fn delayed(&mut self, latency: u32, wanted: Command) -> Command {
        match latency as usize {
            0 => wanted,
            latency => {
                let applied = self.pending[0];
                self.pending.copy_within(1..latency, 0);
                self.pending[latency - 1] = wanted;
                applied
            }
        }
    }

    /// Applies `action` for one control step and scores the result. Does not reset.
    pub fn step(&mut self, model: &SimModel, action: &Action) -> StepOutcome {
        let c = &model.config;
        let wanted = quadrotor_of(self.drawn.as_deref(), model).command_from_action(action);
        let latency = self.drawn.as_ref().map_or(&c.quadrotor, |drawn| &drawn.task.quadrotor).action_latency_steps();
        let command = self.delayed(latency, wanted);
        quadrotor_of(self.drawn.as_deref(), model).step(&mut self.quad, &command);
        let (target_config, arena) = match &self.drawn {
            Some(drawn) => (&drawn.task.target, drawn.task.obstacles.arena_size_m),
            None => (&c.target, c.obstacles.arena_size_m),
        };
        if target::wants_new_goal(target_config, &self.target) {
            target::plan(target_config, model.control_dt_s(), arena, &self.blockers, &mut self.rng, &mut self.target);
        }
        target::step(target_config, model.control_dt_s(), &mut self.target);
        self.step_count += 1;
        let geometry = self.geometry(model);
        let terminated = reward::terminates(&c.reward, &geometry);
        StepOutcome {
            terms: reward::reward(&c.reward, model.camera.hfov_rad, model.camera.vfov_rad, &geometry),
            terminated,
            truncated: !terminated && self.step_count >= c.episode.max_steps,
        }
    }

    /// This episode's task: the config's (`model`'s), or drawn from its `randomize` ranges.
    pub fn task(&self, model: &SimModel) -> EpisodeTask {
        self.drawn.as_ref().map_or_else(|| EpisodeTask::nominal(&model.config), |drawn| drawn.task.clone())
    }

    /// The target's centre in the world frame.
    pub fn target_position(&self, model: &SimModel) -> Vec3 {
        Vec3::new(self.target.position.x, self.target.position.y, model.config.target.altitude_m)
    }

    /// The target's velocity in the world frame.
    pub fn target_velocity(&self) -> Vec3 {
        Vec3::new(self.target.velocity.x, self.target.velocity.y, 0.0)
    }

    /// The camera's pose: at the body origin, looking along body x.
    pub fn camera_pose(&self) -> CameraPose {
        CameraPose::from_body(self.quad.position, &self.quad.rotation())
    }

    /// The radius of the tracker's collision sphere: the config's, or this episode's draw.
    fn collision_radius_m(&self, model: &SimModel) -> Real {
        self.drawn.as_ref().map_or(&model.config.quadrotor, |drawn| &drawn.task.quadrotor).collision_radius_m
    }

    /// The reward's inputs in the current state.
    pub fn geometry(&self, model: &SimModel) -> StepGeometry {
        let target = self.target_position(model);
        let (gamma_rad, psi_rad) = view_angles(&self.camera_pose().to_camera(&target));
        StepGeometry {
            gamma_rad,
            psi_rad,
            distance_m: (target - self.quad.position).norm(),
            occluded: obstacles::occluded(
                &self.quad.position,
                &target,
                &self.obstacles,
                model.config.reward.occlusion_margin_m,
            ),
            collided: obstacles::collides(&self.quad.position, self.collision_radius_m(model), &self.obstacles),
            clearance_m: if model.config.reward.clearance_m > 0.0 {
                obstacles::clearance(&self.quad.position, self.collision_radius_m(model), &self.obstacles)
            } else {
                Real::INFINITY
            },
        }
    }

    /// Writes the proprioception block ([`obs::PROPRIO_LEN`] floats).
    pub fn write_proprio(&self, model: &SimModel, out: &mut [f32]) {
        let rotation = self.quad.rotation();
        let inputs = ProprioInputs {
            world_from_body: &rotation,
            velocity: &self.quad.velocity,
            target_offset: &(self.target_position(model) - self.quad.position),
            target_velocity: &(self.target_velocity() - self.quad.velocity),
        };
        obs::write_proprio(&inputs, out);
    }

    /// Writes the teacher's state ([`obs::TEACHER_LEN`] floats).
    pub fn write_teacher(&self, model: &SimModel, out: &mut [f32]) {
        let rotation = self.quad.rotation();
        let mut nearest = [(0.0, 0u32); OBSTACLE_SLOTS];
        let filled = obstacles::nearest(&self.quad.position, &self.obstacles, &mut nearest);
        let slots = &mut out[TEACHER_OBSTACLES];
        for (slot, out) in slots.chunks_exact_mut(OBSTACLE_SLOT_LEN).enumerate() {
            // With fewer obstacles than slots, the farthest of them fills the rest: a slot of
            // zeros would read as an obstacle at the tracker's own position.
            match nearest[..filled].get(slot).or(nearest[..filled].last()) {
                Some(&(_, index)) => {
                    let sphere = &self.obstacles[index as usize];
                    let offset = sphere.centre - self.quad.position;
                    let seen = match model.config.state.obstacle_range_m {
                        Some(range) => match offset.norm() {
                            distance if distance > range => offset * (range / distance),
                            _ => offset,
                        },
                        None => offset,
                    };
                    obs::write_obstacle_slot(&rotation, &seen, sphere.radius, out);
                }
                None => out.fill(0.0),
            }
        }
        self.write_proprio(model, &mut out[TEACHER_PROPRIO]);
    }

    /// Renders the normalised depth image ([`Camera::pixels`] floats).
    pub fn render_depth(&self, model: &SimModel, out: &mut [f32]) {
        let target = Sphere { centre: self.target_position(model), radius: model.config.target.radius_m };
        model.camera.render(&self.camera_pose(), &self.obstacles, &target, out);
        if let Some(noise) = &model.depth_noise {
            let mut rng = image_rng(self.run_seed, self.env_index, self.episode, self.step_count);
            noise.apply(&mut rng, model.camera.width, out);
        }
    }
}
