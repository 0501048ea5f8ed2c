//! The policies: what defines one and how it acts, without any transport.
//!
//! The teacher's MLP and the student's CNN ([`model`]) in burn, the kernels their layers run on
//! ([`kernels`]), acting on the host ([`policy`]: batched decisions, the frozen teacher, Gaussian
//! sampling and log-densities), observation and reward normalisation ([`normalize`]), policies as
//! plain data ([`snapshot`]), the one [`Stage`] enum and the training config every process reads
//! ([`config`]).
//!
//! Architecture invariant: nothing here knows iceoryx2 or any other transport (the manifest has
//! none), and nothing here touches files except reading a config on request. Actors and the
//! learner both build on this crate, so acting never depends on training code.

pub mod config;
pub mod kernels;
pub mod model;
pub mod normalize;
pub mod policy;
pub mod snapshot;
mod stage;

pub use config::TrainConfig;
pub use model::{CnnActorCritic, MlpActorCritic};
pub use stage::{Stage, UnknownStage};
