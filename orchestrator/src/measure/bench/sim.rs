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
}

/// Runs every measurement; `quick` shortens them for smoke tests.
pub fn run(config: SimConfig, batch: usize, quick: bool) -> Result<SimReport, sim::ConfigError> {
    let model = SimModel::new(config)?;
    let budget = if quick { Duration::from_millis(40) } else { Duration::from_millis(400) };
    let one = pool(1);
    let two = pool(2);

    let view = crate::watch::console::View::new("bench sim", 5, "figures", 0);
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
    let depth_images_per_s = best_rate(budget, || {
        for (pose, obstacles, target) in &scenes {
            model.camera.render(pose, obstacles, target, &mut image);
            black_box(&image);
        }
        scenes.len() as u64
    });
    view.advance();
    let depth_images_per_s_parry = best_rate(budget, || {
        for (pose, obstacles, target) in scenes.iter().take(4) {
            render_parry(&model.camera, pose, obstacles, target, &mut image);
            black_box(&image);
        }
        4
    });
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
    })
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
        ];
        let mut out = format!(
            "quadtrack bench sim on {}\nbatch of {} envs; rates per core unless a speedup\n\n",
            self.machine, self.batch_envs
        );
        out += &super::goal_rows(&rows);
        out
    }
}
