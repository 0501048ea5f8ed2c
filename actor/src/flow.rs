//! Flow control of an actor process: when it may start its next chunk.

use std::time::Duration;

use link::ActorLink;
use link::wire::{ChunksTaken, PolicyId};
use nets::TrainConfig;
use nets::policy::ActorCritic;

use crate::{Actor, ActorError};

/// An actor starts a chunk only when the learner has taken all but `runtime.actor_run_ahead - 1`
/// of the chunks it sent (with 0, all of them, and a new policy must have arrived since its last
/// chunk began), where taken means put into a batch or dropped, as the learner's newest table of
/// chunks taken says. So the learner never holds more than that of an actor's chunks: what an
/// actor sends is trained on within about an update, however slow the learner (nothing goes
/// stale), and when peers die or pause the actors that remain fill the batches, since the
/// learner takes their chunks as fast as they come. The count is of one learner generation: what
/// was sent to an earlier one (before a restart) was lost with it; so is what a network link
/// had in flight when it broke, which the link tells ([`ActorLink::lost_in_flight`]) and the
/// learner counts as missing.
pub(crate) struct Flow {
    ahead: u64,
    /// The learner generation the count is of, and the chunks sent before the actor saw it.
    generation: u32,
    sent_before: u64,
    /// The newest table of chunks taken, and how many of this process's chunks it says the
    /// learner has taken.
    table: Option<ChunksTaken>,
    taken: u64,
    /// The policy version the last chunk started with.
    last_chunk_version: Option<u64>,
}

impl Flow {
    /// Flow control from the policy `first` on.
    pub(crate) fn new(config: &TrainConfig, first: PolicyId) -> Flow {
        Flow {
            ahead: config.runtime.actor_run_ahead,
            generation: first.generation,
            sent_before: 0,
            table: None,
            taken: 0,
            last_chunk_version: None,
        }
    }

    /// Chunks sent in this learner generation that the learner has not yet taken.
    fn outstanding(&mut self, actor_id: u32, sent: u64) -> u64 {
        if let Some(taken) = self.table.and_then(|t| t.of(actor_id, std::process::id(), self.generation)) {
            self.taken = self.taken.max(taken);
        }
        sent.saturating_sub(self.sent_before.max(self.taken))
    }

    /// Waits until the actor's next chunk may be collected, taking up new weights and reporting
    /// meanwhile; false if the run ends first.
    pub(crate) fn wait_for_turn<P: ActorCritic, L: ActorLink>(
        &mut self,
        actor: &mut Actor<P>,
        link: &mut L,
    ) -> Result<bool, ActorError> {
        let started = std::time::Instant::now();
        let turn = self.turn(actor, link);
        actor.count_wait(started.elapsed());
        turn
    }

    fn turn<P: ActorCritic, L: ActorLink>(&mut self, actor: &mut Actor<P>, link: &mut L) -> Result<bool, ActorError> {
        loop {
            if link.stop_requested() || actor.learner_finished() {
                return Ok(false);
            }
            let (policy, sent) = (actor.policy(), actor.summary().metrics.chunks_sent);
            if policy.generation != self.generation {
                // A restarted learner: nothing sent before it will be taken.
                (self.generation, self.sent_before, self.taken, self.last_chunk_version) =
                    (policy.generation, sent, 0, None);
            }
            if link.lost_in_flight() {
                self.sent_before = sent;
            }
            if let Some(table) = link.newest_chunks_taken()? {
                self.table = Some(table);
            }
            let outstanding = self.outstanding(actor.id(), sent);
            let may_start = match self.ahead {
                0 => outstanding == 0 && self.last_chunk_version.is_none_or(|v| policy.version > v),
                ahead => outstanding < ahead,
            };
            if may_start {
                self.last_chunk_version = Some(policy.version);
                return Ok(true);
            }
            actor.take_up_weights(link)?;
            actor.report_if_due(link)?;
            std::thread::sleep(Duration::from_micros(200));
        }
    }
}
