//! The orchestrator: the `quadtrack` command. It owns the command line ([`cli`]) and every
//! process shell: `quadtrack train` ([`train`]: the multi-process run of [`launch`], or the
//! [`serial`] runner), the actor and learner processes it starts ([`process`]), evaluation,
//! actors on other hosts ([`remote`]: `quadtrack actors` and the learner machine's side), evaluation,
//! export, pictures of episodes ([`render`]), plots, experiments over seeds ([`experiment`]), the benchmarks ([`bench`]), the web
//! [`dashboard`] and the terminal view ([`console`]). A library so the integration tests can call
//! the serial runner; the binary is a thin `main` over [`main_entry`].

/// Every line the orchestrator prints goes through [`link::log_line`], so that a terminal view
/// can print it above its progress bar. (Defined before the modules, so that every module sees it.)
macro_rules! say {
    ($($arg:tt)*) => { link::log_line(format_args!($($arg)*)) };
}

pub mod bench;
pub mod cli;
pub mod console;
pub mod dashboard;
pub mod experiment;
pub mod files;
pub mod launch;
pub mod machine;
pub mod netns;
pub mod plot;
pub mod process;
pub mod procfs;
pub mod progress;
pub mod remote;
pub mod render;
pub mod runs;
pub mod serial;
pub mod soak;
pub mod tensorboard;
pub mod throughput;
pub mod train;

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
