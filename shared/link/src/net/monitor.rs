//! The learner machine's view of remote hosts: join requests answered, their liveliness, and
//! their actors' heartbeats and counters.

use zenoh::handlers::{FifoChannel, FifoChannelHandler};
use zenoh::pubsub::Subscriber;
use zenoh::query::Queryable;
use zenoh::sample::{Sample, SampleKind};
use zenoh::{Session, Wait};

use crate::wire::{ActorMetrics, Heartbeat, LAYOUT_VERSION, Role};

use super::framing::{JoinAnswer, JoinRequest, decode_join_request, decode_message, encode_join_answer};
use super::router::{Part, Router, open};
use super::{bytes_of, keys, net};
use crate::TransportError;

/// A remote host coming or going, as its liveliness token says.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum HostEvent {
    /// The host joined (or came back).
    Up(String),
    /// The host is gone: its process ended or its network went.
    Down(String),
}

/// What the learner machine's monitor heard from remote hosts since the previous poll.
#[derive(Debug, Default)]
pub struct NetPoll {
    /// Heartbeats of remote actors.
    pub heartbeats: Vec<Heartbeat>,
    /// Counters of remote actors, oldest first.
    pub actor_metrics: Vec<ActorMetrics>,
    /// Hosts that came or went.
    pub hosts: Vec<HostEvent>,
    /// Messages that did not decode (dropped).
    pub malformed: u64,
}

/// The learner machine's side of the network: the run's zenoh router on the listening
/// endpoint, the queryable that answers joining hosts, and subscriptions to the remote actors'
/// heartbeats and counters and the hosts' tokens.
pub struct NetMonitor {
    heartbeats: Subscriber<FifoChannelHandler<Sample>>,
    actor_metrics: Subscriber<FifoChannelHandler<Sample>>,
    hosts: Subscriber<FifoChannelHandler<Sample>>,
    _join: Queryable<()>,
    _session: Session,
}

impl NetMonitor {
    /// Opens `router`, listening, for run `run`; `answer` decides each host's place in the run.
    pub fn listen(
        router: &Router,
        run: &str,
        answer: impl Fn(JoinRequest) -> JoinAnswer + Send + Sync + 'static,
    ) -> Result<NetMonitor, TransportError> {
        let session = open(router, Part::Router)?;
        let join = session
            .declare_queryable(keys::join(run))
            .callback(move |query| {
                let request = query.payload().map(|bytes| decode_join_request(&bytes.to_bytes()));
                let reply = match request {
                    Some(Ok(request)) if request.layout_version != LAYOUT_VERSION => Err(format!(
                        "the host speaks layout version {} and this run {LAYOUT_VERSION}: build both from the same source",
                        request.layout_version
                    )),
                    Some(Ok(request)) => answer(request),
                    Some(Err(e)) => Err(format!("the join request does not decode: {e}")),
                    None => Err("a join request must say who joins".into()),
                };
                let _ = query.reply(query.key_expr().clone(), encode_join_answer(&reply)).wait();
            })
            .wait()
            .map_err(net("declaring the join queryable"))?;
        let fifo = || FifoChannel::new(4096);
        let heartbeats = session
            .declare_subscriber(keys::all_heartbeats(run))
            .with(fifo())
            .wait()
            .map_err(net("subscribing to heartbeats"))?;
        let actor_metrics = session
            .declare_subscriber(keys::all_actor_metrics(run))
            .with(fifo())
            .wait()
            .map_err(net("subscribing to actor metrics"))?;
        let hosts = session
            .liveliness()
            .declare_subscriber(keys::all_hosts(run))
            .history(true)
            .with(fifo())
            .wait()
            .map_err(net("subscribing to the hosts' tokens"))?;
        Ok(NetMonitor { heartbeats, actor_metrics, hosts, _join: join, _session: session })
    }

    /// Everything heard since the previous poll. Only actors' heartbeats are kept: the learner's
    /// own goes to the orchestrator over shared memory.
    pub fn poll(&mut self) -> Result<NetPoll, TransportError> {
        let mut poll = NetPoll::default();
        while let Some(sample) = self.heartbeats.try_recv().map_err(net("receiving heartbeats"))? {
            match decode_message::<Heartbeat>(&bytes_of(&sample), "heartbeat") {
                Ok(beat) if beat.role == Role::Actor as u32 => poll.heartbeats.push(beat),
                Ok(_) => {}
                Err(_) => poll.malformed += 1,
            }
        }
        while let Some(sample) = self.actor_metrics.try_recv().map_err(net("receiving actor metrics"))? {
            match decode_message::<ActorMetrics>(&bytes_of(&sample), "actor metrics") {
                Ok(metrics) => poll.actor_metrics.push(metrics),
                Err(_) => poll.malformed += 1,
            }
        }
        while let Some(sample) = self.hosts.try_recv().map_err(net("receiving host tokens"))? {
            let host = sample.key_expr().as_str().rsplit('/').next().unwrap_or_default().to_string();
            poll.hosts.push(match sample.kind() {
                SampleKind::Put => HostEvent::Up(host),
                SampleKind::Delete => HostEvent::Down(host),
            });
        }
        Ok(poll)
    }
}
