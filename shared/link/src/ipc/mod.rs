//! The iceoryx2 links for one machine: [`IpcActorLink`], [`IpcLearnerLink`], the orchestrator's
//! [`IpcMonitor`], and [`Scope`], one run's iceoryx2 world.
//!
//! Every run lives in its own scope: an iceoryx2 config with a per-run file prefix and root
//! directory, so two runs on one machine never see each other's services, and a killed run's
//! leftovers can be found and removed. Stop requests come from SIGINT/SIGTERM (caught by
//! iceoryx2's handler) and are latched here; an actor learns of them through
//! [`ActorLink::stop_requested`], the learner through [`LearnerLink::wait`].

use std::io::Write;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::port::ReceiveError;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use iceoryx2::waitset::WaitSetRunResult;
use iceoryx2_bb_posix::signal::SignalHandler;

pub mod services;
use crate::wire::{
    ActorMetrics, ChunksTaken, Heartbeat, LAYOUT_VERSION, LearnerMetrics, Role, RolloutHeader, WeightsHeader,
    decode_weights,
};
use crate::{ActorLink, ChunkMut, ChunkRef, LearnerLink, ReceivedWeights, TransportError, Wake};

fn ipc(operation: &'static str) -> impl Fn(&dyn std::fmt::Debug) -> TransportError {
    move |e| TransportError::Ipc { operation, reason: format!("{e:?}") }
}

static STOP: AtomicBool = AtomicBool::new(false);

/// Whether this process was asked to stop (SIGINT or SIGTERM, caught by iceoryx2's handler, or
/// [`request_stop`]). Latched: once true it stays true.
pub fn stop_requested() -> bool {
    // iceoryx2's handler forgets a signal once asked, so the answer is kept here.
    if SignalHandler::termination_requested() {
        STOP.store(true, Ordering::SeqCst);
    }
    STOP.load(Ordering::SeqCst)
}

/// Makes [`stop_requested`] true in this process, as a signal would.
pub fn request_stop() {
    STOP.store(true, Ordering::SeqCst);
}

/// One run's iceoryx2 world: its file prefix and root directory.
#[derive(Debug, Clone)]
pub struct Scope {
    run: String,
    id: String,
    config: iceoryx2::config::Config,
}

/// Where scopes keep their iceoryx2 roots: one directory per run below this one. Short on
/// purpose: iceoryx2 names Unix sockets after root, prefix and service, and a socket's path
/// may not exceed 108 bytes.
pub const SCOPES_ROOT: &str = "/tmp/qt";

/// Where POSIX shared memory lives on Linux.
const SHM_DIR: &str = "/dev/shm";

impl Scope {
    /// The scope of run `run`: letters, digits, `-` and `_`, at most 40 characters.
    pub fn new(run: &str) -> Result<Scope, TransportError> {
        let invalid = |reason| TransportError::RunName { name: run.into(), reason };
        if run.is_empty() || run.len() > 40 {
            return Err(invalid("it must have 1 to 40 characters"));
        }
        if !run.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
            return Err(invalid("only ASCII letters, digits, '-' and '_' are allowed"));
        }
        // Files are named by a fixed-length id of the run, so long run names fit socket paths.
        Ok(Scope::with_id(run.into(), format!("{:08x}", crc32fast::hash(run.as_bytes()))))
    }

    fn with_id(run: String, id: String) -> Scope {
        let mut config = iceoryx2::config::Config::default();
        config.global.prefix = FileName::new(format!("q{id}_").as_bytes()).expect("8 hex digits name a file");
        config.global.set_root_path(&Path::new(format!("{SCOPES_ROOT}/{id}/").as_bytes()).expect("a short path"));
        Scope { run, id, config }
    }

    /// The run's name.
    pub fn run(&self) -> &str {
        &self.run
    }

    /// The iceoryx2 root directory of the run.
    pub fn root(&self) -> PathBuf {
        PathBuf::from(format!("{SCOPES_ROOT}/{}", self.id))
    }

    /// Makes the run's place before any of its processes starts: [`SCOPES_ROOT`] and the run's
    /// root as directories only their owner may enter (iceoryx2 makes its own directories below
    /// them group-readable, which a private parent makes moot), and the run's name beside its
    /// root (owner only), so `quadtrack clean` can say which run it cleans. Fails if
    /// [`SCOPES_ROOT`] belongs to another user.
    pub fn prepare(&self) -> Result<(), TransportError> {
        private_dir(std::path::Path::new(SCOPES_ROOT))?;
        private_dir(&self.root())?;
        let path = self.name_file();
        std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .mode(0o600)
            .open(&path)
            .and_then(|mut file| file.write_all(self.run.as_bytes()))
            .map_err(|error| TransportError::Io { path, error })
    }

    /// Takes group and other access away from the run's shared-memory files: iceoryx2 creates
    /// its node counter segment (`*.global_mgmt`) readable and writable by everyone, the others
    /// by their owner only. Called by the orchestrator once its node exists, before any other
    /// process of the run starts. Returns the files it tightened.
    pub fn make_files_private(&self) -> Result<Vec<PathBuf>, TransportError> {
        let mut tightened = Vec::new();
        for path in self.leftovers() {
            let io = |error| TransportError::Io { path: path.clone(), error };
            let mode = std::fs::metadata(&path).map_err(io)?.permissions().mode();
            if mode & 0o077 != 0 {
                std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode & 0o700)).map_err(io)?;
                tightened.push(path);
            }
        }
        Ok(tightened)
    }

    fn name_file(&self) -> PathBuf {
        PathBuf::from(format!("{SCOPES_ROOT}/{}.name", self.id))
    }

    /// The file whose lock claims the run's name ([`Scope::claim`]); there only while claimed,
    /// or after its holder was killed.
    pub fn claim_file(&self) -> PathBuf {
        PathBuf::from(format!("{SCOPES_ROOT}/{}.lock", self.id))
    }

    /// Claims the run's name on this machine for as long as the claim is held, or None if
    /// another process holds it. The claim is an advisory lock on a file beside the run's root,
    /// which the kernel releases when its process ends, however it ends; it is not inherited by
    /// child processes. Whoever starts or cleans a run claims it first, so two orchestrators
    /// started at once under one name cannot both pass the check for live nodes (which sees no
    /// node of a run that has only just started) and clean each other's files.
    pub fn claim(&self) -> Result<Option<RunClaim>, TransportError> {
        private_dir(std::path::Path::new(SCOPES_ROOT))?;
        let path = self.claim_file();
        let io = |error| TransportError::Io { path: path.clone(), error };
        loop {
            let file = std::fs::OpenOptions::new()
                .write(true)
                .create(true)
                .truncate(false)
                .mode(0o600)
                .open(&path)
                .map_err(io)?;
            match file.try_lock() {
                Ok(()) => {}
                Err(std::fs::TryLockError::WouldBlock) => return Ok(None),
                Err(std::fs::TryLockError::Error(error)) => return Err(io(error)),
            }
            // A claim released between our open and our lock removed the file we opened: the
            // lock is then on a file no longer at the path, and the path must be opened again.
            let held = file.metadata().map_err(io)?;
            match std::fs::metadata(&path) {
                Ok(now) if (now.dev(), now.ino()) == (held.dev(), held.ino()) => {
                    return Ok(Some(RunClaim { path, _file: file }));
                }
                Ok(_) => {}
                Err(error) if error.kind() == std::io::ErrorKind::NotFound => {}
                Err(error) => return Err(io(error)),
            }
        }
    }

    /// A node of this run, named for logs; it handles SIGINT and SIGTERM as stop requests.
    pub fn node(&self, name: &str) -> Result<Node<ipc::Service>, TransportError> {
        let node_name = NodeName::new(name).map_err(|e| ipc("node name")(&e))?;
        NodeBuilder::new()
            .name(&node_name)
            .config(&self.config)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| ipc("creating a node")(&e))
    }

    /// Nodes of this run whose processes are alive.
    pub fn alive_nodes(&self) -> Result<usize, TransportError> {
        let mut alive = 0;
        Node::<ipc::Service>::list(&self.config, |state| {
            if let NodeState::Alive(_) = state {
                alive += 1;
            }
            CallbackProgression::Continue
        })
        .map_err(|e| ipc("listing nodes")(&e))?;
        Ok(alive)
    }

    /// Files the run holds: shared-memory segments with its prefix and files under its root.
    pub fn leftovers(&self) -> Vec<PathBuf> {
        let prefix = format!("q{}_", self.id);
        let mut found: Vec<PathBuf> = std::fs::read_dir(SHM_DIR)
            .into_iter()
            .flatten()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
            .map(|e| e.path())
            .collect();
        let mut stack = vec![self.root()];
        while let Some(dir) = stack.pop() {
            for entry in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
                let path = entry.path();
                if path.is_dir() {
                    stack.push(path);
                } else {
                    found.push(path);
                }
            }
        }
        found.sort();
        found
    }

    /// Removes what dead processes of this run left: first iceoryx2's own cleanup of dead nodes,
    /// then any file still named for the run, then the run's root. Returns the files removed by
    /// the second step. Must not be called while the run's processes are alive.
    pub fn clean(&self) -> Result<Vec<PathBuf>, TransportError> {
        if self.root().exists() {
            let node = self.node("quadtrack-clean")?;
            node.blocking_cleanup_dead_nodes(Duration::from_secs(1));
            drop(node);
        }
        let leftovers = self.leftovers();
        for path in &leftovers {
            std::fs::remove_file(path)
                .or_else(not_found_is_fine)
                .map_err(|error| TransportError::Io { path: path.clone(), error })?;
        }
        let root = self.root();
        if root.exists() {
            std::fs::remove_dir_all(&root)
                .or_else(not_found_is_fine)
                .map_err(|error| TransportError::Io { path: root.clone(), error })?;
        }
        let name = self.name_file();
        std::fs::remove_file(&name)
            .or_else(not_found_is_fine)
            .map_err(|error| TransportError::Io { path: name, error })?;
        Ok(leftovers)
    }

    /// Every run that has a root directory on this machine (named as recorded, else by its id).
    pub fn existing() -> Vec<Scope> {
        let mut ids: Vec<String> = std::fs::read_dir(SCOPES_ROOT)
            .into_iter()
            .flatten()
            .flatten()
            .filter(|e| e.path().is_dir())
            .filter_map(|e| e.file_name().to_str().map(str::to_owned))
            .filter(|id| id.len() == 8 && id.chars().all(|c| c.is_ascii_hexdigit()))
            .collect();
        ids.sort();
        ids.into_iter()
            .map(|id| {
                let run = std::fs::read_to_string(format!("{SCOPES_ROOT}/{id}.name")).unwrap_or_else(|_| id.clone());
                Scope::with_id(run, id)
            })
            .collect()
    }
}

/// A run's name claimed on this machine ([`Scope::claim`]); dropping it removes the lock file,
/// then releases the lock.
#[derive(Debug)]
pub struct RunClaim {
    path: PathBuf,
    _file: std::fs::File,
}

impl Drop for RunClaim {
    fn drop(&mut self) {
        // Removed while still locked, so whoever opened it meanwhile sees, once it has the
        // lock, that the path no longer names its file.
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Creates `dir` (mode 0700) or, if it is there and ours, takes group and other access away.
fn private_dir(dir: &std::path::Path) -> Result<(), TransportError> {
    let io = |error| TransportError::Io { path: dir.to_path_buf(), error };
    match std::fs::DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => return Ok(()),
        Err(error) if error.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(error) => return Err(io(error)),
    }
    let meta = std::fs::symlink_metadata(dir).map_err(io)?;
    // The owner of /proc/self is this process's effective user.
    let me = std::fs::metadata("/proc/self").map_err(io)?.uid();
    if !meta.is_dir() || meta.uid() != me {
        return Err(io(std::io::Error::new(
            std::io::ErrorKind::PermissionDenied,
            "it is not a directory of this user's (another user's runs, or a planted file)",
        )));
    }
    if meta.permissions().mode() & 0o077 != 0 {
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700)).map_err(io)?;
    }
    Ok(())
}

fn not_found_is_fine(error: std::io::Error) -> std::io::Result<()> {
    if error.kind() == std::io::ErrorKind::NotFound { Ok(()) } else { Err(error) }
}

/// The ports a process reports through: its counters (`M`) and its heartbeat.
struct Reporter<M: std::fmt::Debug + ZeroCopySend + 'static> {
    metrics: Publisher<ipc::Service, M, ()>,
    heartbeat: Publisher<ipc::Service, Heartbeat, ()>,
    role: Role,
    id: u32,
    beats: u64,
}

impl<M: std::fmt::Debug + ZeroCopySend + Copy + 'static> Reporter<M> {
    fn connect(
        node: &Node<ipc::Service>,
        metrics: &publish_subscribe::PortFactory<ipc::Service, M, ()>,
        role: Role,
        id: u32,
    ) -> Result<Reporter<M>, TransportError> {
        let metrics = metrics.publisher_builder().create().map_err(|e| ipc("creating the metrics publisher")(&e))?;
        let heartbeat = services::heartbeat(node)?
            .publisher_builder()
            .create()
            .map_err(|e| ipc("creating the heartbeat publisher")(&e))?;
        Ok(Reporter { metrics, heartbeat, role, id, beats: 0 })
    }

    /// Publishes the counters and one heartbeat.
    fn report(&mut self, metrics: &M) -> Result<(), TransportError> {
        self.metrics.send_copy(*metrics).map_err(|e| ipc("sending metrics")(&e))?;
        let heartbeat = Heartbeat {
            role: self.role as u32,
            id: self.id,
            pid: std::process::id(),
            layout_version: LAYOUT_VERSION,
            beat: self.beats,
        };
        // A lost heartbeat is only a late one; the next is a second away.
        let _ = self.heartbeat.send_copy(heartbeat);
        self.beats += 1;
        Ok(())
    }
}

/// An actor's end of the iceoryx2 transport.
pub struct IpcActorLink {
    rollouts: Publisher<ipc::Service, [f32], RolloutHeader>,
    ready: Notifier<ipc::Service>,
    weights: Subscriber<ipc::Service, [u8], WeightsHeader>,
    chunks_taken: Subscriber<ipc::Service, ChunksTaken, ()>,
    reporter: Reporter<ActorMetrics>,
    // Declared last so the ports above are dropped before the node that owns them.
    _node: Node<ipc::Service>,
}

impl IpcActorLink {
    /// Joins the run as actor `id`, whose chunks hold at most `max_chunk_len` floats.
    pub fn connect(scope: &Scope, id: u32, max_chunk_len: usize) -> Result<IpcActorLink, TransportError> {
        let node = scope.node(&format!("actor-{id}"))?;
        let rollouts = services::rollouts(&node)?
            .publisher_builder()
            .initial_max_slice_len(max_chunk_len)
            .max_loaned_samples(2)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            // A full queue means the learner is busy: wait for it, but give up when asked to stop
            // (otherwise a dead learner would hold the actor forever).
            .set_backpressure_handler(|_: &BackpressureInfo| {
                if stop_requested() {
                    BackpressureAction::DiscardDataAndFail
                } else {
                    std::thread::sleep(Duration::from_micros(200));
                    BackpressureAction::Retry
                }
            })
            .create()
            .map_err(|e| ipc("creating the rollout publisher")(&e))?;
        let ready = services::rollouts_ready(&node)?
            .notifier_builder()
            .create()
            .map_err(|e| ipc("creating the rollout notifier")(&e))?;
        let weights = services::weights(&node)?
            .subscriber_builder()
            .create()
            .map_err(|e| ipc("creating the weights subscriber")(&e))?;
        let chunks_taken = services::chunks_taken(&node)?
            .subscriber_builder()
            .create()
            .map_err(|e| ipc("creating the chunks-taken subscriber")(&e))?;
        let reporter = Reporter::connect(&node, &services::actor_metrics(&node)?, Role::Actor, id)?;
        Ok(IpcActorLink { rollouts, ready, weights, chunks_taken, reporter, _node: node })
    }
}

/// A chunk loaned from iceoryx2's shared memory.
pub struct IpcChunkMut(SampleMut<ipc::Service, [f32], RolloutHeader>);

impl ChunkMut for IpcChunkMut {
    fn header_mut(&mut self) -> &mut RolloutHeader {
        self.0.user_header_mut()
    }
    fn payload_mut(&mut self) -> &mut [f32] {
        self.0.payload_mut()
    }
}

impl ActorLink for IpcActorLink {
    type Chunk = IpcChunkMut;

    fn loan_chunk(&mut self, len: usize) -> Result<IpcChunkMut, TransportError> {
        let sample = self.rollouts.loan_slice_uninit(len).map_err(|e| ipc("loaning a chunk")(&e))?;
        // SAFETY: the chunk lies in a shared-memory segment mapped from the OS, whose bytes are
        // always initialised (zeroes when new, an earlier chunk when reused), and every bit
        // pattern is a valid f32. Not zeroing it saves a pass over every chunk; the actor writes
        // every field before sending.
        Ok(IpcChunkMut(unsafe { sample.assume_init() }))
    }

    fn send_chunk(&mut self, chunk: IpcChunkMut) -> Result<(), TransportError> {
        chunk.0.send().map_err(|e| ipc("sending a chunk")(&e))?;
        self.ready.notify().map_err(|e| ipc("waking the learner")(&e))?;
        Ok(())
    }

    fn newest_weights(&mut self) -> Result<Option<ReceivedWeights>, TransportError> {
        // Each sample is decoded and released before the next is taken: the service lets a
        // subscriber borrow one at a time.
        let mut newest = None;
        while let Some(sample) = self.weights.receive().map_err(|e| ipc("receiving weights")(&e))? {
            let header = *sample.user_header();
            newest = Some(ReceivedWeights { header, snapshot: decode_weights(&header, sample.payload()) });
        }
        Ok(newest)
    }

    fn newest_chunks_taken(&mut self) -> Result<Option<ChunksTaken>, TransportError> {
        let mut newest = None;
        while let Some(sample) = self.chunks_taken.receive().map_err(|e| ipc("receiving the chunks taken")(&e))? {
            newest = Some(*sample);
        }
        Ok(newest)
    }

    fn report(&mut self, metrics: &ActorMetrics) -> Result<(), TransportError> {
        self.reporter.report(metrics)
    }

    // A sample in shared memory stays until the learner releases it (or its process goes,
    // which the learner generation already tells the actor).
    fn lost_in_flight(&mut self) -> bool {
        false
    }

    fn stop_requested(&self) -> bool {
        stop_requested()
    }
}

/// The learner's end of the iceoryx2 transport.
pub struct IpcLearnerLink {
    rollouts: Subscriber<ipc::Service, [f32], RolloutHeader>,
    ready: Listener<ipc::Service>,
    waitset: WaitSet<ipc::Service>,
    weights: Publisher<ipc::Service, [u8], WeightsHeader>,
    chunks_taken: Publisher<ipc::Service, ChunksTaken, ()>,
    reporter: Reporter<LearnerMetrics>,
    _node: Node<ipc::Service>,
}

impl IpcLearnerLink {
    /// Joins the run as its learner; weights take at most `max_weights_len` bytes.
    pub fn connect(scope: &Scope, max_weights_len: usize) -> Result<IpcLearnerLink, TransportError> {
        let node = scope.node("learner")?;
        let rollouts = services::rollouts(&node)?
            .subscriber_builder()
            .create()
            .map_err(|e| ipc("creating the rollout subscriber")(&e))?;
        let ready = services::rollouts_ready(&node)?
            .listener_builder()
            .create()
            .map_err(|e| ipc("creating the rollout listener")(&e))?;
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| ipc("creating the waitset")(&e))?;
        let weights = services::weights(&node)?
            .publisher_builder()
            .initial_max_slice_len(max_weights_len)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| ipc("creating the weights publisher")(&e))?;
        let chunks_taken = services::chunks_taken(&node)?
            .publisher_builder()
            .create()
            .map_err(|e| ipc("creating the chunks-taken publisher")(&e))?;
        let reporter = Reporter::connect(&node, &services::learner_metrics(&node)?, Role::Learner, 0)?;
        Ok(IpcLearnerLink { rollouts, ready, waitset, weights, chunks_taken, reporter, _node: node })
    }
}

/// A chunk received from iceoryx2's shared memory, read in place.
pub struct IpcChunk(Sample<ipc::Service, [f32], RolloutHeader>);

impl ChunkRef for IpcChunk {
    fn header(&self) -> &RolloutHeader {
        self.0.user_header()
    }
    fn payload(&self) -> &[f32] {
        self.0.payload()
    }
}

impl LearnerLink for IpcLearnerLink {
    type Chunk = IpcChunk;

    fn wait(&mut self, timeout: Duration) -> Result<Wake, TransportError> {
        if stop_requested() {
            return Ok(Wake::Stop);
        }
        // iceoryx2 hands its history (the latest weights) to a subscriber that joined after the
        // last send only when the publisher next updates its connections. An actor that starts
        // after the learner's first broadcast would otherwise wait for weights while the learner
        // waits for its rollouts (seen: a test run stalled until its timeout).
        self.weights.update_connections().map_err(|e| ipc("updating the weights' subscribers")(&e))?;
        self.chunks_taken.update_connections().map_err(|e| ipc("updating the chunks-taken subscribers")(&e))?;
        if self.rollouts.has_samples().map_err(|e| ipc("polling rollouts")(&e))? {
            return Ok(Wake::Ready);
        }
        let guard = self.waitset.attach_notification(&self.ready).map_err(|e| ipc("attaching to the waitset")(&e))?;
        let mut woken = false;
        let result = self
            .waitset
            .wait_and_process_once_with_timeout(
                |_| {
                    woken = true;
                    CallbackProgression::Continue
                },
                timeout,
            )
            .map_err(|e| ipc("waiting for rollouts")(&e))?;
        drop(guard);
        // Drain the wake-ups: the chunks themselves are read from the subscriber.
        self.ready.try_wait(|_| {}).map_err(|e| ipc("reading wake-ups")(&e))?;
        Ok(match result {
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt => {
                request_stop();
                Wake::Stop
            }
            _ if woken => Wake::Ready,
            _ => Wake::Timeout,
        })
    }

    fn receive_chunk(&mut self) -> Result<Option<IpcChunk>, TransportError> {
        match self.rollouts.receive() {
            Ok(sample) => Ok(sample.map(IpcChunk)),
            // Every actor with data has as many chunks out as it may: nothing more until some return.
            Err(ReceiveError::ExceedsMaxBorrows) => Ok(None),
            Err(e) => Err(ipc("receiving a chunk")(&e)),
        }
    }

    fn publish_weights(&mut self, header: &WeightsHeader, bytes: &[u8]) -> Result<(), TransportError> {
        let mut sample = self.weights.loan_slice_uninit(bytes.len()).map_err(|e| ipc("loaning weights")(&e))?;
        *sample.user_header_mut() = *header;
        let sample = sample.write_from_slice(bytes);
        sample.send().map_err(|e| ipc("publishing weights")(&e))?;
        Ok(())
    }

    fn publish_chunks_taken(&mut self, taken: &ChunksTaken) -> Result<(), TransportError> {
        self.chunks_taken.send_copy(*taken).map_err(|e| ipc("publishing the chunks taken")(&e))?;
        Ok(())
    }

    fn report(&mut self, metrics: &LearnerMetrics) -> Result<(), TransportError> {
        self.reporter.report(metrics)
    }
}

/// The orchestrator's view of a run: it holds the run's services open and reads heartbeats and
/// both kinds of metrics.
pub struct IpcMonitor {
    heartbeat: Subscriber<ipc::Service, Heartbeat, ()>,
    actor_metrics: Subscriber<ipc::Service, ActorMetrics, ()>,
    learner_metrics: Subscriber<ipc::Service, LearnerMetrics, ()>,
    // The run's data services, held open so they exist, with the run's settings, before any
    // actor or learner starts and for as long as the run lasts.
    _services: RunServices,
    node: Node<ipc::Service>,
}

type RunServices = (
    publish_subscribe::PortFactory<ipc::Service, [f32], RolloutHeader>,
    event::PortFactory<ipc::Service>,
    publish_subscribe::PortFactory<ipc::Service, [u8], WeightsHeader>,
    publish_subscribe::PortFactory<ipc::Service, ChunksTaken, ()>,
);

/// What the monitor read since the previous poll.
#[derive(Debug, Default)]
pub struct MonitorPoll {
    /// Heartbeats received.
    pub heartbeats: Vec<Heartbeat>,
    /// Actor metrics received, oldest first.
    pub actor_metrics: Vec<ActorMetrics>,
    /// Learner metrics received, oldest first.
    pub learner_metrics: Vec<LearnerMetrics>,
}

impl IpcMonitor {
    /// Creates the run's services and subscribes to the monitoring ones.
    pub fn connect(scope: &Scope) -> Result<IpcMonitor, TransportError> {
        let node = scope.node("orchestrator")?;
        let services = (
            services::rollouts(&node)?,
            services::rollouts_ready(&node)?,
            services::weights(&node)?,
            services::chunks_taken(&node)?,
        );
        let heartbeat = services::heartbeat(&node)?
            .subscriber_builder()
            .create()
            .map_err(|e| ipc("creating the heartbeat subscriber")(&e))?;
        let actor_metrics = services::actor_metrics(&node)?
            .subscriber_builder()
            .create()
            .map_err(|e| ipc("creating the actor metrics subscriber")(&e))?;
        let learner_metrics = services::learner_metrics(&node)?
            .subscriber_builder()
            .create()
            .map_err(|e| ipc("creating the learner metrics subscriber")(&e))?;
        Ok(IpcMonitor { heartbeat, actor_metrics, learner_metrics, _services: services, node })
    }

    /// Removes the resources of the run's dead processes; returns how many were cleaned.
    pub fn cleanup_dead_nodes(&self) -> u64 {
        self.node.try_cleanup_dead_nodes().cleanups
    }

    /// Everything received since the previous poll.
    pub fn poll(&mut self) -> Result<MonitorPoll, TransportError> {
        let mut poll = MonitorPoll::default();
        while let Some(s) = self.heartbeat.receive().map_err(|e| ipc("receiving heartbeats")(&e))? {
            poll.heartbeats.push(*s);
        }
        while let Some(s) = self.actor_metrics.receive().map_err(|e| ipc("receiving actor metrics")(&e))? {
            poll.actor_metrics.push(*s);
        }
        while let Some(s) = self.learner_metrics.receive().map_err(|e| ipc("receiving learner metrics")(&e))? {
            poll.learner_metrics.push(*s);
        }
        Ok(poll)
    }
}
