//! Watching a run: the terminal view ([`console`], [`progress`]), the throughput measurement
//! ([`throughput`]), TensorBoard's event files ([`tensorboard`]), the web [`dashboard`] and the
//! kernel's view of the processes ([`procfs`]).

pub mod console;
pub mod dashboard;
pub mod procfs;
pub mod progress;
pub mod tensorboard;
pub mod throughput;
