//! The Rust side of the `quadtrack` Python package: [`VecCore`], a batch of the simulator's
//! environments, stepped into observation arrays that Python owns and hands in, so that nothing
//! is copied between the simulator and the caller's arrays; each step also returns its rewards,
//! end flags and infos dict, built here in Gymnasium's layout. The Gymnasium classes are Python
//! code over it (`quadtrack/env.py`).

use numpy::ndarray::ArrayView2;
use numpy::{PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyReadwriteArrayDyn};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString, PyTuple};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use rayon::{ThreadPool, ThreadPoolBuilder};
use std::ops::Range;

use sim::obs::{
    PROPRIO_ATTITUDE, PROPRIO_LEN, PROPRIO_TARGET_POSITION, PROPRIO_TARGET_VELOCITY, PROPRIO_VELOCITY, TEACHER_LEN,
    TEACHER_OBSTACLES, TEACHER_PROPRIO,
};
mod render;

use sim::footprint;
use sim::{
    ACTION_LEN, ConfigError, Ending, ObsBuffers, OwnedBuffers, RewardTerms, Scenario, SimConfig, SimModel, StepBuffers,
    TomlConfig, VecEnv,
};

/// The sections of a training config (`quadtrack train --config`); the environment reads its
/// `[sim]` and leaves the rest to training.
const TRAIN_SECTIONS: [&str; 6] = ["sim", "ppo", "model", "student", "run", "runtime"];

/// Reads one reward term.
type TermReader = fn(&RewardTerms) -> f32;

/// The reward terms `step` reports, by their name in `infos["reward_terms"]` and how each is
/// read; they sum to the reward.
const REWARD_TERMS: [(&str, TermReader); 5] = [
    ("visibility", |t| t.visibility),
    ("safe_distance", |t| t.safe_distance),
    ("occlusion", |t| t.occlusion),
    ("collision", |t| t.collision),
    ("shaping", |t| t.shaping),
];

/// How an episode can end, by its name in `infos["final_info"]`.
const ENDINGS: [(&str, Ending); 3] =
    [("time_limit", Ending::TimeLimit), ("collision", Ending::Collision), ("lost_target", Ending::DistanceBand)];

/// The proprioception's parts, by name: the tracker's velocity, its attitude (the world-from-body
/// rotation matrix's nine entries), the target's position and velocity relative to the tracker's,
/// the vectors in the tracker's body frame (`sim::obs`).
const PROPRIO_PARTS: [(&str, Range<usize>); 4] = [
    ("velocity", PROPRIO_VELOCITY),
    ("attitude", PROPRIO_ATTITUDE),
    ("target_position", PROPRIO_TARGET_POSITION),
    ("target_velocity", PROPRIO_TARGET_VELOCITY),
];

/// A dict of `parts`' names to their `(start, stop)` indices, each moved on by `offset`.
fn layout<'py>(py: Python<'py>, parts: &[(&str, Range<usize>)], offset: usize) -> PyResult<Bound<'py, PyDict>> {
    let dict = PyDict::new(py);
    for (name, range) in parts {
        dict.set_item(name, (range.start + offset, range.end + offset))?;
    }
    Ok(dict)
}

/// A key of the infos dict and the key of its mask of environments: Gymnasium's "_" and the name.
type KeyPair = (Py<PyString>, Py<PyString>);

/// The infos dict's keys as Python strings, made once, where a `&str` key would be converted
/// anew on every `set_item`.
struct InfoKeys {
    reward_terms: KeyPair,
    final_obs: KeyPair,
    final_info: KeyPair,
    /// Each reward term's keys, in `REWARD_TERMS`' order.
    terms: Vec<KeyPair>,
    /// Each ending's keys, in `ENDINGS`' order.
    endings: Vec<KeyPair>,
}

impl InfoKeys {
    fn new(py: Python<'_>) -> InfoKeys {
        let keys = |name: &str| (PyString::new(py, name).unbind(), PyString::new(py, &format!("_{name}")).unbind());
        InfoKeys {
            reward_terms: keys("reward_terms"),
            final_obs: keys("final_obs"),
            final_info: keys("final_info"),
            terms: REWARD_TERMS.iter().map(|(name, _)| keys(name)).collect(),
            endings: ENDINGS.iter().map(|(name, _)| keys(name)).collect(),
        }
    }
}

/// A new numpy array of `values`, which numpy owns: one Python object, where
/// `PyArray1::from_iter` adds a second for the Rust buffer behind it.
fn array_of<T: numpy::Element + Copy>(py: Python<'_>, values: impl Iterator<Item = T>) -> Bound<'_, PyArray1<T>> {
    let values: Vec<T> = values.collect();
    PyArray1::from_slice(py, &values)
}

thread_local! {
    /// The threads that step environments for calls from this thread: the thread itself and one
    /// helper per further core (`RAYON_NUM_THREADS` sets the count). The caller works on its
    /// step instead of waiting for woken workers: a worker left idle while Python runs between
    /// two steps falls asleep, and in the global pool every step waited for the wake-up.
    static POOL: Result<ThreadPool, String> =
        ThreadPoolBuilder::new().use_current_thread().build().map_err(|error| error.to_string());
}

/// Runs `work` on this thread's pool.
fn on_pool<R: Send>(work: impl FnOnce() -> R + Send) -> Result<R, String> {
    POOL.with(|pool| match pool {
        Ok(pool) => Ok(pool.install(work)),
        Err(error) => Err(format!("cannot start the simulator's threads: {error}")),
    })
}

/// Bytes of memory this process can take: the kernel's estimate of what is available, within the
/// free memory of the cgroup it runs in where that is limited.
fn available_bytes() -> u64 {
    let mut system = sysinfo::System::new();
    system.refresh_memory();
    let cgroup_free = system.cgroup_limits().map_or(u64::MAX, |limits| limits.free_memory);
    system.available_memory().min(cgroup_free)
}

fn refused(error: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(error.to_string())
}

/// The simulator's config from the text of a training config (its `[sim]` table) or of a bare
/// simulator config, then `scenario`'s changes.
fn sim_config(config_toml: Option<&str>, scenario_toml: Option<&str>) -> PyResult<SimConfig> {
    let mut config = match config_toml {
        None => SimConfig::default(),
        Some(text) => {
            let table: toml::Table = toml::from_str(text).map_err(|e| refused(ConfigError::from(e)))?;
            // A training config's sections and a simulator config's have no name in common.
            let is_training_config = table.keys().any(|key| TRAIN_SECTIONS.contains(&key.as_str()));
            if is_training_config {
                if let Some(key) = table.keys().find(|key| !TRAIN_SECTIONS.contains(&key.as_str())) {
                    return Err(refused(format!("invalid config: `{key}` is not a section of a training config")));
                }
                let sim = table.get("sim").cloned().unwrap_or(toml::Value::Table(toml::Table::new()));
                let config: SimConfig = sim.try_into().map_err(|e| refused(ConfigError::from(e)))?;
                config.validate().map_err(refused)?;
                config
            } else {
                SimConfig::from_toml_str(text).map_err(refused)?
            }
        }
    };
    if let Some(text) = scenario_toml {
        config = Scenario::from_toml_str(text).and_then(|s| s.apply(&config)).map_err(refused)?;
    }
    Ok(config)
}

/// A mutable C-contiguous view of `array`, which must hold `want` elements or none.
/// The error for an array that another argument of the same call already holds (rust-numpy's
/// own extraction would panic on it).
fn in_use(name: &str) -> PyErr {
    refused(format!("{name}: the same array is passed for another argument; pass a separate array for each"))
}

/// `array` borrowed for writing, refused with [`in_use`] where another argument holds it.
fn writable<'py, T: numpy::Element>(
    array: &Bound<'py, PyArrayDyn<T>>,
    name: &str,
) -> PyResult<PyReadwriteArrayDyn<'py, T>> {
    array.try_readwrite().map_err(|_| in_use(name))
}

fn slice_of<'a, T: numpy::Element>(
    array: &'a mut PyReadwriteArrayDyn<'_, T>,
    name: &str,
    want: usize,
) -> PyResult<&'a mut [T]> {
    let slice = array.as_slice_mut().map_err(|_| refused(format!("{name}: must be a C-contiguous array")))?;
    if slice.is_empty() || slice.len() == want {
        Ok(slice)
    } else {
        Err(refused(format!("{name}: holds {} elements; expected {want} (or none)", slice.len())))
    }
}

/// A batch of tracking environments with one shared model; episodes reset on their own when
/// they end.
#[pyclass(module = "quadtrack._quadtrack")]
struct VecCore {
    model: SimModel,
    num_envs: usize,
    /// None until the first reset.
    envs: Option<VecEnv>,
    /// What the simulator writes besides the observations, kept between steps so that a step
    /// allocates nothing but the arrays it returns.
    reward: Vec<f32>,
    terms: Vec<RewardTerms>,
    terminated: Vec<u8>,
    truncated: Vec<u8>,
    /// The final observations of the episodes a step ended, each buffer empty where the caller
    /// does not want that observation.
    final_state: Vec<f32>,
    final_proprio: Vec<f32>,
    final_depth: Vec<f32>,
    /// An all-true mask of the batch, read-only, which every step's infos carry beside the
    /// reward terms.
    every: Py<PyArray1<bool>>,
    keys: InfoKeys,
    /// The (height, width) of the `rgb_array` frames once a render mode asked for them, and each
    /// environment's recent trail; None and empty otherwise, so that stepping pays nothing.
    frame: Option<(usize, usize)>,
    trails: Vec<render::Trail>,
}

#[pymethods]
impl VecCore {
    /// `num_envs` environments of the task of `config_toml` (the text of a training config or
    /// of its `[sim]` table; None: the defaults) with the changes of `scenario_toml`, for a caller
    /// that holds the state observations (`state`) and the depth ones (`depth`) besides: refused
    /// before anything is allocated where that needs more memory than is available.
    #[new]
    #[pyo3(signature = (num_envs, config_toml=None, scenario_toml=None, state=true, depth=true))]
    fn new(
        py: Python<'_>,
        num_envs: usize,
        config_toml: Option<&str>,
        scenario_toml: Option<&str>,
        state: bool,
        depth: bool,
    ) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(refused("num_envs: must be at least 1"));
        }
        let config = sim_config(config_toml, scenario_toml)?;
        let needed = footprint::batch_bytes(&config, num_envs as u64, footprint::Observed { state, depth });
        footprint::check_fits("num_envs", num_envs, needed, available_bytes()).map_err(refused)?;
        let model = SimModel::new(config).map_err(refused)?;
        let every = PyArray1::from_vec(py, vec![true; num_envs]);
        every.call_method1("setflags", (false,))?;
        Ok(VecCore {
            model,
            num_envs,
            envs: None,
            reward: vec![0.0; num_envs],
            terms: vec![RewardTerms::default(); num_envs],
            terminated: vec![0; num_envs],
            truncated: vec![0; num_envs],
            final_state: Vec::new(),
            final_proprio: Vec::new(),
            final_depth: Vec::new(),
            every: every.unbind(),
            keys: InfoKeys::new(py),
            frame: None,
            trails: Vec::new(),
        })
    }

    /// Environments in the batch.
    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// Floats of the teacher's state observation.
    #[getter]
    fn state_len(&self) -> usize {
        TEACHER_LEN
    }

    /// Floats of the proprioception the student reads beside its depth image.
    #[getter]
    fn proprio_len(&self) -> usize {
        PROPRIO_LEN
    }

    /// (height, width) of the depth image.
    #[getter]
    fn depth_shape(&self) -> (usize, usize) {
        (self.model.camera.height, self.model.camera.width)
    }

    /// Floats of an action.
    #[getter]
    fn action_len(&self) -> usize {
        ACTION_LEN
    }

    /// Control steps in an episode before its time limit.
    #[getter]
    fn max_steps(&self) -> u32 {
        self.model.config.episode.max_steps
    }

    /// Seconds of one control step.
    #[getter]
    fn control_dt_s(&self) -> f64 {
        self.model.control_dt_s()
    }

    /// The depth camera, for a viewer that draws its frustum: the image's `width` and `height`,
    /// the focal length `focal_px` (square pixels), the depth range (`min_range_m`,
    /// `max_range_m`; a normalised depth of 1 is `max_range_m`), and `body_from_camera`, the
    /// rotation (3 x 3) from the camera frame (x right, y down, z along the optical axis) to the
    /// body frame. The camera sits at the body's origin.
    #[getter]
    fn camera<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let camera = &self.model.camera;
        let dict = PyDict::new(py);
        dict.set_item("width", camera.width)?;
        dict.set_item("height", camera.height)?;
        dict.set_item("focal_px", camera.focal_px)?;
        dict.set_item("min_range_m", camera.min_range_m)?;
        dict.set_item("max_range_m", camera.max_range_m)?;
        let rotation = sim::camera::body_from_camera();
        let rows: Vec<Vec<f64>> = (0..3).map(|r| (0..3).map(|c| rotation[(r, c)]).collect()).collect();
        dict.set_item("body_from_camera", PyArray2::from_vec2(py, &rows)?)?;
        Ok(dict)
    }

    /// The reward's distance band (metres): the tracker keeps the target between these.
    #[getter]
    fn distance_band_m(&self) -> (f64, f64) {
        let reward = &self.model.config.reward;
        (reward.distance_min_m, reward.distance_max_m)
    }

    /// Environment `i`'s scene now, in the world frame (metres, z up), for a viewer: its
    /// `episode` and `step` in it; the tracker's `tracker_position`, `tracker_attitude_wxyz`
    /// (body to world) and collision sphere `tracker_radius_m`; the target's `target_position`
    /// and `target_radius_m`; the episode's `obstacle_centres` (k x 3) and `obstacle_radii` (k);
    /// and the `arena_size_m` (x, y) they fill, centred on the origin. After the step that ends
    /// an episode it shows the next episode's start, which the batch has already begun.
    fn scene<'py>(&self, py: Python<'py>, i: usize) -> PyResult<Bound<'py, PyDict>> {
        let envs = self.started()?;
        let env = envs
            .envs()
            .get(i)
            .ok_or_else(|| refused(format!("i: must be below num_envs ({}), not {i}", self.num_envs)))?;
        let task = env.task(&self.model);
        let point = |v: sim::math::Vec3| [v.x, v.y, v.z];
        let dict = PyDict::new(py);
        dict.set_item("episode", env.episode)?;
        dict.set_item("step", env.step_count)?;
        dict.set_item("tracker_position", PyArray1::from_slice(py, &point(env.quad.position)))?;
        let q = env.quad.attitude;
        dict.set_item("tracker_attitude_wxyz", PyArray1::from_slice(py, &[q.w, q.i, q.j, q.k]))?;
        dict.set_item("tracker_radius_m", task.quadrotor.collision_radius_m)?;
        dict.set_item("target_position", PyArray1::from_slice(py, &point(env.target_position(&self.model))))?;
        dict.set_item("target_radius_m", task.target.radius_m)?;
        let centres: Vec<Vec<f64>> = env.obstacles.iter().map(|o| point(o.centre).to_vec()).collect();
        let centres =
            if centres.is_empty() { PyArray2::zeros(py, [0, 3], false) } else { PyArray2::from_vec2(py, &centres)? };
        dict.set_item("obstacle_centres", centres)?;
        dict.set_item("obstacle_radii", array_of(py, env.obstacles.iter().map(|o| o.radius)))?;
        dict.set_item("arena_size_m", PyArray1::from_slice(py, &task.obstacles.arena_size_m))?;
        Ok(dict)
    }

    /// Starts every environment's first episode of a run seeded with `seed` (the episodes of
    /// `quadtrack`'s own vector environment of that seed).
    fn reset(&mut self, seed: u64) {
        let envs = VecEnv::new(self.model.clone(), self.num_envs, seed);
        for (trail, env) in self.trails.iter_mut().zip(envs.envs()) {
            trail.clear();
            trail.push(&self.model, env);
        }
        self.envs = Some(envs);
    }

    /// Keeps what `render_rgb` draws from (each environment's trail) from now on, for frames of
    /// `height x width` pixels, each side in 16..=4096; refused before anything is allocated
    /// where the frames need more memory than is available.
    fn enable_render(&mut self, height: usize, width: usize) -> PyResult<()> {
        if !render::SIDE_PX.contains(&height) || !render::SIDE_PX.contains(&width) {
            return Err(refused(format!(
                "render_size: (height, width) must each be in 16..=4096, not ({height}, {width})"
            )));
        }
        let needed = (self.num_envs as u64).saturating_mul((height * width * 3) as u64);
        footprint::check_fits("render_size", format!("({height}, {width})"), needed, available_bytes())
            .map_err(refused)?;
        self.frame = Some((height, width));
        self.trails = vec![render::Trail::default(); self.num_envs];
        if let Some(envs) = &self.envs {
            for (trail, env) in self.trails.iter_mut().zip(envs.envs()) {
                trail.push(&self.model, env);
            }
        }
        Ok(())
    }

    /// Draws every environment's current `rgb_array` frame into `frames` (num_envs x height x
    /// width x 3, uint8, C-contiguous).
    fn render_rgb(&self, frames: Bound<'_, PyArrayDyn<u8>>) -> PyResult<()> {
        let mut frames = writable(&frames, "frames")?;
        let envs = self.started()?;
        let (height, width) = self.frame.ok_or_else(|| PyRuntimeError::new_err("render_rgb before enable_render"))?;
        let per_frame = height * width * 3;
        let pixels = slice_of(&mut frames, "frames", self.num_envs * per_frame)?;
        if pixels.is_empty() {
            return Err(refused(format!("frames: expected shape ({}, {height}, {width}, 3)", self.num_envs)));
        }
        for ((frame, env), trail) in pixels.chunks_exact_mut(per_frame).zip(envs.envs()).zip(&self.trails) {
            render::draw(&self.model, env, trail, height, width, frame);
        }
        Ok(())
    }

    /// Writes every environment's current observation into the arrays given (an empty array:
    /// that observation is not wanted).
    fn observe(
        &self,
        state: Bound<'_, PyArrayDyn<f32>>,
        proprio: Bound<'_, PyArrayDyn<f32>>,
        depth: Bound<'_, PyArrayDyn<f32>>,
    ) -> PyResult<()> {
        let (mut state, mut proprio, mut depth) =
            (writable(&state, "state")?, writable(&proprio, "proprio")?, writable(&depth, "depth")?);
        let envs = self.started()?;
        let n = self.num_envs;
        let obs = ObsBuffers {
            teacher: slice_of(&mut state, "state", n * TEACHER_LEN)?,
            proprio: slice_of(&mut proprio, "proprio", n * PROPRIO_LEN)?,
            depth: slice_of(&mut depth, "depth", n * self.model.camera.pixels())?,
        };
        envs.observe(obs).map_err(refused)
    }

    /// Steps every environment with its row of `actions` (num_envs x 4, finite), without the
    /// GIL, on this thread and its pool's helpers, and writes the observations into the arrays
    /// given (an empty array: not wanted); an environment whose episode ended has its next
    /// episode's first observation there. Returns Gymnasium's rest of a step, in new arrays:
    /// rewards (float64), terminations, truncations and the infos (`TrackingVectorEnv.step`).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: Bound<'_, PyArray2<f32>>,
        state: Bound<'_, PyArrayDyn<f32>>,
        proprio: Bound<'_, PyArrayDyn<f32>>,
        depth: Bound<'_, PyArrayDyn<f32>>,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let actions = actions.try_readonly().map_err(|_| in_use("actions"))?;
        let (mut state, mut proprio, mut depth) =
            (writable(&state, "state")?, writable(&proprio, "proprio")?, writable(&depth, "depth")?);
        let n = self.num_envs;
        let pixels = self.model.camera.pixels();
        let Some(envs) = self.envs.as_mut() else {
            return Err(PyRuntimeError::new_err("step before reset: call reset() first"));
        };
        let actions = actions.as_slice().map_err(|_| refused("actions: must be a C-contiguous array"))?;
        if actions.len() != n * ACTION_LEN {
            return Err(refused(format!("actions: expected shape ({n}, {ACTION_LEN})")));
        }
        if let Some(at) = actions.iter().position(|a| !a.is_finite()) {
            return Err(refused(format!(
                "actions: not finite at environment {}, component {}",
                at / ACTION_LEN,
                at % ACTION_LEN
            )));
        }
        let obs = ObsBuffers {
            teacher: slice_of(&mut state, "state", n * TEACHER_LEN)?,
            proprio: slice_of(&mut proprio, "proprio", n * PROPRIO_LEN)?,
            depth: slice_of(&mut depth, "depth", n * pixels)?,
        };
        // The final observations are wanted where the observations are.
        self.final_state.resize(obs.teacher.len(), 0.0);
        self.final_proprio.resize(obs.proprio.len(), 0.0);
        self.final_depth.resize(obs.depth.len(), 0.0);
        let buffers = StepBuffers {
            obs,
            final_obs: ObsBuffers {
                teacher: &mut self.final_state,
                proprio: &mut self.final_proprio,
                depth: &mut self.final_depth,
            },
            reward: &mut self.reward,
            reward_terms: &mut self.terms,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
        };
        py.detach(|| on_pool(|| envs.step(actions, buffers).map_err(|error| error.to_string())))
            .and_then(|stepped| stepped)
            .map_err(refused)?;
        for (e, (trail, env)) in self.trails.iter_mut().zip(envs.envs()).enumerate() {
            if self.terminated[e] != 0 || self.truncated[e] != 0 {
                trail.clear();
            }
            trail.push(&self.model, env);
        }
        let rewards = array_of(py, self.reward.iter().map(|&r| f64::from(r)));
        let terminated = array_of(py, self.terminated.iter().map(|&t| t != 0));
        let truncated = array_of(py, self.truncated.iter().map(|&t| t != 0));
        let infos = self.infos(py)?;
        PyTuple::new(py, [rewards.into_any(), terminated.into_any(), truncated.into_any(), infos.into_any()])
    }

    /// Steps every environment `steps` times with uniform random actions drawn in Rust (from
    /// `seed`), without the GIL, writing the observations asked for into buffers of its own and
    /// returning nothing: the simulator's own rate, beside which `python/bench.py` times `step`.
    #[pyo3(signature = (steps, seed, state, depth))]
    fn step_random(&mut self, py: Python<'_>, steps: usize, seed: u64, state: bool, depth: bool) -> PyResult<()> {
        let n = self.num_envs;
        let envs =
            self.envs.as_mut().ok_or_else(|| PyRuntimeError::new_err("step before reset: call reset() first"))?;
        let run = || {
            let mut rng = Pcg64::seed_from_u64(seed);
            let mut out = OwnedBuffers::new(envs, state, depth);
            let mut actions = vec![0.0f32; n * ACTION_LEN];
            for _ in 0..steps {
                actions.iter_mut().for_each(|a| *a = rng.random_range(-1.0..=1.0));
                envs.step(&actions, out.step_buffers()).map_err(|error| error.to_string())?;
            }
            Ok(())
        };
        py.detach(|| on_pool(run)).and_then(|stepped| stepped).map_err(refused)
    }
}

impl VecCore {
    /// The infos of the step just taken, in Gymnasium's layout for a vector environment: the
    /// reward terms of every environment and, where episodes ended, their final observations
    /// and how each ended (`final_obs`, `final_info`), each beside its mask of environments.
    /// Built here rather than in Python, which paid a numpy call for every array.
    fn infos<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let (every, keys) = (self.every.bind(py), &self.keys);
        let terms = PyDict::new(py);
        for ((_, read), (name, mask)) in REWARD_TERMS.iter().zip(&keys.terms) {
            terms.set_item(name, array_of(py, self.terms.iter().map(read)))?;
            terms.set_item(mask, every)?;
        }
        let infos = PyDict::new(py);
        infos.set_item(&keys.reward_terms.0, terms)?;
        infos.set_item(&keys.reward_terms.1, every)?;
        let endings: Vec<Option<Ending>> = (self.terms.iter().zip(&self.terminated).zip(&self.truncated))
            .map(|((terms, &terminated), &truncated)| {
                (terminated != 0 || truncated != 0).then(|| Ending::of(terms, truncated != 0))
            })
            .collect();
        if endings.iter().all(Option::is_none) {
            return Ok(infos);
        }
        let ended = array_of(py, endings.iter().map(Option::is_some));
        let final_obs: Vec<Py<PyAny>> = (0..self.num_envs)
            .map(|i| if endings[i].is_some() { self.final_observation(py, i) } else { Ok(py.None()) })
            .collect::<PyResult<_>>()?;
        let outcome = PyDict::new(py);
        for ((_, ending), (name, mask)) in ENDINGS.iter().zip(&keys.endings) {
            outcome.set_item(name, array_of(py, endings.iter().map(|e| *e == Some(*ending))))?;
            outcome.set_item(mask, &ended)?;
        }
        infos.set_item(&keys.final_obs.0, PyArray1::from_vec(py, final_obs))?;
        infos.set_item(&keys.final_obs.1, &ended)?;
        infos.set_item(&keys.final_info.0, outcome)?;
        infos.set_item(&keys.final_info.1, &ended)?;
        Ok(infos)
    }

    /// Environment `i`'s final observation, copied out of the final buffers: the state vector
    /// alone where only it is wanted, else a dict of what is (state, proprio, depth image).
    fn final_observation(&self, py: Python<'_>, i: usize) -> PyResult<Py<PyAny>> {
        let state = (!self.final_state.is_empty())
            .then(|| PyArray1::from_slice(py, &self.final_state[i * TEACHER_LEN..][..TEACHER_LEN]));
        if self.final_proprio.is_empty() && self.final_depth.is_empty() {
            return Ok(state.map_or_else(|| py.None(), |state| state.into_any().unbind()));
        }
        let obs = PyDict::new(py);
        if let Some(state) = state {
            obs.set_item("state", state)?;
        }
        if !self.final_proprio.is_empty() {
            obs.set_item("proprio", PyArray1::from_slice(py, &self.final_proprio[i * PROPRIO_LEN..][..PROPRIO_LEN]))?;
        }
        if !self.final_depth.is_empty() {
            let (height, width) = (self.model.camera.height, self.model.camera.width);
            let pixels = height * width;
            let image = ArrayView2::from_shape((height, width), &self.final_depth[i * pixels..][..pixels])
                .map_err(|error| PyRuntimeError::new_err(error.to_string()))?;
            obs.set_item("depth", PyArray2::from_array(py, &image))?;
        }
        Ok(obs.into_any().unbind())
    }

    fn started(&self) -> PyResult<&VecEnv> {
        self.envs.as_ref().ok_or_else(|| PyRuntimeError::new_err("observe before reset: call reset() first"))
    }
}

/// The simulator, for the `quadtrack` package.
#[pymodule]
fn _quadtrack(module: &Bound<'_, PyModule>) -> PyResult<()> {
    module.add_class::<VecCore>()?;
    module.add("REWARD_TERMS", PyTuple::new(module.py(), REWARD_TERMS.map(|(name, _)| name))?)?;
    module.add("ENDINGS", PyTuple::new(module.py(), ENDINGS.map(|(name, _)| name))?)?;
    let py = module.py();
    module.add("PROPRIO_LAYOUT", layout(py, &PROPRIO_PARTS, 0)?)?;
    let state = layout(py, &PROPRIO_PARTS, TEACHER_PROPRIO.start)?;
    state.set_item("obstacles", (TEACHER_OBSTACLES.start, TEACHER_OBSTACLES.end))?;
    module.add("STATE_LAYOUT", state)?;
    module.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
