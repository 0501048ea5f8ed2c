//! A remote host's own session with the run: its join, its liveliness, and what it hears of the
//! run's processes.

use std::time::Duration;

use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use crate::wire::Heartbeat;

use super::framing::{JoinReply, JoinRequest, decode_join_answer, decode_message, encode_join_request};
use super::router::{Part, Router, check_host_name, open};
use super::{bytes_of, keys, net};
use crate::TransportError;

/// A remote host's place in a run: its session with the run's router, its liveliness token,
/// and the heartbeats of the run's processes (its own actors' and the learner's).
pub struct NetHost {
    heartbeats: Subscriber<FifoChannelHandler<Sample>>,
    _token: LivelinessToken,
    _session: Session,
}

impl NetHost {
    /// Asks `router` for a place in its run (`run`, or whichever it serves) and
    /// declares the host present.
    pub fn join(
        router: &Router,
        run: Option<&str>,
        request: &JoinRequest,
    ) -> Result<(NetHost, JoinReply), TransportError> {
        check_host_name(&request.host)?;
        let session = open(router, Part::Client)?;
        let key = run.map_or_else(|| keys::ANY_JOIN.to_string(), keys::join);
        let replies = session
            .get(key)
            .payload(encode_join_request(request))
            .timeout(Duration::from_secs(10))
            .wait()
            .map_err(net("asking to join"))?;
        let endpoint = router.endpoint();
        let refused = |reason: String| TransportError::Join { endpoint: endpoint.to_string(), reason };
        let sample = replies.recv().ok().and_then(|reply| reply.into_result().ok()).ok_or_else(|| {
            TransportError::NoRun { endpoint: endpoint.to_string(), run: run.unwrap_or("any run").to_string() }
        })?;
        let reply = decode_join_answer(&bytes_of(&sample))
            .map_err(|e| refused(format!("the answer does not decode: {e}")))?
            .map_err(refused)?;
        let token = session
            .liveliness()
            .declare_token(keys::host(&reply.run, &request.host))
            .wait()
            .map_err(net("declaring the host's token"))?;
        let heartbeats = session
            .declare_subscriber(keys::all_heartbeats(&reply.run))
            .with(FifoChannel::new(4096))
            .wait()
            .map_err(net("subscribing to heartbeats"))?;
        Ok((NetHost { heartbeats, _token: token, _session: session }, reply))
    }

    /// The heartbeats heard since the previous poll (malformed ones dropped).
    pub fn poll(&mut self) -> Result<Vec<Heartbeat>, TransportError> {
        let mut beats = Vec::new();
        while let Some(sample) = self.heartbeats.try_recv().map_err(net("receiving heartbeats"))? {
            if let Ok(beat) = decode_message::<Heartbeat>(&bytes_of(&sample), "heartbeat") {
                beats.push(beat);
            }
        }
        Ok(beats)
    }
}
