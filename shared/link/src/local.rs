//! The in-process link: actors and a learner in one process, joined by queues in ordinary memory.
//!
//! The serial runner (`quadtrack train --in-process`) and tests use it: the same actor and
//! learner code as the multi-process run, with chunks in `Vec`s instead of shared memory. Every
//! end holds the same [`LocalLink`]; the queues are behind a mutex, so the ends may also live on
//! different threads. Chunks are not bounded: a single-threaded caller alternates the actor and
//! the learner itself.

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use crate::wire::{ActorMetrics, ChunksTaken, LearnerMetrics, RolloutHeader, WeightsHeader, decode_weights};
use crate::{ActorLink, ChunkMut, ChunkRef, LearnerLink, ReceivedWeights, TransportError, Wake};

/// A chunk in ordinary memory: written by a [`LocalActorLink`], read by a [`LocalLearnerLink`].
#[derive(Debug, Clone, Default)]
pub struct LocalChunk {
    header: RolloutHeader,
    payload: Vec<f32>,
}

impl LocalChunk {
    /// A chunk with this header and payload, as an actor would have written it.
    pub fn new(header: RolloutHeader, payload: Vec<f32>) -> LocalChunk {
        LocalChunk { header, payload }
    }
}

impl ChunkMut for LocalChunk {
    fn header_mut(&mut self) -> &mut RolloutHeader {
        &mut self.header
    }
    fn payload_mut(&mut self) -> &mut [f32] {
        &mut self.payload
    }
}

impl ChunkRef for LocalChunk {
    fn header(&self) -> &RolloutHeader {
        &self.header
    }
    fn payload(&self) -> &[f32] {
        &self.payload
    }
}

#[derive(Default)]
struct Queues {
    chunks: VecDeque<LocalChunk>,
    /// The newest weights and how many were published so far (each actor end remembers how many
    /// it has seen, so every actor takes up each newest version once).
    weights: Option<(WeightsHeader, Vec<u8>)>,
    weights_published: u64,
    /// The newest table of chunks taken and how many were published (counted as the weights).
    chunks_taken: Option<ChunksTaken>,
    chunks_taken_published: u64,
}

/// The shared state of one in-process run; hands out its ends.
#[derive(Clone, Default)]
pub struct LocalLink {
    queues: Arc<(Mutex<Queues>, Condvar)>,
}

impl LocalLink {
    /// A new, empty link.
    pub fn new() -> LocalLink {
        LocalLink::default()
    }

    /// An actor's end.
    pub fn actor(&self) -> LocalActorLink {
        LocalActorLink { link: self.clone(), weights_seen: 0, chunks_taken_seen: 0 }
    }

    /// The learner's end.
    pub fn learner(&self) -> LocalLearnerLink {
        LocalLearnerLink { link: self.clone() }
    }

    /// Queues a chunk for the learner, as an actor's send does; also how tests hand the learner
    /// chunks that no actor would write.
    pub fn push_chunk(&self, chunk: LocalChunk) {
        self.lock().chunks.push_back(chunk);
        self.queues.1.notify_all();
    }

    fn lock(&self) -> MutexGuard<'_, Queues> {
        // A panic while holding the lock leaves plain data behind, still usable.
        self.queues.0.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}

/// An actor's end of a [`LocalLink`].
pub struct LocalActorLink {
    link: LocalLink,
    weights_seen: u64,
    chunks_taken_seen: u64,
}

impl ActorLink for LocalActorLink {
    type Chunk = LocalChunk;

    fn loan_chunk(&mut self, len: usize) -> Result<LocalChunk, TransportError> {
        Ok(LocalChunk { header: RolloutHeader::default(), payload: vec![0.0; len] })
    }

    fn send_chunk(&mut self, chunk: LocalChunk) -> Result<(), TransportError> {
        self.link.push_chunk(chunk);
        Ok(())
    }

    fn newest_weights(&mut self) -> Result<Option<ReceivedWeights>, TransportError> {
        let queues = self.link.lock();
        if queues.weights_published == self.weights_seen {
            return Ok(None);
        }
        self.weights_seen = queues.weights_published;
        Ok(queues
            .weights
            .as_ref()
            .map(|(header, bytes)| ReceivedWeights { header: *header, snapshot: decode_weights(header, bytes) }))
    }

    fn newest_chunks_taken(&mut self) -> Result<Option<ChunksTaken>, TransportError> {
        let queues = self.link.lock();
        if queues.chunks_taken_published == self.chunks_taken_seen {
            return Ok(None);
        }
        self.chunks_taken_seen = queues.chunks_taken_published;
        Ok(queues.chunks_taken)
    }

    // Nobody watches an in-process run: its caller has each component's counters directly.
    fn report(&mut self, _metrics: &ActorMetrics) -> Result<(), TransportError> {
        Ok(())
    }

    // Chunks are moved in memory: none is ever lost.
    fn lost_in_flight(&mut self) -> bool {
        false
    }

    // An in-process run has no other process to ask it to stop: its caller stops calling.
    fn stop_requested(&self) -> bool {
        false
    }
}

/// The learner's end of a [`LocalLink`].
pub struct LocalLearnerLink {
    link: LocalLink,
}

impl LearnerLink for LocalLearnerLink {
    type Chunk = LocalChunk;

    fn wait(&mut self, timeout: Duration) -> Result<Wake, TransportError> {
        let deadline = Instant::now() + timeout;
        let (_, ready) = &*self.link.queues;
        let mut queues = self.link.lock();
        loop {
            if !queues.chunks.is_empty() {
                return Ok(Wake::Ready);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(Wake::Timeout);
            }
            queues = ready.wait_timeout(queues, left).unwrap_or_else(|poisoned| poisoned.into_inner()).0;
        }
    }

    fn receive_chunk(&mut self) -> Result<Option<LocalChunk>, TransportError> {
        Ok(self.link.lock().chunks.pop_front())
    }

    fn publish_weights(&mut self, header: &WeightsHeader, bytes: &[u8]) -> Result<(), TransportError> {
        let mut queues = self.link.lock();
        queues.weights = Some((*header, bytes.to_vec()));
        queues.weights_published += 1;
        Ok(())
    }

    fn publish_chunks_taken(&mut self, taken: &ChunksTaken) -> Result<(), TransportError> {
        let mut queues = self.link.lock();
        queues.chunks_taken = Some(*taken);
        queues.chunks_taken_published += 1;
        Ok(())
    }

    fn report(&mut self, _metrics: &LearnerMetrics) -> Result<(), TransportError> {
        Ok(())
    }
}
