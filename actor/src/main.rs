//! The actor process: runs simulated tracking episodes and publishes rollouts over iceoryx2.
//!
//! Not built yet: the multi-process runtime is issue 4. Until then this binary says so and fails,
//! rather than pretending to run.

use std::process::ExitCode;

fn main() -> ExitCode {
    eprintln!("quadtrack-actor: the multi-process runtime is not implemented yet (issue 4)");
    ExitCode::from(2)
}
