//! The orchestrator: the `quadtrack` command's subcommands, as a library so tests can call them.

#![deny(missing_docs)]

pub mod bench;
pub mod cli;
pub mod launch;
pub mod machine;
pub mod plot;
pub mod train;

/// The `quadtrack` command: parses the command line, runs it, and maps the outcome to an exit
/// code with a one-line message.
pub fn main_entry() -> std::process::ExitCode {
    use clap::Parser;
    let cli = cli::Cli::parse();
    match cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            learner::progress::log_line(format_args!("quadtrack: {err:#}"));
            std::process::ExitCode::FAILURE
        }
    }
}
