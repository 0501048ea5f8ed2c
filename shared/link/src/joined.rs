//! A learner's two links taken as one: local actors over shared memory and remote ones over the
//! network feed the same learner, which sees one [`LearnerLink`].

use std::time::{Duration, Instant};

use crate::wire::{ChunksTaken, LearnerMetrics, RolloutHeader, WeightsHeader};
use crate::{ChunkRef, LearnerLink, TransportError, Wake};

/// How long the learner waits on the local link before it looks at the remote one again: the
/// most a remote chunk waits for the learner to notice it while the local link is quiet.
const SLICE: Duration = Duration::from_millis(2);

/// The learner's local and remote links as one: chunks from either, weights and the table of
/// chunks taken to both.
pub struct JoinedLearnerLink<A, B> {
    local: A,
    remote: B,
    /// Which link is asked first for the next chunk (they take turns, so neither starves).
    remote_first: bool,
}

impl<A, B> JoinedLearnerLink<A, B> {
    /// Joins `local` and `remote`.
    pub fn new(local: A, remote: B) -> JoinedLearnerLink<A, B> {
        JoinedLearnerLink { local, remote, remote_first: false }
    }
}

/// A chunk from either link.
pub enum EitherChunk<A, B> {
    /// From the local link.
    Local(A),
    /// From the remote link.
    Remote(B),
}

impl<A: ChunkRef, B: ChunkRef> ChunkRef for EitherChunk<A, B> {
    fn header(&self) -> &RolloutHeader {
        match self {
            EitherChunk::Local(chunk) => chunk.header(),
            EitherChunk::Remote(chunk) => chunk.header(),
        }
    }
    fn payload(&self) -> &[f32] {
        match self {
            EitherChunk::Local(chunk) => chunk.payload(),
            EitherChunk::Remote(chunk) => chunk.payload(),
        }
    }
}

impl<A: LearnerLink, B: LearnerLink> LearnerLink for JoinedLearnerLink<A, B> {
    type Chunk = EitherChunk<A::Chunk, B::Chunk>;

    fn wait(&mut self, timeout: Duration) -> Result<Wake, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            match self.remote.wait(Duration::ZERO)? {
                Wake::Timeout => {}
                wake => return Ok(wake),
            }
            let left = deadline.saturating_duration_since(Instant::now());
            match self.local.wait(left.min(SLICE))? {
                Wake::Timeout if !left.is_zero() => {}
                wake => return Ok(wake),
            }
        }
    }

    fn receive_chunk(&mut self) -> Result<Option<Self::Chunk>, TransportError> {
        self.remote_first = !self.remote_first;
        let (first_remote, second_remote) = (self.remote_first, !self.remote_first);
        for remote in [first_remote, second_remote] {
            let chunk = if remote {
                self.remote.receive_chunk()?.map(EitherChunk::Remote)
            } else {
                self.local.receive_chunk()?.map(EitherChunk::Local)
            };
            if chunk.is_some() {
                return Ok(chunk);
            }
        }
        Ok(None)
    }

    fn publish_weights(&mut self, header: &WeightsHeader, bytes: &[u8]) -> Result<(), TransportError> {
        self.local.publish_weights(header, bytes)?;
        self.remote.publish_weights(header, bytes)
    }

    fn publish_chunks_taken(&mut self, taken: &ChunksTaken) -> Result<(), TransportError> {
        self.local.publish_chunks_taken(taken)?;
        self.remote.publish_chunks_taken(taken)
    }

    fn report(&mut self, metrics: &LearnerMetrics) -> Result<(), TransportError> {
        self.local.report(metrics)?;
        self.remote.report(metrics)
    }
}
