//! The `quadtrack` command, built inside the test crate so its integration tests can start it
//! (cargo gives a crate's tests the paths of that crate's own binaries only).

/// burn's flex backend allocates a fresh buffer for every tensor operation; glibc's allocator
/// hands large freed buffers back to the kernel at once, so each training step page-faulted its
/// memory anew (a quarter of a teacher update). mimalloc keeps them for reuse.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    orchestrator::main_entry()
}
