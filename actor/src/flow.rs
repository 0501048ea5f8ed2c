//! Flow control of an actor process: how far it may run ahead of the learner.

use std::time::{Duration, Instant};

use link::ActorLink;
use link::wire::PolicyId;
use nets::TrainConfig;
use nets::policy::ActorCritic;

use crate::{Actor, ActorError};

/// How long an actor waits for the learner's first new version before it takes a peer for dead.
const FIRST_UPDATE_PATIENCE: Duration = Duration::from_secs(30);

/// The learner trains on about `share` chunks per actor per update (one, when the environments
/// are split evenly), so chunk k waits for version base + k / share - run_ahead, which bounds the
/// policy lag of what is sent. If the wait lasts much longer than the learner's usual update
/// cycle, the learner is short of data (a peer died): the actor takes a larger share, up to
/// enough chunks to fill a batch alone, and rebases. A policy of a new learner generation (the
/// learner was restarted from its checkpoint) starts the count afresh, at a share of one.
pub(crate) struct Flow {
    ahead: u64,
    max_share: u64,
    share: u64,
    /// The learner generation the count is of.
    generation: u32,
    base_version: u64,
    /// Chunks the actor had sent when the count was based.
    sent_at_base: u64,
    /// How long the last chunk took to collect.
    pub(crate) chunk_time: Duration,
    /// Mean time between new policy versions (exponential moving average).
    update_interval: Duration,
    last_version: Instant,
}

impl Flow {
    /// Flow control from the policy `first` on, when `sent` chunks were sent before.
    pub(crate) fn new(config: &TrainConfig, envs: usize, first: PolicyId, sent: u64) -> Flow {
        let mut flow = Flow {
            ahead: config.runtime.actor_run_ahead,
            max_share: config.ppo.num_envs.div_ceil(envs).max(1) as u64,
            share: 1,
            generation: 0,
            base_version: 0,
            sent_at_base: 0,
            chunk_time: Duration::ZERO,
            update_interval: Duration::ZERO,
            last_version: Instant::now(),
        };
        flow.start_count(first, sent);
        flow
    }

    /// Counts from the policy `first` on, at a share of one, as for a learner not yet seen.
    fn start_count(&mut self, first: PolicyId, sent: u64) {
        (self.share, self.generation, self.base_version, self.sent_at_base) =
            (1, first.generation, first.version, sent);
        (self.update_interval, self.last_version) = (Duration::ZERO, Instant::now());
    }

    pub(crate) fn version_arrived(&mut self) {
        let interval = self.last_version.elapsed();
        self.update_interval = if self.update_interval.is_zero() {
            interval
        } else {
            self.update_interval.mul_f64(0.8) + interval.mul_f64(0.2)
        };
        self.last_version = Instant::now();
    }

    /// Never less than two seconds: with many processes on few cores (or another job on the
    /// machine), scheduling alone delays a version by several update cycles now and then, and
    /// that is no dead peer. Until a first new version has arrived the learner's cycle is not
    /// known, and its first update is its slowest (a student's took longer than two seconds,
    /// which was read as a dead peer and doubled the actors' output for the rest of the run):
    /// then the actor waits [`FIRST_UPDATE_PATIENCE`]. A share once raised stays, so a false
    /// alarm costs stale chunks.
    fn patience(&self) -> Duration {
        if self.update_interval.is_zero() {
            return FIRST_UPDATE_PATIENCE;
        }
        (2 * self.chunk_time + 4 * self.update_interval).max(Duration::from_secs(2))
    }

    /// Waits until the actor's next chunk may be collected; false if the run ends first.
    pub(crate) fn wait_for_turn<P: ActorCritic, L: ActorLink>(
        &mut self,
        actor: &mut Actor<P>,
        link: &mut L,
    ) -> Result<bool, ActorError> {
        let sent = actor.summary().metrics.chunks_sent;
        if actor.policy().generation != self.generation {
            // A restarted learner: its versions start again from its checkpoint's.
            self.start_count(actor.policy(), sent);
        }
        let needed = (self.base_version + (sent - self.sent_at_base) / self.share).saturating_sub(self.ahead);
        let waiting = Instant::now();
        while actor.version() < needed && actor.policy().generation == self.generation {
            if waiting.elapsed() > self.patience() {
                self.share = (self.share + 1).min(self.max_share);
                (self.base_version, self.sent_at_base) = (actor.version() + self.ahead, sent);
                break;
            }
            if actor.take_up_weights(link)? {
                self.version_arrived();
            }
            if link.stop_requested() || actor.learner_finished() {
                return Ok(false);
            }
            std::thread::sleep(Duration::from_micros(200));
        }
        Ok(!link.stop_requested() && !actor.learner_finished())
    }
}
