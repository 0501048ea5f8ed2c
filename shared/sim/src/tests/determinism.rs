//! Bit-identical trajectories for the same seed and actions, whatever the number of threads.

use super::vecenv::{Batch, run_random};

fn run_with_threads(threads: usize) -> Batch {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| run_random(12, 300, 5, true))
}

#[test]
fn same_seed_same_trajectory_for_one_two_and_four_threads() {
    let one = run_with_threads(1);
    assert!(one.episodes_ended > 0, "the run should cross episode boundaries");
    for threads in [2, 4] {
        let other = run_with_threads(threads);
        assert!(one.bitwise_eq(&other), "{threads} threads diverged from 1 thread");
    }
    assert!(one.bitwise_eq(&run_with_threads(1)), "a rerun diverged");
}
