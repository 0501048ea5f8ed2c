//! A remote actor's end of the zenoh transport: rollouts out, weights and the table of chunks
//! taken in, counters and heartbeats to the run's router.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::matching::MatchingListener;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use crate::ipc::stop_requested;
use crate::wire::{ActorMetrics, ChunksTaken, PolicyId, Role, RolloutHeader, decode_weights};

use super::endpoint::Endpoint;
use super::framing::{decode_message, decode_weights_message, encode_message, encode_rollout};
use super::router::{Part, Router, open};
use super::{NetReporter, bytes_of, keys, net};
use crate::{ActorLink, ChunkMut, ReceivedWeights, TransportError, log_line};

/// A remote actor's end of the zenoh transport.
pub struct NetActorLink {
    rollouts: Publisher<'static>,
    weights: Subscriber<RingChannelHandler<Sample>>,
    chunks_taken: Subscriber<RingChannelHandler<Sample>>,
    /// The newest weights when the actor joined or its link to the learner came back, from the
    /// learner's queryable.
    joined_with: Option<ReceivedWeights>,
    /// The run's name, to ask for the newest weights again.
    run: String,
    /// The policy of the last weights handed out, so a message received twice (by the query
    /// and the subscription) is handed out once.
    delivered: Option<(PolicyId, u32)>,
    reporter: NetReporter,
    host: u32,
    /// The payload buffer of the last chunk sent, reused for the next.
    spare: Vec<f32>,
    /// Set when this session stops knowing of the learner's subscriber: the link to the learner
    /// broke (or the learner went), and what was in flight may be lost.
    learner_lost: Arc<AtomicBool>,
    _learner_watch: MatchingListener<()>,
    // Declared last so the ports above go before the session.
    session: Session,
}

impl NetActorLink {
    /// Joins run `run` through `router` as actor `id` of host number `host`, connected straight
    /// to the learner at [`Router::learner_endpoint`].
    pub fn connect(router: &Router, run: &str, id: u32, host: u32) -> Result<NetActorLink, TransportError> {
        // Installs the handler that turns SIGINT and SIGTERM into stop requests.
        stop_requested();
        let learner = router.learner_endpoint();
        let session = open(router, Part::Actor { learner: &learner })?;
        let rollouts = session
            .declare_publisher(keys::rollouts(run, id))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(net("declaring the rollout publisher"))?;
        let weights = session
            .declare_subscriber(keys::weights(run))
            .with(RingChannel::new(1))
            .wait()
            .map_err(net("subscribing to weights"))?;
        let chunks_taken = session
            .declare_subscriber(keys::chunks_taken(run))
            .with(RingChannel::new(1))
            .wait()
            .map_err(net("subscribing to the chunks taken"))?;
        let reporter = NetReporter::declare(&session, keys::actor_metrics(run, id), run, Role::Actor, id)?;
        wait_for_the_learner(&rollouts, &learner)?;
        let learner_lost = Arc::new(AtomicBool::new(false));
        let lost = learner_lost.clone();
        let learner_watch = rollouts
            .matching_listener()
            .callback(move |status| {
                if !status.matching() {
                    lost.store(true, Ordering::SeqCst);
                }
            })
            .wait()
            .map_err(net("watching the learner's subscriber"))?;
        let joined_with = newest_weights_of(&session, run)?;
        Ok(NetActorLink {
            rollouts,
            weights,
            chunks_taken,
            joined_with,
            run: run.to_string(),
            delivered: None,
            reporter,
            host,
            spare: Vec::new(),
            learner_lost,
            _learner_watch: learner_watch,
            session,
        })
    }
}

/// How long a new actor waits to see the learner's subscriber.
const LEARNER_UNSEEN: Duration = Duration::from_secs(10);

/// Waits until this session knows of the learner's subscriber to `rollouts`, which it learns
/// over its direct link to the learner at `learner` (the router does not relay between peers):
/// a peer sends a publication only to subscribers it knows of, and it learns of them shortly
/// after the link opens, so a chunk sent at once (over an encrypted link, whose handshake makes
/// the window wider) could go nowhere. Without a learner after [`LEARNER_UNSEEN`] the actor says
/// so and goes on as it does while a learner is restarted (zenoh keeps trying the endpoint).
fn wait_for_the_learner(rollouts: &Publisher<'static>, learner: &Endpoint) -> Result<(), TransportError> {
    let start = Instant::now();
    while !rollouts.matching_status().wait().map_err(net("asking for the learner's subscriber"))?.matching() {
        if stop_requested() {
            break;
        }
        if start.elapsed() > LEARNER_UNSEEN {
            log_line(format_args!(
                "no learner reached at {learner} after {} s (the router's port + 1 must be open to this host too); waiting for it",
                LEARNER_UNSEEN.as_secs()
            ));
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(())
}

/// The learner's newest weights, asked of its queryable (None before its first publication).
fn newest_weights_of(session: &Session, run: &str) -> Result<Option<ReceivedWeights>, TransportError> {
    let replies = session
        .get(keys::weights(run))
        .timeout(Duration::from_secs(2))
        .wait()
        .map_err(net("asking for the newest weights"))?;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            return Ok(received_weights(&bytes_of(sample)));
        }
    }
    Ok(None)
}

/// Decodes a weights message; one whose header does not even frame is logged and dropped.
fn received_weights(message: &[u8]) -> Option<ReceivedWeights> {
    match decode_weights_message(message) {
        Ok((header, bytes)) => Some(ReceivedWeights { header, snapshot: decode_weights(&header, bytes) }),
        Err(e) => {
            log_line(format_args!("weights from the network dropped: {e}"));
            None
        }
    }
}

/// A chunk being written for the network: owned memory, sent as one message.
pub struct NetChunkMut {
    header: RolloutHeader,
    payload: Vec<f32>,
}

impl ChunkMut for NetChunkMut {
    fn header_mut(&mut self) -> &mut RolloutHeader {
        &mut self.header
    }
    fn payload_mut(&mut self) -> &mut [f32] {
        &mut self.payload
    }
}

impl ActorLink for NetActorLink {
    type Chunk = NetChunkMut;

    fn loan_chunk(&mut self, len: usize) -> Result<NetChunkMut, TransportError> {
        let mut payload = std::mem::take(&mut self.spare);
        payload.resize(len, 0.0);
        Ok(NetChunkMut { header: RolloutHeader::default(), payload })
    }

    fn send_chunk(&mut self, chunk: NetChunkMut) -> Result<(), TransportError> {
        self.rollouts.put(encode_rollout(&chunk.header, &chunk.payload)).wait().map_err(net("sending a chunk"))?;
        self.spare = chunk.payload;
        Ok(())
    }

    fn newest_weights(&mut self) -> Result<Option<ReceivedWeights>, TransportError> {
        let mut newest = self.joined_with.take();
        while let Some(sample) = self.weights.try_recv().map_err(net("receiving weights"))? {
            newest = received_weights(&bytes_of(&sample)).or(newest);
        }
        let Some(weights) = newest else { return Ok(None) };
        let name = (weights.header.policy(), weights.header.flags);
        if self.delivered == Some(name) {
            return Ok(None);
        }
        self.delivered = Some(name);
        Ok(Some(weights))
    }

    fn newest_chunks_taken(&mut self) -> Result<Option<ChunksTaken>, TransportError> {
        let mut newest = None;
        while let Some(sample) = self.chunks_taken.try_recv().map_err(net("receiving the chunks taken"))? {
            match decode_message::<ChunksTaken>(&bytes_of(&sample), "chunks-taken") {
                Ok(table) => newest = Some(table),
                Err(e) => log_line(format_args!("a table of chunks taken from the network dropped: {e}")),
            }
        }
        Ok(newest)
    }

    fn report(&mut self, metrics: &ActorMetrics) -> Result<(), TransportError> {
        let metrics = ActorMetrics { host: self.host, ..*metrics };
        self.reporter.report(encode_message(&metrics))
    }

    // Once the link broke, what it had in flight is written off when the learner's subscriber
    // is known again, not before: what the actor sent meanwhile would go nowhere, so it waits.
    // The learner may be a new one, which published its first weights before this actor's link
    // to it was back: they are asked of its queryable, as on joining, or the actor would go on
    // with a policy the new learner does not take chunks of, waiting for weights that come only
    // after an update.
    fn lost_in_flight(&mut self) -> bool {
        if !self.learner_lost.load(Ordering::SeqCst) {
            return false;
        }
        let back = self.rollouts.matching_status().wait().is_ok_and(|status| status.matching());
        if back {
            self.learner_lost.store(false, Ordering::SeqCst);
            match newest_weights_of(&self.session, &self.run) {
                Ok(newest) => self.joined_with = newest.or(self.joined_with.take()),
                Err(e) => {
                    log_line(format_args!("the learner's newest weights not asked for after its link came back: {e}"))
                }
            }
        }
        back
    }

    fn stop_requested(&self) -> bool {
        stop_requested()
    }
}

impl Drop for NetActorLink {
    fn drop(&mut self) {
        // Closing drains the session's send queues, so the last chunk and the final counters
        // leave before the process ends (a session merely dropped may lose them).
        let _ = self.session.close().wait();
    }
}
