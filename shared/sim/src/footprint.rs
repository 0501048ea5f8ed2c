//! What a batch of environments allocates, counted before it is, so that a size the machine
//! cannot hold is refused with an error instead of ending the process on allocation.
//!
//! The counts are upper bounds built from the types' own sizes; the caller, which may read the
//! machine's memory, compares them with what is available ([`check_fits`]).

use crate::config::{ConfigError, SimConfig};
use crate::env::Env;
use crate::obs::{PROPRIO_LEN, TEACHER_LEN};
use crate::obstacles::Sphere;
use crate::reward::RewardTerms;
use crate::target::Blocker;
use std::mem::size_of;

/// Which observations a batch's buffers hold (each once for the current step and once for the
/// final observations of episodes that end).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Observed {
    /// The teacher's state vector.
    pub state: bool,
    /// The student's depth image and proprioception.
    pub depth: bool,
}

/// Bytes that a batch of `num_envs` environments of `config`'s task allocates, its step buffers
/// included: the model's tables once, then per environment its state, its obstacles and the
/// observations of `observed`. Saturates at `u64::MAX` rather than overflowing.
pub fn batch_bytes(config: &SimConfig, num_envs: u64, observed: Observed) -> u64 {
    let pixels = u128::from(config.camera.width_px) * u128::from(config.camera.height_px);
    // The camera's ray table (f32) and the depth noise's tables of an image and its offsets
    // (f64 while drawn, then two of f32).
    let model = pixels * 24 + crate::depth_noise::OFFSETS as u128 * 16;
    let obstacles = u128::from(config.randomize.obstacle_count.map_or(config.obstacles.count, |r| r[1]));
    let per_obstacle = (size_of::<Sphere>() + size_of::<Blocker>()) as u128;
    let floats = |wanted: bool, len: u128| if wanted { len } else { 0 };
    let observation =
        floats(observed.state, TEACHER_LEN as u128) + floats(observed.depth, PROPRIO_LEN as u128 + pixels);
    // An episode drawn from the `randomize` ranges keeps its task beside the environment; its
    // size is bounded by the config's own.
    let drawn = size_of::<SimConfig>() as u128;
    let outputs = (size_of::<f32>() + size_of::<RewardTerms>() + 2) as u128;
    let per_env = size_of::<Env>() as u128 + drawn + obstacles * per_obstacle + 2 * 4 * observation + outputs;
    u64::try_from(model + u128::from(num_envs) * per_env).unwrap_or(u64::MAX)
}

/// The size `value` of `field` as accepted: `needed` bytes fit in the `available` ones; otherwise
/// an error that names the field, the bytes needed and the memory available.
pub fn check_fits<T: std::fmt::Display>(
    field: &'static str,
    value: T,
    needed: u64,
    available: u64,
) -> Result<T, ConfigError> {
    if needed <= available {
        Ok(value)
    } else {
        Err(ConfigError::Memory { field, value: value.to_string(), needed, available })
    }
}

/// `bytes` for a person: B, kB, MB, GB or TB (powers of 1000), three significant digits.
pub fn bytes_words(bytes: u64) -> String {
    let units = ["B", "kB", "MB", "GB", "TB", "PB", "EB"];
    let mut value = bytes as f64;
    let mut unit = 0;
    while value >= 1000.0 && unit + 1 < units.len() {
        value /= 1000.0;
        unit += 1;
    }
    if unit == 0 { format!("{bytes} B") } else { format!("{value:.1} {}", units[unit]) }
}
