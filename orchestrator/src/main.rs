//! `quadtrack`: the command-line front of the system. A thin shell over the `orchestrator` library.

/// burn's flex backend allocates a fresh buffer for every tensor operation; glibc's allocator
/// hands large freed buffers back to the kernel at once, so each training step page-faulted its
/// memory anew (a quarter of a teacher update). mimalloc keeps them for reuse.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    link::net::zenoh_log_from_env();
    orchestrator::main_entry()
}
