//! `quadtrack`: the command-line front of the system. A thin shell over the `orchestrator` library.

fn main() -> std::process::ExitCode {
    orchestrator::main_entry()
}
