//! Benchmarks: each prints the machine, its baseline and ratios, and can write JSON.

/// The learner benchmark.
pub mod learner;
/// The simulator benchmark.
pub mod sim;
