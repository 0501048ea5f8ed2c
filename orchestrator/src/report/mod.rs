//! Reports on policies and runs: evaluation ([`eval`]) and export ([`export`]) of a checkpoint,
//! pictures of test episodes ([`render`]), learning curves ([`plot`]), the list of runs
//! ([`runs`]) and experiments over seeds ([`experiment`]).

pub mod eval;
pub mod experiment;
pub mod export;
pub mod plot;
pub mod render;
pub mod runs;
