//! Benchmarks: each prints the machine, its baseline and ratios, and can write JSON.

/// The simulator benchmark.
pub mod sim;
