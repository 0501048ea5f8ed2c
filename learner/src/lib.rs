//! The learner: PPO for the teacher (and, to come, the paper's variant PPO for the student), the
//! single-process reference trainer, and checkpoints.

#![deny(missing_docs)]

pub mod checkpoint;
pub mod config;
pub mod gae;
pub mod loss;
pub mod normalize;
pub mod policy;
pub mod train;
