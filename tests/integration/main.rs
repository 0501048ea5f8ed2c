//! quadtrack's integration tests across crates: one binary, one module per area, behaviour over
//! internals. The simulator's own tests live in its crate (`shared/sim/src/tests`).

mod bad_input;
mod episodes;
mod kernels;
mod learning;
mod link;
mod runtime;
mod tensorboard;
