//! The tracking simulator: a native replacement for the paper's Flightmare setup.
//!
//! A quadrotor with Flightmare's body-rate controller ([`quadrotor`]), a 2D target vehicle
//! ([`target`]), random spherical obstacles ([`obstacles`]), a depth camera ([`camera`], checked
//! against [`render_reference`]), the paper's reward ([`reward`]) and the policies' observations
//! ([`obs`]). [`Env`] runs one episode, [`VecEnv`] a batch.
//!
//! Architecture invariant: the simulator is a deterministic function of the config, the seed and
//! the actions. It depends on no network library and no transport (this crate's manifest has
//! neither), does no IO besides reading a config file on request ([`config::TomlConfig::read`]),
//! reads no clock and spawns no thread; parallelism is the caller's rayon pool.

pub mod camera;
pub mod config;
pub mod depth_noise;
pub mod env;
pub mod footprint;
pub mod math;
pub mod obs;
pub mod obstacles;
pub mod quadrotor;
pub mod render_reference;
pub mod reward;
pub mod target;
pub mod vecenv;

#[cfg(test)]
mod tests;

pub use camera::{Camera, CameraPose};
pub use config::{ConfigError, ConfigFileError, Scenario, SimConfig, TomlConfig};
pub use depth_noise::DepthNoise;
pub use env::{Env, SimModel, StepOutcome};
pub use quadrotor::{ACTION_LEN, Action};
pub use reward::{Ending, RewardTerms};
pub use vecenv::{BufferError, ObsBuffers, OwnedBuffers, StepBuffers, VecEnv};
