//! `quadtrack`: the command-line front of the system. A thin shell over the `orchestrator` library.

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = orchestrator::cli::Cli::parse();
    match orchestrator::cli::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("quadtrack: {err:#}");
            ExitCode::FAILURE
        }
    }
}
