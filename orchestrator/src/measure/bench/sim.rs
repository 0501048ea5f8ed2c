//! `quadtrack bench sim`: simulator throughput, with the parry ray-cast renderer and one thread as
//! the baselines measured in the same run.
//!
//! Every "per second" figure but the speedups runs on one thread (a rayon pool of one), so it is
//! per core. Each figure is the best of several timed repetitions.

use std::hint::black_box;
use std::time::{Duration, Instant};

use serde::Serialize;
use sim::camera::CameraPose;
use sim::math::Vec3;
use sim::obstacles::Sphere;
use sim::quadrotor::Command;
use sim::render_reference::render_parry;
use sim::{Env, OwnedBuffers, SimConfig, SimModel, VecEnv};

use super::fmt_rate;
use crate::machine::Machine;

/// Timed repetitions per figure; the best counts.
const REPETITIONS: usize = 3;

/// Timed repetitions, each of half the budget, per figure of a speedup. A two-thread run is hit
/// whenever the host takes either of its cores away, so it needs more tries than a one-thread run
/// to find an undisturbed spell.
const SPEEDUP_REPETITIONS: usize = 8;

/// The figures `quadtrack bench sim` reports.
#[derive(Debug, Clone, Serialize)]
pub struct SimReport {
    /// Where it ran.
    pub machine: Machine,
    /// Environments per batch in the environment-step figures.
    pub batch_envs: usize,
    /// RK4 physics sub-steps (controller, motors, mixer, integration) per second, one core.
    pub physics_substeps_per_s: f64,
    /// Environment steps per second with the teacher's state observation, one core.
    pub env_steps_per_s_teacher: f64,
    /// Environment steps per second with the student's depth image and proprioception, one core.
    pub env_steps_per_s_student: f64,
    /// Depth images per second from the fast renderer, one core.
    pub depth_images_per_s: f64,
    /// Depth images per second from the parry3d ray-cast reference renderer, one core.
    pub depth_images_per_s_parry: f64,
    /// Microseconds per depth image from the fast renderer.
    pub depth_image_us: f64,
    /// How many times faster the fast renderer is than the parry reference.
    pub depth_speedup_vs_parry: f64,
    /// Teacher-observation batch throughput on two threads over one thread.
    pub vecenv_speedup_2_threads: f64,
    /// Student-observation batch throughput on two threads over one thread.
    pub vecenv_speedup_2_threads_student: f64,
    /// Teacher environment steps per second, one core, with every `[sim.randomize]` range on,
    /// each at the config's own value, so that only the drawing and the drawn models cost.
    pub env_steps_per_s_teacher_drawn: f64,
    /// That over the same run's rate with every range off (alternated with it).
    pub drawn_over_nominal: f64,
    /// Microseconds per depth image with the noise of `configs/scenarios/perturbed-dynamics.toml`
    /// laid over it.
    pub noisy_depth_image_us: f64,
    /// The noise's share of a depth image's time: noisy over exact (alternated), less one.
    pub depth_noise_share: f64,
}

/// Runs every measurement; `quick` shortens them for smoke tests.
pub fn run(config: SimConfig, batch: usize, quick: bool) -> Result<SimReport, sim::ConfigError> {
    let model = SimModel::new(config)?;
    let budget = if quick { Duration::from_millis(40) } else { Duration::from_millis(400) };
    let one = pool(1);
    let two = pool(2);

    let view = crate::watch::console::View::new("bench sim", 7, "figures", 0);
    let physics_substeps_per_s = one.install(|| best_rate(budget, || physics_substeps(&model, 20_000)));
    view.advance();
    // One and two threads alternate repetition by repetition, so that a slow spell of this shared
    // machine lowers both figures rather than only the one measured during it.
    let env_rates = |student: bool, steps: usize| {
        let mut on_one = EnvBench::new(&model, batch, student);
        let mut on_two = EnvBench::new(&model, batch, student);
        best_rates(budget / 2, || one.install(|| on_one.run(steps)), || two.install(|| on_two.run(steps)))
    };
    let (env_steps_per_s_teacher, teacher_two) = env_rates(false, (3200 / batch).max(1));
    view.advance();
    let (env_steps_per_s_student, student_two) = env_rates(true, (640 / batch).max(1));
    view.advance();
    let vecenv_speedup_2_threads = teacher_two / env_steps_per_s_teacher;
    let vecenv_speedup_2_threads_student = student_two / env_steps_per_s_student;

    let scenes = spawn_scenes(&model, 64);
    let mut image = vec![0.0f32; model.camera.pixels()];
    let depth_images_per_s = best_rate(budget, || render_scenes(&model, &scenes, &mut image, None));
    view.advance();
    let depth_images_per_s_parry = best_rate(budget, || {
        for (pose, obstacles, target) in scenes.iter().take(4) {
            render_parry(&model.camera, pose, obstacles, target, &mut image);
            black_box(&image);
        }
        4
    });
    view.advance();
    let (env_steps_per_s_teacher_drawn, nominal_rate) = drawn_against_nominal(&model, batch, budget, &one);
    view.advance();
    let (noisy_images_per_s, exact_images_per_s) = noisy_against_exact(&model, &scenes, budget);
    view.advance();
    Ok(SimReport {
        machine: Machine::current(),
        batch_envs: batch,
        physics_substeps_per_s,
        env_steps_per_s_teacher,
        env_steps_per_s_student,
        depth_images_per_s,
        depth_images_per_s_parry,
        depth_image_us: 1e6 / depth_images_per_s,
        depth_speedup_vs_parry: depth_images_per_s / depth_images_per_s_parry,
        vecenv_speedup_2_threads,
        vecenv_speedup_2_threads_student,
        env_steps_per_s_teacher_drawn,
        drawn_over_nominal: env_steps_per_s_teacher_drawn / nominal_rate,
        noisy_depth_image_us: 1e6 / noisy_images_per_s,
        depth_noise_share: exact_images_per_s / noisy_images_per_s - 1.0,
    })
}

/// Teacher env steps per second with every range of `[sim.randomize]` on at the config's own
/// values, and with every range off, alternated on one thread.
fn drawn_against_nominal(model: &SimModel, batch: usize, budget: Duration, one: &rayon::ThreadPool) -> (f64, f64) {
    let c = &model.config;
    let mut drawn = c.clone();
    drawn.randomize = sim::config::RandomizeConfig {
        obstacle_count: Some([c.obstacles.count; 2]),
        obstacle_radius_scale: Some([1.0; 2]),
        arena_scale: Some([1.0; 2]),
        target_speed_max_m_s: Some([c.target.speed_max_m_s; 2]),
        target_accel_max_m_s2: Some([c.target.accel_max_m_s2; 2]),
        spawn_distance_m: Some([c.episode.spawn_distance_m; 2]),
        mass_scale: Some([1.0; 2]),
        inertia_scale: Some([1.0; 2]),
        motor_time_constant_scale: Some([1.0; 2]),
        thrust_coefficient_scale: Some([1.0; 2]),
        rate_gain_scale: Some([1.0; 2]),
        action_latency_steps: Some([c.quadrotor.action_latency_steps(); 2]),
        collision_radius_scale: Some([1.0; 2]),
    };
    let drawn = SimModel::new(drawn).expect("the config's own values are valid ranges");
    let steps = (3200 / batch).max(1);
    let (mut on, mut off) = (EnvBench::new(&drawn, batch, false), EnvBench::new(model, batch, false));
    best_rates(budget / 2, || one.install(|| on.run(steps)), || one.install(|| off.run(steps)))
}

/// The shipped scenario whose depth noise the benchmark lays over its images.
const PERTURBED_SCENARIO: &str = include_str!("../../../../configs/scenarios/perturbed-dynamics.toml");

/// Depth images per second with the perturbed scenario's sensor noise and without, alternated.
fn noisy_against_exact(model: &SimModel, scenes: &[(CameraPose, Vec<Sphere>, Sphere)], budget: Duration) -> (f64, f64) {
    let perturbed = sim::Scenario::from_toml_str(PERTURBED_SCENARIO)
        .and_then(|scenario| scenario.apply(&model.config))
        .expect("the shipped perturbed scenario is valid");
    let camera = sim::config::CameraConfig { noise: perturbed.camera.noise, ..model.config.camera.clone() };
    let noise = sim::DepthNoise::new(&camera).expect("the noise is on");
    let mut rng = <rand_pcg::Pcg64 as rand::SeedableRng>::seed_from_u64(2);
    let (mut noisy, mut exact) = (vec![0.0f32; model.camera.pixels()], vec![0.0f32; model.camera.pixels()]);
    best_rates(
        budget / 2,
        || render_scenes(model, scenes, &mut noisy, Some((&noise, &mut rng))),
        || render_scenes(model, scenes, &mut exact, None),
    )
}

/// Renders every scene into `image`, with `noise` laid over each if given; returns the images.
fn render_scenes(
    model: &SimModel,
    scenes: &[(CameraPose, Vec<Sphere>, Sphere)],
    image: &mut [f32],
    mut noise: Option<(&sim::DepthNoise, &mut rand_pcg::Pcg64)>,
) -> u64 {
    for (pose, obstacles, target) in scenes {
        model.camera.render(pose, obstacles, target, image);
        if let Some((noise, rng)) = &mut noise {
            noise.apply(*rng, model.camera.width, image);
        }
        black_box(&image);
    }
    scenes.len() as u64
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a rayon pool of 1 or 2 threads")
}

/// Items per second of `work` (which returns how many items it did) run for `budget`.
fn rate(budget: Duration, work: &mut impl FnMut() -> u64) -> f64 {
    let start = Instant::now();
    let mut items = 0;
    while start.elapsed() < budget {
        items += work();
    }
    items as f64 / start.elapsed().as_secs_f64()
}

/// The best items-per-second of `work` over [`REPETITIONS`] repetitions of `budget`, after a
/// warm-up call (caches, page faults, lazy pools).
fn best_rate(budget: Duration, mut work: impl FnMut() -> u64) -> f64 {
    work();
    (0..REPETITIONS).map(|_| rate(budget, &mut work)).fold(0.0, f64::max)
}

/// The best items-per-second of two workloads over [`SPEEDUP_REPETITIONS`] repetitions that
/// alternate between them.
fn best_rates(budget: Duration, mut first: impl FnMut() -> u64, mut second: impl FnMut() -> u64) -> (f64, f64) {
    first();
    second();
    (0..SPEEDUP_REPETITIONS).fold((0.0, 0.0), |(best_first, best_second), _| {
        let first = rate(budget, &mut first);
        let second = rate(budget, &mut second);
        (f64::max(best_first, first), f64::max(best_second, second))
    })
}

fn physics_substeps(model: &SimModel, substeps: u64) -> u64 {
    let q = &model.quadrotor;
    let mut state = q.hovering(Vec3::new(0.0, 0.0, 2.0), 0.0, true);
    let command = Command { collective_m_s2: q.gravity_m_s2, body_rate_rad_s: Vec3::new(0.3, -0.2, 0.1) };
    for _ in 0..substeps {
        q.substep(&mut state, black_box(&command));
    }
    black_box(&state);
    substeps
}

/// A batch of environments with its buffers and seeded actions around hover.
struct EnvBench {
    batch: usize,
    envs: VecEnv,
    actions: Vec<f32>,
    buffers: OwnedBuffers,
}

/// Batch steps the seeded action table covers before it repeats.
const ACTION_STEPS: usize = 64;

impl EnvBench {
    fn new(model: &SimModel, batch: usize, student: bool) -> EnvBench {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
        let hover = model.quadrotor.action_for_collective(model.quadrotor.gravity_m_s2);
        let mut action = || {
            [
                hover + rng.random_range(-0.1..0.1),
                rng.random_range(-0.2..0.2),
                rng.random_range(-0.2..0.2),
                rng.random_range(-0.3..0.3),
            ]
        };
        let actions = (0..batch * ACTION_STEPS).flat_map(|_| action()).collect();
        let envs = VecEnv::new(model.clone(), batch, 1);
        // A teacher run observes the state only; a student run the proprioception and depth only.
        let buffers = OwnedBuffers::new(&envs, !student, student);
        EnvBench { batch, envs, actions, buffers }
    }

    /// Runs `steps` batch steps; returns the environment steps done.
    fn run(&mut self, steps: usize) -> u64 {
        for step in 0..steps {
            let offset = (step % ACTION_STEPS) * self.batch * 4;
            let actions = &self.actions[offset..offset + self.batch * 4];
            self.envs.step(actions, self.buffers.step_buffers()).expect("benchmark buffers are sized for the batch");
        }
        (steps * self.batch) as u64
    }
}

/// The first frames of `count` episodes: the tracker facing the target, 20 spheres, the ground.
fn spawn_scenes(model: &SimModel, count: u32) -> Vec<(CameraPose, Vec<Sphere>, Sphere)> {
    (0..count)
        .map(|seed| {
            let env = Env::new(model, seed as u64, 0);
            let target = Sphere { centre: env.target_position(model), radius: model.config.target.radius_m };
            (env.camera_pose(), env.obstacles.clone(), target)
        })
        .collect()
}

impl SimReport {
    /// The report as a table, with the goals beside the figures.
    pub fn table(&self) -> String {
        let rows = [
            (
                "physics_substeps_per_s",
                fmt_rate(self.physics_substeps_per_s),
                ">= 2,000,000 (10x Flightmare's 200 kHz)",
                self.physics_substeps_per_s >= 2e6,
            ),
            ("env_steps_per_s_teacher", fmt_rate(self.env_steps_per_s_teacher), "", true),
            ("env_steps_per_s_student", fmt_rate(self.env_steps_per_s_student), "", true),
            (
                "depth_images_per_s",
                fmt_rate(self.depth_images_per_s),
                ">= 100,000 (<= 10 us)",
                self.depth_images_per_s >= 1e5,
            ),
            ("depth_image_us", format!("{:.2}", self.depth_image_us), "<= 10", self.depth_image_us <= 10.0),
            ("depth_images_per_s_parry", fmt_rate(self.depth_images_per_s_parry), "baseline", true),
            (
                "depth_speedup_vs_parry",
                format!("{:.0}x", self.depth_speedup_vs_parry),
                ">= 100x",
                self.depth_speedup_vs_parry >= 100.0,
            ),
            (
                "vecenv_speedup_2_threads",
                format!("{:.2}x", self.vecenv_speedup_2_threads),
                ">= 1.8x",
                self.vecenv_speedup_2_threads >= 1.8,
            ),
            (
                "vecenv_speedup_2_threads_student",
                format!("{:.2}x", self.vecenv_speedup_2_threads_student),
                ">= 1.8x",
                self.vecenv_speedup_2_threads_student >= 1.8,
            ),
            ("env_steps_per_s_teacher_drawn", fmt_rate(self.env_steps_per_s_teacher_drawn), "", true),
            (
                "drawn_over_nominal",
                format!("{:.3}", self.drawn_over_nominal),
                ">= 0.98 (drawing per episode costs nothing per step)",
                self.drawn_over_nominal >= 0.98,
            ),
            ("noisy_depth_image_us", format!("{:.2}", self.noisy_depth_image_us), "", true),
            (
                "depth_noise_share",
                format!("{:.0}%", 100.0 * self.depth_noise_share),
                "<= 20% of a depth image",
                self.depth_noise_share <= 0.20,
            ),
        ];
        let mut out = format!(
            "quadtrack bench sim on {}\nbatch of {} envs; rates per core unless a speedup\n\n",
            self.machine, self.batch_envs
        );
        out += &super::goal_rows(&rows);
        out
    }
}
