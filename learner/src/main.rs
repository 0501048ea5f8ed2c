//! The learner process. Today it trains the teacher in one process (the reference trainer);
//! the iceoryx2 runtime of issue 4 will feed it rollouts from actor processes.

use std::process::ExitCode;

fn main() -> ExitCode {
    eprintln!("quadtrack-learner: the multi-process learner is not implemented yet (issue 4); use `quadtrack train`");
    ExitCode::from(2)
}
