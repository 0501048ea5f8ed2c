//! Starting child processes and signalling them: every child's output is forwarded line by line,
//! prefixed with its label, and its last lines are kept for the report on a hung process.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};

use anyhow::Context;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;

/// The last [`TAIL_LINES`] lines a child printed.
pub(crate) type Tail = Arc<Mutex<VecDeque<String>>>;
const TAIL_LINES: usize = 5;

/// Forwards `stream`'s lines, each prefixed with `label`, and keeps the last in `tail`.
fn forward(label: String, stream: impl std::io::Read + Send + 'static, tail: Tail) {
    std::thread::spawn(move || {
        for line in BufReader::new(stream).lines().map_while(Result::ok) {
            say!("[{label}] {line}");
            let mut tail = tail.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
            if tail.len() == TAIL_LINES {
                tail.pop_front();
            }
            tail.push_back(line);
        }
    });
}

/// Starts `exe` with `args`, its output forwarded under `label`.
pub(crate) fn spawn(exe: &Path, args: &[String], label: &str) -> anyhow::Result<(Child, Tail)> {
    let mut command = Command::new(exe);
    command.args(args).stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
    spawn_forwarded(command, label)
}

/// Starts `command` (its output piped) and forwards its lines, each prefixed with `label`.
pub(crate) fn spawn_forwarded(mut command: Command, label: &str) -> anyhow::Result<(Child, Tail)> {
    let mut child = command
        .spawn()
        .with_context(|| format!("cannot start {label} ({})", command.get_program().to_string_lossy()))?;
    let tail = Tail::default();
    forward(label.into(), child.stdout.take().expect("piped"), tail.clone());
    forward(label.into(), child.stderr.take().expect("piped"), tail.clone());
    Ok((child, tail))
}

/// Sends `signal` to `child`.
pub(crate) fn signal(child: &Child, signal: Signal) {
    // The child may have exited already; then there is nothing to signal.
    let _ = kill(Pid::from_raw(child.id() as i32), signal);
}
