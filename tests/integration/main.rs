//! quadtrack's integration tests: one binary, one module per area, behaviour over internals.

mod config;
mod depth;
mod determinism;
mod geometry;
mod kernels;
mod learning;
mod physics;
mod reward;
mod runtime;
mod vecenv;

use sim::{SimConfig, SimModel};

/// The default model: the spec's reference values.
fn default_model() -> SimModel {
    SimModel::new(SimConfig::default()).expect("the default config is valid")
}
