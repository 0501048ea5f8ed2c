//! The run's iceoryx2 services: their names, their settings in one table, and one builder per
//! service, used by every process, because iceoryx2 treats a builder's settings as requirements
//! when a second process opens the service.

use iceoryx2::node::Node;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

use crate::wire::{
    ActorMetrics, ChunksTaken, Heartbeat, LearnerMetrics, MAX_ACTORS, ROLLOUT_BUFFER, RolloutHeader, WeightsHeader,
};

/// Every process of a run, and a spare for benchmarks and the orchestrator's probes.
const MAX_NODES: usize = MAX_ACTORS + 4;

/// The rollout chunks, actors to learner.
pub const ROLLOUTS: &str = "quadtrack/rollouts";
/// Rung by an actor after it publishes a chunk, so the learner can sleep on a WaitSet.
pub const ROLLOUTS_READY: &str = "quadtrack/rollouts-ready";
/// The policy weights, learner to actors.
pub const WEIGHTS: &str = "quadtrack/weights";
/// What the learner has taken of each actor's chunks, learner to actors.
pub const CHUNKS_TAKEN: &str = "quadtrack/chunks-taken";
/// Heartbeats of every process.
pub const HEARTBEAT: &str = "quadtrack/heartbeat";
/// Actors' counters.
pub const ACTOR_METRICS: &str = "quadtrack/metrics/actor";
/// The learner's counters.
pub const LEARNER_METRICS: &str = "quadtrack/metrics/learner";

/// What a publish-subscribe service does when a subscriber's queue is full.
#[derive(Clone, Copy, PartialEq, Eq)]
enum WhenFull {
    /// The publisher is held back: nothing is lost (rollouts).
    Block,
    /// The oldest sample is dropped: only the newest matters.
    DropOldest,
}

/// The settings of one publish-subscribe service.
struct Qos {
    publishers: usize,
    subscribers: usize,
    /// Samples queued per subscriber (and, for the byte services, the most it may borrow).
    buffer: usize,
    /// Samples a subscriber that joins late is given.
    history: usize,
    when_full: WhenFull,
}

const fn qos(publishers: usize, subscribers: usize, buffer: usize, history: usize, when_full: WhenFull) -> Qos {
    Qos { publishers, subscribers, buffer, history, when_full }
}

use WhenFull::{Block, DropOldest};

// The services' settings, one row each. Rollouts: every actor publishes, the learner (and a spare)
// subscribes, `ROLLOUT_BUFFER` chunks queued per actor, no history (a chunk is consumed once),
// nothing dropped. Weights and chunks taken: one learner (and a successor) publishes, everyone
// subscribes, history 1 so a late joiner gets the newest, one slot that only ever holds the
// newest. Heartbeats and counters: dropped rather than waited for; the learner's with history 1 so
// the orchestrator sees the latest on joining.
//
// The table, a row per service:     publishers  subscribers  buffer          history  when full
#[rustfmt::skip] const ROLLOUTS_QOS: Qos =        qos(MAX_ACTORS, 2,           ROLLOUT_BUFFER, 0,       Block);
#[rustfmt::skip] const WEIGHTS_QOS: Qos =         qos(2,          MAX_NODES,   1,              1,       DropOldest);
#[rustfmt::skip] const CHUNKS_TAKEN_QOS: Qos =    qos(2,          MAX_NODES,   1,              1,       DropOldest);
#[rustfmt::skip] const HEARTBEAT_QOS: Qos =       qos(MAX_NODES,  4,           16,             0,       DropOldest);
#[rustfmt::skip] const ACTOR_METRICS_QOS: Qos =   qos(MAX_ACTORS, 4,           16,             0,       DropOldest);
#[rustfmt::skip] const LEARNER_METRICS_QOS: Qos = qos(2,          4,           16,             1,       DropOldest);
/// The event rollouts-ready: every actor notifies, the learner (and a spare) listens.
const ROLLOUTS_READY_NOTIFIERS: usize = MAX_ACTORS;
const ROLLOUTS_READY_LISTENERS: usize = 2;

/// A failure to create or open a service, with the service's name.
#[derive(Debug, thiserror::Error)]
#[error("service {service}: {reason}")]
pub struct ServiceError {
    /// The service.
    pub service: &'static str,
    /// What iceoryx2 said.
    pub reason: String,
}

fn name(service: &'static str) -> Result<ServiceName, ServiceError> {
    service.try_into().map_err(|e| ServiceError { service, reason: format!("{e:?}") })
}

fn failed(service: &'static str) -> impl Fn(&dyn std::fmt::Debug) -> ServiceError {
    move |e| ServiceError { service, reason: format!("{e:?}") }
}

/// The rollout service ([`ROLLOUTS_QOS`]).
pub fn rollouts(
    node: &Node<ipc::Service>,
) -> Result<publish_subscribe::PortFactory<ipc::Service, [f32], RolloutHeader>, ServiceError> {
    let q = ROLLOUTS_QOS;
    node.service_builder(&name(ROLLOUTS)?)
        .publish_subscribe::<[f32]>()
        .user_header::<RolloutHeader>()
        .max_publishers(q.publishers)
        .max_subscribers(q.subscribers)
        .max_nodes(MAX_NODES)
        .subscriber_max_buffer_size(q.buffer)
        .subscriber_max_borrowed_samples(q.buffer)
        .history_size(q.history)
        .enable_safe_overflow(q.when_full == DropOldest)
        .open_or_create()
        .map_err(|e| failed(ROLLOUTS)(&e))
}

/// The event the learner waits on for new chunks.
pub fn rollouts_ready(node: &Node<ipc::Service>) -> Result<event::PortFactory<ipc::Service>, ServiceError> {
    node.service_builder(&name(ROLLOUTS_READY)?)
        .event()
        .max_notifiers(ROLLOUTS_READY_NOTIFIERS)
        .max_listeners(ROLLOUTS_READY_LISTENERS)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| failed(ROLLOUTS_READY)(&e))
}

/// The weights service ([`WEIGHTS_QOS`]).
pub fn weights(
    node: &Node<ipc::Service>,
) -> Result<publish_subscribe::PortFactory<ipc::Service, [u8], WeightsHeader>, ServiceError> {
    let q = WEIGHTS_QOS;
    node.service_builder(&name(WEIGHTS)?)
        .publish_subscribe::<[u8]>()
        .user_header::<WeightsHeader>()
        .max_publishers(q.publishers)
        .max_subscribers(q.subscribers)
        .max_nodes(MAX_NODES)
        .history_size(q.history)
        .subscriber_max_buffer_size(q.buffer)
        .subscriber_max_borrowed_samples(q.buffer)
        .enable_safe_overflow(q.when_full == DropOldest)
        .open_or_create()
        .map_err(|e| failed(WEIGHTS)(&e))
}

/// What the learner has taken ([`CHUNKS_TAKEN_QOS`]).
pub fn chunks_taken(
    node: &Node<ipc::Service>,
) -> Result<publish_subscribe::PortFactory<ipc::Service, ChunksTaken, ()>, ServiceError> {
    fixed_size(node, CHUNKS_TAKEN, CHUNKS_TAKEN_QOS)
}

/// Heartbeats: every process publishes, the orchestrator subscribes ([`HEARTBEAT_QOS`]).
pub fn heartbeat(
    node: &Node<ipc::Service>,
) -> Result<publish_subscribe::PortFactory<ipc::Service, Heartbeat, ()>, ServiceError> {
    fixed_size(node, HEARTBEAT, HEARTBEAT_QOS)
}

/// Actors' counters ([`ACTOR_METRICS_QOS`]).
pub fn actor_metrics(
    node: &Node<ipc::Service>,
) -> Result<publish_subscribe::PortFactory<ipc::Service, ActorMetrics, ()>, ServiceError> {
    fixed_size(node, ACTOR_METRICS, ACTOR_METRICS_QOS)
}

/// The learner's counters ([`LEARNER_METRICS_QOS`]).
pub fn learner_metrics(
    node: &Node<ipc::Service>,
) -> Result<publish_subscribe::PortFactory<ipc::Service, LearnerMetrics, ()>, ServiceError> {
    fixed_size(node, LEARNER_METRICS, LEARNER_METRICS_QOS)
}

/// A service of fixed-size messages `T` with the settings `q`.
fn fixed_size<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    service: &'static str,
    q: Qos,
) -> Result<publish_subscribe::PortFactory<ipc::Service, T, ()>, ServiceError> {
    node.service_builder(&name(service)?)
        .publish_subscribe::<T>()
        .max_publishers(q.publishers)
        .max_subscribers(q.subscribers)
        .max_nodes(MAX_NODES)
        .subscriber_max_buffer_size(q.buffer)
        .history_size(q.history)
        .enable_safe_overflow(q.when_full == DropOldest)
        .open_or_create()
        .map_err(|e| failed(service)(&e))
}
