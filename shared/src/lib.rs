//! The library every quadtrack process links: the tracking simulator and its observation layouts.
//!
//! The simulator is a native replacement for the paper's Flightmare setup: a quadrotor with
//! Flightmare's body-rate controller ([`quadrotor`]), a 2D target vehicle ([`target`]), random
//! spherical obstacles ([`obstacles`]), a depth camera ([`camera`], checked against
//! [`render_reference`]), the paper's reward ([`reward`]) and the policies' observations
//! ([`obs`]). [`Env`] runs one episode, [`VecEnv`] a batch. The simulator is a deterministic function of the config, the
//! seed and the actions: no clocks, no IO, no IPC. The runtime's wire types ([`wire`]) and its
//! transport ([`transport`]) live here too, apart from the simulator, so every process shares them.

#![deny(missing_docs)]

pub mod camera;
pub mod config;
pub mod env;
pub mod kernels;
pub mod math;
pub mod nets;
pub mod obs;
pub mod obstacles;
pub mod quadrotor;
pub mod render_reference;
pub mod reward;
pub mod target;
pub mod transport;
pub mod vecenv;
pub mod wire;

pub use camera::{Camera, CameraPose};
pub use config::{ConfigError, SimConfig};
pub use env::{Env, SimModel, StepOutcome};
pub use reward::RewardTerms;
pub use vecenv::{BufferError, ObsBuffers, OwnedBuffers, StepBuffers, VecEnv};
