//! The orchestrator: the `quadtrack` command. The command line ([`cli`]) dispatches to four
//! concerns, each a folder, every import pointing down this list:
//!
//! - [`measure`]: the benchmarks, the soak and the network namespaces they use;
//! - [`report`]: evaluation, export, pictures, plots, the list of runs, experiments;
//! - [`run`]: `quadtrack train`, the multi-process run and its supervisor, the process shells,
//!   the serial runner, remote hosts;
//! - [`watch`]: the terminal view, the throughput, TensorBoard, the dashboard, `/proc`;
//!
//! and below them the run's files ([`files`], [`tables`]), the machine ([`machine`]) and the
//! figures' font ([`fonts`]). A library so the integration tests can call the serial runner; the
//! binary is a thin `main` over [`main_entry`].

/// Every line the orchestrator prints goes through [`link::log_line`], so that a terminal view
/// can print it above its progress bar. (Defined before the modules, so that every module sees it.)
macro_rules! say {
    ($($arg:tt)*) => { link::log_line(format_args!($($arg)*)) };
}

pub mod cli;
pub mod files;
pub mod fonts;
pub mod machine;
pub mod measure;
pub mod report;
pub mod run;
pub mod tables;
pub mod watch;

/// The `quadtrack` command: parses the command line, runs it, and maps the outcome to an exit
/// code with a one-line message.
pub fn main_entry() -> std::process::ExitCode {
    use clap::Parser;
    let cli = cli::Cli::parse();
    match cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            link::log_line(format_args!("quadtrack: {err:#}"));
            std::process::ExitCode::FAILURE
        }
    }
}
