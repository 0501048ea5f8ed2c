//! The actor process: runs simulated tracking episodes and publishes rollouts over iceoryx2.
//! A thin shell over the `actor` library; `quadtrack train` starts it as `quadtrack actor`.

/// burn's flex backend allocates a fresh buffer for every tensor operation; glibc's allocator
/// hands large freed buffers back to the kernel at once, so each training step page-faulted its
/// memory anew (a quarter of a teacher update). mimalloc keeps them for reuse.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::process::ExitCode;

use clap::Parser;

#[derive(Parser)]
#[command(name = "actor", about = "A quadtrack actor process: simulates episodes and publishes rollouts")]
struct Cli {
    #[command(flatten)]
    args: actor::ActorArgs,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match actor::run_process(&cli.args) {
        Ok(summary) => {
            eprintln!(
                "actor {}: {} steps in {} chunks",
                cli.args.id, summary.metrics.env_steps, summary.metrics.chunks_sent
            );
            ExitCode::SUCCESS
        }
        Err(err) => {
            eprintln!("actor {}: {err}", cli.args.id);
            ExitCode::FAILURE
        }
    }
}
