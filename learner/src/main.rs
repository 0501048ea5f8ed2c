//! The learner process: PPO and the paper's variant PPO over the actors' rollouts.
//!
//! Not built yet: learning is issue 3 and the multi-process runtime issue 4. Until then this
//! binary says so and fails, rather than pretending to run.

use std::process::ExitCode;

fn main() -> ExitCode {
    eprintln!("quadtrack-learner: learning is not implemented yet (issues 3 and 4)");
    ExitCode::from(2)
}
