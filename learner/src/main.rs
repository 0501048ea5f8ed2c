//! The learner process of the multi-process runtime: trains on the actors' rollouts and
//! broadcasts weights. A thin shell over `learner::runtime`; `quadtrack train` starts it as
//! `quadtrack learner`.

/// burn's flex backend allocates a fresh buffer for every tensor operation; glibc's allocator
/// hands large freed buffers back to the kernel at once, so each training step page-faulted its
/// memory anew (a quarter of a teacher update). mimalloc keeps them for reuse.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::process::ExitCode;

use clap::Parser;

#[derive(Parser)]
#[command(name = "quadtrack-learner", about = "The quadtrack learner process: PPO on the actors' rollouts")]
struct Cli {
    #[command(flatten)]
    args: learner::runtime::LearnerArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match learner::runtime::run_process(&cli.args) {
        Ok(summary) => {
            eprintln!("learner: {} updates, {} steps", summary.metrics.updates, summary.metrics.global_step);
            ExitCode::SUCCESS
        }
        Err(err) => {
            eprintln!("learner: {err}");
            ExitCode::FAILURE
        }
    }
}
