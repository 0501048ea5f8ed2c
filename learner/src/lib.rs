//! The learner: PPO for the teacher, the paper's variant PPO for the student (and standard PPO
//! as its baseline), over chunks from any [`link::LearnerLink`]; and checkpoints and the
//! safetensors export of what it trains.
//!
//! [`learner`] is the component (check, batch, update, publish), [`update`] one PPO update for
//! either network, [`loss`] the objective, [`gae`] the advantages. The process shell that reads
//! files and command lines is the orchestrator's.

pub mod checkpoint;
pub mod export;
pub mod gae;
pub mod learner;
pub mod loss;
pub mod update;

pub use learner::{ActorChunks, Learner, LearnerError, LearnerSummary, Mode, learn};
pub use update::{Learnable, RunState, UpdateLog};
