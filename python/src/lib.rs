//! The Rust side of the `quadtrack` Python package: [`VecCore`], a batch of the simulator's
//! environments, stepped with numpy arrays that Python owns and hands in, so that nothing is
//! copied between the simulator and the caller's arrays. The Gymnasium interface is Python code
//! over it (`quadtrack/env.py`).

use numpy::{PyReadonlyArray2, PyReadwriteArray1, PyReadwriteArray2, PyReadwriteArrayDyn};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use sim::obs::{PROPRIO_LEN, TEACHER_LEN};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use sim::{
    ACTION_LEN, ConfigError, ObsBuffers, OwnedBuffers, RewardTerms, Scenario, SimConfig, SimModel, StepBuffers, TomlConfig,
    VecEnv,
};

/// The sections of a training config (`quadtrack train --config`); the environment reads its
/// `[sim]` and leaves the rest to training.
const TRAIN_SECTIONS: [&str; 6] = ["sim", "ppo", "model", "student", "run", "runtime"];

/// Reward terms written per environment: visibility, safe distance, occlusion, collision.
const TERMS: usize = 4;

/// How a step ended an episode, as `step` writes it: not at all, at the time limit, in a
/// collision, or by leaving the distance band (the target lost).
fn ending_code(terms: &RewardTerms, terminated: bool, truncated: bool) -> u8 {
    if !(terminated || truncated) {
        return 0;
    }
    match sim::Ending::of(terms, truncated) {
        sim::Ending::TimeLimit => 1,
        sim::Ending::Collision => 2,
        sim::Ending::DistanceBand => 3,
    }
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
    /// The last step's reward terms and end flags as the simulator writes them, kept between
    /// steps so that a step allocates nothing.
    terms: Vec<RewardTerms>,
    terminated: Vec<u8>,
    truncated: Vec<u8>,
}

#[pymethods]
impl VecCore {
    /// `num_envs` environments of the task of `config_toml` (the text of a training config or
    /// of its `[sim]` table; None: the defaults) with the changes of `scenario_toml`.
    #[new]
    #[pyo3(signature = (num_envs, config_toml=None, scenario_toml=None))]
    fn new(num_envs: usize, config_toml: Option<&str>, scenario_toml: Option<&str>) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(refused("num_envs: must be at least 1"));
        }
        let model = SimModel::new(sim_config(config_toml, scenario_toml)?).map_err(refused)?;
        Ok(VecCore {
            model,
            num_envs,
            envs: None,
            terms: vec![RewardTerms::default(); num_envs],
            terminated: vec![0; num_envs],
            truncated: vec![0; num_envs],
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

    /// Starts every environment's first episode of a run seeded with `seed` (the episodes of
    /// `quadtrack`'s own vector environment of that seed).
    fn reset(&mut self, seed: u64) {
        self.envs = Some(VecEnv::new(self.model.clone(), self.num_envs, seed));
    }

    /// Writes every environment's current observation into the arrays given (an empty array:
    /// that observation is not wanted).
    fn observe(
        &self,
        mut state: PyReadwriteArrayDyn<'_, f32>,
        mut proprio: PyReadwriteArrayDyn<'_, f32>,
        mut depth: PyReadwriteArrayDyn<'_, f32>,
    ) -> PyResult<()> {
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
    /// GIL, on the simulator's own threads, and writes the results into the arrays given; an
    /// environment whose episode ended has its final observation in the `final_` arrays and its
    /// next episode's first in the others; `ending` says how each episode that ended did (0: it
    /// did not, 1: time limit, 2: collision, 3: left the distance band).
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (actions, state, proprio, depth, final_state, final_proprio, final_depth, reward, terms, terminated, truncated, ending))]
    fn step(
        &mut self,
        py: Python<'_>,
        actions: PyReadonlyArray2<'_, f32>,
        mut state: PyReadwriteArrayDyn<'_, f32>,
        mut proprio: PyReadwriteArrayDyn<'_, f32>,
        mut depth: PyReadwriteArrayDyn<'_, f32>,
        mut final_state: PyReadwriteArrayDyn<'_, f32>,
        mut final_proprio: PyReadwriteArrayDyn<'_, f32>,
        mut final_depth: PyReadwriteArrayDyn<'_, f32>,
        mut reward: PyReadwriteArray1<'_, f32>,
        mut terms: PyReadwriteArray2<'_, f32>,
        mut terminated: PyReadwriteArray1<'_, bool>,
        mut truncated: PyReadwriteArray1<'_, bool>,
        mut ending: PyReadwriteArray1<'_, u8>,
    ) -> PyResult<()> {
        let n = self.num_envs;
        let pixels = self.model.camera.pixels();
        if self.envs.is_none() {
            return Err(PyRuntimeError::new_err("step before reset: call reset() first"));
        }
        let actions = actions.as_slice().map_err(|_| refused("actions: must be a C-contiguous array"))?;
        if actions.len() != n * ACTION_LEN {
            return Err(refused(format!("actions: expected shape ({n}, {ACTION_LEN})")));
        }
        if let Some(at) = actions.iter().position(|a| !a.is_finite()) {
            return Err(refused(format!("actions: not finite at environment {}, component {}", at / ACTION_LEN, at % ACTION_LEN)));
        }
        let reward = reward.as_slice_mut().map_err(|_| refused("reward: must be C-contiguous"))?;
        let terms_out = terms.as_slice_mut().map_err(|_| refused("terms: must be C-contiguous"))?;
        let terminated = terminated.as_slice_mut().map_err(|_| refused("terminated: must be C-contiguous"))?;
        let truncated = truncated.as_slice_mut().map_err(|_| refused("truncated: must be C-contiguous"))?;
        let ending = ending.as_slice_mut().map_err(|_| refused("ending: must be C-contiguous"))?;
        if [reward.len(), terminated.len(), truncated.len(), ending.len(), terms_out.len() / TERMS] != [n; 5] {
            return Err(refused("reward, terms, terminated, truncated, ending: must hold num_envs (x 4) elements"));
        }
        let buffers = StepBuffers {
            obs: ObsBuffers {
                teacher: slice_of(&mut state, "state", n * TEACHER_LEN)?,
                proprio: slice_of(&mut proprio, "proprio", n * PROPRIO_LEN)?,
                depth: slice_of(&mut depth, "depth", n * pixels)?,
            },
            final_obs: ObsBuffers {
                teacher: slice_of(&mut final_state, "final_state", n * TEACHER_LEN)?,
                proprio: slice_of(&mut final_proprio, "final_proprio", n * PROPRIO_LEN)?,
                depth: slice_of(&mut final_depth, "final_depth", n * pixels)?,
            },
            reward,
            reward_terms: &mut self.terms,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
        };
        let envs = self.envs.as_mut().expect("checked above");
        py.detach(|| envs.step(actions, buffers)).map_err(refused)?;
        for (i, t) in self.terms.iter().enumerate() {
            terms_out[i * TERMS..(i + 1) * TERMS].copy_from_slice(&[t.visibility, t.safe_distance, t.occlusion, t.collision]);
            terminated[i] = self.terminated[i] != 0;
            truncated[i] = self.truncated[i] != 0;
            ending[i] = ending_code(t, terminated[i], truncated[i]);
        }
        Ok(())
    }

    /// Steps every environment `steps` times with uniform random actions drawn in Rust (from
    /// `seed`), without the GIL, writing the observations asked for into buffers of its own and
    /// returning nothing: the simulator's own rate, beside which `python/bench.py` times `step`.
    #[pyo3(signature = (steps, seed, state, depth))]
    fn step_random(&mut self, py: Python<'_>, steps: usize, seed: u64, state: bool, depth: bool) -> PyResult<()> {
        let n = self.num_envs;
        let envs = self.envs.as_mut().ok_or_else(|| PyRuntimeError::new_err("step before reset: call reset() first"))?;
        py.detach(|| {
            let mut rng = Pcg64::seed_from_u64(seed);
            let mut out = OwnedBuffers::new(envs, state, depth);
            let mut actions = vec![0.0f32; n * ACTION_LEN];
            for _ in 0..steps {
                actions.iter_mut().for_each(|a| *a = rng.random_range(-1.0..=1.0));
                envs.step(&actions, out.step_buffers())?;
            }
            Ok::<(), sim::BufferError>(())
        })
        .map_err(refused)
    }
}

impl VecCore {
    fn started(&self) -> PyResult<&VecEnv> {
        self.envs.as_ref().ok_or_else(|| PyRuntimeError::new_err("observe before reset: call reset() first"))
    }
}

/// The simulator, for the `quadtrack` package.
#[pymodule]
fn _quadtrack(module: &Bound<'_, PyModule>) -> PyResult<()> {
    module.add_class::<VecCore>()?;
    module.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
