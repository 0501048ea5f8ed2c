//! The simulator's tests: behaviour through the public API, one module per area. They live in
//! this crate so that they build and run without burn or iceoryx2 (`cargo test -p sim`).

mod config;
mod depth;
mod determinism;
mod flightmare;
mod footprint;
mod geometry;
mod physics;
mod reward;
mod vecenv;

use crate::{SimConfig, SimModel};

/// The default model: the spec's reference values.
fn default_model() -> SimModel {
    SimModel::new(SimConfig::default()).expect("the default config is valid")
}
