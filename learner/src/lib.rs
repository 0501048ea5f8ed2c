//! The learner: PPO for the teacher, the paper's variant PPO for the student (and standard PPO
//! as its baseline), the single-process reference trainers, the multi-process learner
//! ([`runtime`]), and checkpoints.

#![deny(missing_docs)]

pub mod checkpoint;
pub mod config;
pub mod eval;
pub mod export;
pub mod gae;
pub mod loss;
pub mod normalize;
pub mod policy;
pub mod progress;
pub mod runtime;
pub mod student;
pub mod train;
pub mod weights;
