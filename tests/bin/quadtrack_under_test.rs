//! The `quadtrack` command, built inside the test crate so its integration tests can start it
//! (cargo gives a crate's tests the paths of that crate's own binaries only).

fn main() -> std::process::ExitCode {
    orchestrator::main_entry()
}
