//! The learner's end of the zenoh transport, for actors on other machines.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::query::Queryable;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use crate::ipc::stop_requested;
use crate::wire::{ChunksTaken, LearnerMetrics, MAX_ACTORS, Role, RolloutHeader, WeightsHeader};

use super::framing::{decode_rollout, encode_message, encode_weights_message};
use super::router::{Part, Router, open};
use super::{NetReporter, bytes_of, keys, net};
use crate::{ChunkRef, LearnerLink, TransportError, Wake, log_line};

/// The learner's end of the zenoh transport, for the chunks of remote actors.
pub struct NetLearnerLink {
    rollouts: Subscriber<FifoChannelHandler<Sample>>,
    /// A chunk taken off the queue by [`LearnerLink::wait`], not yet received.
    pending: Option<Sample>,
    weights: Publisher<'static>,
    /// The newest weights message, which the queryable hands to actors that join later.
    newest_weights: Arc<Mutex<Option<Vec<u8>>>>,
    _weights_queryable: Queryable<()>,
    chunks_taken: Publisher<'static>,
    reporter: NetReporter,
    session: Session,
}

/// How many remote chunks may wait at the learner before zenoh stops reading (backpressure).
const QUEUED_CHUNKS: usize = 2 * MAX_ACTORS;

impl NetLearnerLink {
    /// Serves run `run` to the remote actors: connected to `router`, a router listening on this
    /// machine, and listening at its [`Router::learner_endpoint`].
    pub fn connect(router: &Router, run: &str) -> Result<NetLearnerLink, TransportError> {
        stop_requested();
        let session = open(&router.from_same_machine(), Part::Learner { listen: &router.learner_endpoint() })?;
        let rollouts = session
            .declare_subscriber(keys::all_rollouts(run))
            .with(FifoChannel::new(QUEUED_CHUNKS))
            .wait()
            .map_err(net("subscribing to rollouts"))?;
        let weights = session
            .declare_publisher(keys::weights(run))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(net("declaring the weights publisher"))?;
        let newest_weights: Arc<Mutex<Option<Vec<u8>>>> = Arc::default();
        let kept = newest_weights.clone();
        let weights_queryable = session
            .declare_queryable(keys::weights(run))
            .callback(move |query| {
                let newest = kept.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).clone();
                if let Some(message) = newest {
                    // An actor that asked and is gone needs no answer.
                    let _ = query.reply(query.key_expr().clone(), message).wait();
                }
            })
            .wait()
            .map_err(net("declaring the weights queryable"))?;
        let chunks_taken = session
            .declare_publisher(keys::chunks_taken(run))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(net("declaring the chunks-taken publisher"))?;
        let reporter = NetReporter::declare(&session, keys::learner_metrics(run), run, Role::Learner, 0)?;
        Ok(NetLearnerLink {
            rollouts,
            pending: None,
            weights,
            newest_weights,
            _weights_queryable: weights_queryable,
            chunks_taken,
            reporter,
            session,
        })
    }
}

impl Drop for NetLearnerLink {
    fn drop(&mut self) {
        // As for an actor: the final weights and counters leave before the session ends.
        let _ = self.session.close().wait();
    }
}

/// A chunk received over the network, decoded into owned memory.
pub struct NetChunk {
    header: RolloutHeader,
    payload: Vec<f32>,
}

impl ChunkRef for NetChunk {
    fn header(&self) -> &RolloutHeader {
        &self.header
    }
    fn payload(&self) -> &[f32] {
        &self.payload
    }
}

impl LearnerLink for NetLearnerLink {
    type Chunk = NetChunk;

    fn wait(&mut self, timeout: Duration) -> Result<Wake, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            if stop_requested() {
                return Ok(Wake::Stop);
            }
            if self.pending.is_some() {
                return Ok(Wake::Ready);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            // In slices, so that a stop request is seen within a twentieth of a second.
            self.pending =
                self.rollouts.recv_timeout(left.min(Duration::from_millis(50))).map_err(net("waiting for rollouts"))?;
            if self.pending.is_none() && left.is_zero() {
                return Ok(Wake::Timeout);
            }
        }
    }

    fn receive_chunk(&mut self) -> Result<Option<NetChunk>, TransportError> {
        let sample = match self.pending.take() {
            Some(sample) => sample,
            None => match self.rollouts.try_recv().map_err(net("receiving a chunk"))? {
                Some(sample) => sample,
                None => return Ok(None),
            },
        };
        // Owned by the chunk, which the learner holds until its batch is trained: one allocation
        // per remote chunk (a local chunk is read in place).
        let mut payload = Vec::new();
        let header = decode_rollout(&bytes_of(&sample), &mut payload).unwrap_or_else(|e| {
            // A header of layout version 0, which the learner's checks reject and count.
            log_line(format_args!("a rollout message on {} does not decode: {e}; rejecting it", sample.key_expr()));
            RolloutHeader::default()
        });
        Ok(Some(NetChunk { header, payload }))
    }

    fn publish_weights(&mut self, header: &WeightsHeader, bytes: &[u8]) -> Result<(), TransportError> {
        let message = encode_weights_message(header, bytes);
        *self.newest_weights.lock().unwrap_or_else(|poisoned| poisoned.into_inner()) = Some(message.clone());
        self.weights.put(message).wait().map_err(net("publishing weights"))
    }

    fn publish_chunks_taken(&mut self, taken: &ChunksTaken) -> Result<(), TransportError> {
        self.chunks_taken.put(encode_message(taken)).wait().map_err(net("publishing the chunks taken"))
    }

    fn report(&mut self, metrics: &LearnerMetrics) -> Result<(), TransportError> {
        self.reporter.report(encode_message(metrics))
    }
}
