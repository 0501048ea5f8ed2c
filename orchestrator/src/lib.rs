//! The orchestrator: the `quadtrack` command's subcommands, as a library so tests can call them.

#![deny(missing_docs)]

pub mod bench;
pub mod cli;
pub mod machine;
pub mod plot;
pub mod train;
