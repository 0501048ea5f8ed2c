//! `quadtrack bench ipc`: the rollout transport against its two baselines, measured in the same
//! run: memcpy of the same bytes, and bincode over a Unix socket (what a home-made transport
//! would do). Also the time for a teacher's weights to reach every actor.
//!
//! The transport is the runtime's own ([`IpcActorLink`] and [`IpcLearnerLink`]), between
//! threads of this process (iceoryx2 behaves the same between processes: the same shared memory
//! and the same queues). Each rollout message is written once into the loaned chunk (as an
//! actor's simulator writes it) and read in place by the receiver, which touches every page;
//! memcpy copies the same bytes once; the socket path encodes, writes, reads and decodes. Each
//! rate is the best of three repetitions, interleaved so that all three see the same machine.
//!
//! With `--zenoh`, also the network transport as a remote actor uses it ([`NetActorLink`] to the
//! run's router, [`NetMonitor`], and on to [`NetLearnerLink`]): over loopback in this process
//! (plain TCP, and QUIC with certificates made for the measurement: what encryption costs),
//! and, as root, from a process in another network namespace across a veth pair, without a
//! limit and limited (tc's token bucket) to 10 and 1 Gbit/s.

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

use burn::module::Module;
use burn::tensor::Device;
use link::ipc::{IpcActorLink, IpcLearnerLink, Scope};
use link::net::{Endpoint, NetActorLink, NetLearnerLink, NetMonitor, Router};
use link::security::Security;
use link::wire::{PolicyId, WEIGHTS_FINAL, encode_weights};
use link::{ActorLink, ChunkMut, ChunkRef, LearnerLink};
use nets::MlpActorCritic;
use nets::normalize::RunningMeanStd;
use nets::policy::ActorCritic;
use nets::snapshot::{apply, snapshot};
use serde::Serialize;
use sim::obs::TEACHER_LEN;

use super::{GoalRow, goal_rows};
use crate::machine::Machine;

/// Timed repetitions per transfer rate; the best counts.
const REPETITIONS: usize = 3;

/// The figures `quadtrack bench ipc` reports.
#[derive(Debug, Clone, Serialize)]
pub struct IpcReport {
    /// Where it ran.
    pub machine: Machine,
    /// Bytes per rollout message.
    pub message_bytes: usize,
    /// Rollout messages per second through iceoryx2 shared memory, as GB/s (1e9 bytes).
    pub shm_gbps: f64,
    /// memcpy of the same bytes, GB/s (one core, in cache: no path between two cores reaches it).
    pub memcpy_gbps: f64,
    /// The physical limit of the transport: one thread writing each message into a plain shared
    /// mapping and another reading it in place, handed over with no transport, GB/s.
    pub shared_mapping_gbps: f64,
    /// `shm_gbps / shared_mapping_gbps`: what the transport keeps of the limit.
    pub shm_vs_shared_mapping: f64,
    /// bincode over a Unix socket, GB/s.
    pub uds_bincode_gbps: f64,
    /// `shm_gbps / memcpy_gbps`.
    pub shm_vs_memcpy: f64,
    /// `shm_gbps / uds_bincode_gbps`.
    pub shm_vs_uds_bincode: f64,
    /// Actors the weights were broadcast to.
    pub weights_actors: usize,
    /// Bytes of one weights message (the default teacher MLP and its statistics).
    pub weights_bytes: usize,
    /// Median milliseconds from encoding the teacher's weights to every actor holding them decoded.
    pub weights_broadcast_ms: f64,
    /// Median milliseconds an actor then takes to load them into its network.
    pub weights_apply_ms: f64,
    /// The network transport's figures, with `--zenoh`.
    pub zenoh: Option<ZenohFigures>,
}

/// Rollout throughput of the network transport (actor, router, learner), GB/s.
#[derive(Debug, Clone, Serialize)]
pub struct ZenohFigures {
    /// All three in this process, over loopback TCP.
    pub loopback_gbps: f64,
    /// The same over loopback QUIC (encrypted, with certificates made for the run).
    pub loopback_quic_gbps: f64,
    /// The actor in another network namespace, across a veth pair; None where namespaces cannot
    /// be made, with the reason in `veth_unavailable`.
    pub veth_gbps: Option<f64>,
    /// The same, the veth limited to 10 Gbit/s.
    pub veth_10gbit_gbps: Option<f64>,
    /// The same, the veth limited to 1 Gbit/s.
    pub veth_1gbit_gbps: Option<f64>,
    /// Why the veth figures are missing, if they are.
    pub veth_unavailable: Option<String>,
    /// The measurements whose messages did not all arrive, lost or stalled (each made again).
    pub lost: Vec<LostMessages>,
}

/// A measurement over zenoh whose messages did not all arrive (lost, or stalled on the way).
#[derive(Debug, Clone, Serialize)]
pub struct LostMessages {
    /// Which: "loopback", "loopback QUIC", "veth", "veth 10gbit" or "veth 1gbit".
    pub measurement: String,
    /// Messages that arrived.
    pub received: usize,
    /// Messages sent.
    pub expected: usize,
}

impl IpcReport {
    /// The table printed by the command.
    pub fn table(&self) -> String {
        let rows: [GoalRow; 9] = [
            ("shm_gbps", format!("{:.2}", self.shm_gbps), "", true),
            ("shared_mapping_gbps", format!("{:.2}", self.shared_mapping_gbps), "baseline", true),
            ("memcpy_gbps", format!("{:.2}", self.memcpy_gbps), "", true),
            ("uds_bincode_gbps", format!("{:.2}", self.uds_bincode_gbps), "baseline", true),
            (
                "shm_vs_shared_mapping",
                format!("{:.0}%", 100.0 * self.shm_vs_shared_mapping),
                ">= 80%",
                self.shm_vs_shared_mapping >= 0.8,
            ),
            ("shm_vs_memcpy", format!("{:.0}%", 100.0 * self.shm_vs_memcpy), "", true),
            ("shm_vs_uds_bincode", format!("{:.1}x", self.shm_vs_uds_bincode), ">= 8x", self.shm_vs_uds_bincode >= 8.0),
            (
                "weights_broadcast_ms",
                format!("{:.3}", self.weights_broadcast_ms),
                "<= 1 ms",
                self.weights_broadcast_ms <= 1.0,
            ),
            ("weights_apply_ms", format!("{:.3}", self.weights_apply_ms), "", true),
        ];
        let mut table = format!(
            "quadtrack bench ipc on {}\n{} KiB rollout messages; weights of {} bytes to {} actors\n\n{}",
            self.machine,
            self.message_bytes / 1024,
            self.weights_bytes,
            self.weights_actors,
            goal_rows(&rows)
        );
        if let Some(z) = &self.zenoh {
            let gbps = |x: Option<f64>| x.map_or_else(|| "n/a".to_string(), |x| format!("{x:.2}"));
            let share = |x: Option<f64>| {
                x.map_or_else(|| "n/a".to_string(), |x| format!("{:.0}%", 100.0 * x / self.memcpy_gbps))
            };
            let rows: [GoalRow; 5] = [
                (
                    "zenoh_loopback_gbps",
                    format!("{:.2} ({} of memcpy)", z.loopback_gbps, share(Some(z.loopback_gbps))),
                    "",
                    true,
                ),
                (
                    "zenoh_loopback_quic_gbps",
                    format!(
                        "{:.2} ({:.0}% of TCP)",
                        z.loopback_quic_gbps,
                        100.0 * z.loopback_quic_gbps / z.loopback_gbps
                    ),
                    "",
                    true,
                ),
                ("zenoh_veth_gbps", format!("{} ({} of memcpy)", gbps(z.veth_gbps), share(z.veth_gbps)), "", true),
                ("zenoh_veth_10gbit_gbps", gbps(z.veth_10gbit_gbps), "<= 1.25", true),
                ("zenoh_veth_1gbit_gbps", gbps(z.veth_1gbit_gbps), "<= 0.125", true),
            ];
            table += &format!("\nnetwork transport (zenoh: actor -> learner)\n{}", goal_rows(&rows));
            if let Some(why) = &z.veth_unavailable {
                table += &format!("veth figures: n/a ({why})\n");
            }
            for lost in &z.lost {
                table += &format!(
                    "lost or stalled: {} of {} messages did not arrive in a {} measurement (made again)\n",
                    lost.expected - lost.received,
                    lost.expected,
                    lost.measurement
                );
            }
        }
        table
    }
}

/// Why the benchmark failed.
#[derive(Debug, thiserror::Error)]
pub enum IpcBenchError {
    /// The transport failed.
    #[error(transparent)]
    Transport(#[from] link::TransportError),
    /// A socket operation failed.
    #[error("unix socket: {0}")]
    Socket(#[from] std::io::Error),
    /// Weights could not be encoded.
    #[error(transparent)]
    Snapshot(#[from] nets::snapshot::SnapshotError),
    /// A helper thread failed.
    #[error("benchmark thread: {0}")]
    Thread(String),
    /// The network namespace or its sender failed.
    #[error("veth measurement: {0}")]
    Veth(String),
    /// Messages sent over the network transport did not arrive.
    #[error("{received} of the {expected} messages arrived over zenoh; the rest were lost")]
    Lost {
        /// Messages that arrived.
        received: usize,
        /// Messages sent.
        expected: usize,
    },
    /// Messages stopped coming over the network transport while the sender was still at it.
    #[error("the transfer over zenoh stalled: {received} of the {expected} messages arrived, then none for 30 s")]
    Stalled {
        /// Messages that arrived.
        received: usize,
        /// Messages sent.
        expected: usize,
    },
    /// Ctrl-C or SIGTERM stopped it while it waited for messages.
    #[error("stopped (Ctrl-C or SIGTERM) when {received} of the {expected} messages had arrived")]
    Stopped {
        /// Messages that had arrived.
        received: usize,
        /// Messages sent.
        expected: usize,
    },
}

/// Runs every measurement; `quick` shortens them.
pub fn run(message_bytes: usize, actors: usize, quick: bool, zenoh: bool) -> Result<IpcReport, IpcBenchError> {
    let floats = message_bytes / size_of::<f32>();
    let messages = if quick { 50 } else { 500 };
    // Each rate is the best of a few repetitions, baselines included, as in `bench sim`.
    let zenoh_steps = if zenoh { 5 * REPETITIONS as u64 } else { 0 };
    let view =
        crate::watch::console::View::new("bench ipc", 4 * REPETITIONS as u64 + 1 + zenoh_steps, "measurements", 0);
    let mut best = [0.0f64; 4];
    for _ in 0..REPETITIONS {
        best[0] = best[0].max(memcpy(floats, messages));
        view.advance();
        best[1] = best[1].max(shm(floats, messages)?);
        view.advance();
        best[2] = best[2].max(uds_bincode(floats, messages / 5)?);
        view.advance();
        best[3] = best[3].max(shared_mapping(floats, messages)?);
        view.advance();
    }
    let [memcpy_gbps, shm_gbps, uds_bincode_gbps, shared_mapping_gbps] = best;
    let (weights_bytes, weights_broadcast_ms, weights_apply_ms) = weights(actors, if quick { 10 } else { 50 })?;
    view.advance();
    let zenoh = zenoh.then(|| zenoh_figures(floats, messages, &view)).transpose()?;
    Ok(IpcReport {
        machine: Machine::current(),
        message_bytes: floats * size_of::<f32>(),
        shm_gbps,
        memcpy_gbps,
        shared_mapping_gbps,
        shm_vs_shared_mapping: shm_gbps / shared_mapping_gbps,
        uds_bincode_gbps,
        shm_vs_memcpy: shm_gbps / memcpy_gbps,
        shm_vs_uds_bincode: shm_gbps / uds_bincode_gbps,
        weights_actors: actors,
        weights_bytes,
        weights_broadcast_ms,
        weights_apply_ms,
        zenoh,
    })
}

fn source(floats: usize) -> Vec<f32> {
    (0..floats).map(|i| i as f32).collect()
}

fn gbps(bytes: usize, seconds: f64) -> f64 {
    bytes as f64 / seconds / 1e9
}

/// A unique scope for one measurement.
fn bench_scope(what: &str) -> Result<Scope, IpcBenchError> {
    Ok(Scope::new(&format!("bench-{what}-{}", std::process::id()))?)
}

fn memcpy(floats: usize, messages: usize) -> f64 {
    let src = source(floats);
    let mut dst = vec![0.0f32; floats];
    dst.copy_from_slice(&src);
    let start = Instant::now();
    for _ in 0..messages {
        dst.copy_from_slice(std::hint::black_box(&src));
        std::hint::black_box(&mut dst);
    }
    gbps(floats * 4 * messages, start.elapsed().as_secs_f64())
}

/// Slots of the shared mapping: as many messages as the rollout service queues per actor.
const MAPPING_SLOTS: usize = link::wire::ROLLOUT_BUFFER;

/// `messages` messages of `floats` floats through a plain shared mapping of [`MAPPING_SLOTS`]
/// slots: a writer thread copies each message into a free slot and hands its index over, a reader
/// thread reads it in place as the learner does ([`touch`]) and hands the slot back. The handover
/// is a channel, nothing else: what the transport does beyond this is its own cost.
fn shared_mapping(floats: usize, messages: usize) -> Result<f64, IpcBenchError> {
    let bytes = floats * size_of::<f32>();
    let mapping = memmap2::MmapMut::map_anon(bytes * MAPPING_SLOTS)?;
    // The slots' addresses cross to the reader as a number: each slot has one owner at a time,
    // the thread holding its index, which the channels hand over.
    let base = mapping.as_ptr() as usize;
    let (full_tx, full_rx) = std::sync::mpsc::sync_channel::<usize>(MAPPING_SLOTS);
    let (free_tx, free_rx) = std::sync::mpsc::sync_channel::<usize>(MAPPING_SLOTS);
    for slot in 0..MAPPING_SLOTS {
        free_tx.send(slot).expect("the channel has room for every slot");
    }
    let reader = std::thread::spawn(move || {
        let mut checksum = 0.0f32;
        let mut start = Instant::now();
        for received in 0..messages + 1 {
            let Ok(slot) = full_rx.recv() else { break };
            // SAFETY: the slot lies inside the mapping, which outlives this thread (joined
            // below), is aligned for f32 (page-aligned base, slots of whole floats), and the
            // writer does not touch it until its index comes back through `free_tx`.
            let payload = unsafe { std::slice::from_raw_parts((base + slot * bytes) as *const f32, floats) };
            checksum += touch(payload);
            if received == 0 {
                start = Instant::now();
            }
            if free_tx.send(slot).is_err() {
                break;
            }
        }
        std::hint::black_box(checksum);
        start.elapsed().as_secs_f64()
    });
    let src = source(floats);
    for _ in 0..messages + 1 {
        let Ok(slot) = free_rx.recv() else { break };
        // SAFETY: as above: inside the mapping, aligned, and owned by this thread until sent.
        let payload = unsafe { std::slice::from_raw_parts_mut((base + slot * bytes) as *mut f32, floats) };
        payload.copy_from_slice(&src);
        if full_tx.send(slot).is_err() {
            break;
        }
    }
    let seconds = reader.join().map_err(|_| IpcBenchError::Thread("the shared mapping's reader panicked".into()))?;
    drop(mapping);
    Ok(gbps(bytes * messages, seconds))
}

/// Touches one float per 4 KiB page (what reading in place costs at least) and returns their sum.
fn touch(payload: &[f32]) -> f32 {
    payload.iter().step_by(1024).sum()
}

/// Runs `measure` in a fresh scope, which is removed afterwards whether it succeeded or not, so a
/// benchmark stopped by Ctrl-C or SIGTERM leaves no shared memory.
fn in_scope<T>(what: &str, measure: impl FnOnce(&Scope) -> Result<T, IpcBenchError>) -> Result<T, IpcBenchError> {
    let scope = bench_scope(what)?;
    scope.clean()?;
    let result = measure(&scope);
    scope.clean()?;
    result
}

fn shm(floats: usize, messages: usize) -> Result<f64, IpcBenchError> {
    in_scope("shm", |scope| shm_in(scope, floats, messages))
}

fn shm_in(scope: &Scope, floats: usize, messages: usize) -> Result<f64, IpcBenchError> {
    let mut learner = IpcLearnerLink::connect(scope, 64)?;
    let ready = Arc::new(Barrier::new(2));
    // The sender keeps its publisher until the receiver is done (or gone): iceoryx2 takes the
    // chunks a publisher sent but no subscriber has yet received away with the publisher.
    let (received_all, wait_for_the_receiver) = std::sync::mpsc::channel::<()>();
    let sender = {
        let (scope, ready) = (scope.clone(), ready.clone());
        std::thread::spawn(move || -> Result<(), IpcBenchError> {
            let mut actor = IpcActorLink::connect(&scope, 0, floats)?;
            let src = source(floats);
            ready.wait();
            for _ in 0..messages + 1 {
                let mut chunk = actor.loan_chunk(floats)?;
                chunk.payload_mut().copy_from_slice(&src);
                actor.send_chunk(chunk)?;
            }
            let _ = wait_for_the_receiver.recv();
            Ok(())
        })
    };
    ready.wait();
    let mut receive = || -> Result<f64, IpcBenchError> {
        let mut received = 0;
        let mut start = Instant::now();
        let mut checksum = 0.0f32;
        while received < messages + 1 {
            if learner.wait(Duration::from_millis(100))? == link::Wake::Stop {
                return Err(IpcBenchError::Stopped { received, expected: messages + 1 });
            }
            while let Some(chunk) = learner.receive_chunk()? {
                checksum += touch(chunk.payload());
                received += 1;
                // The clock starts at the first message, after connections are set up.
                if received == 1 {
                    start = Instant::now();
                }
            }
        }
        std::hint::black_box(checksum);
        Ok(start.elapsed().as_secs_f64())
    };
    let seconds = receive();
    // The sender ends either way (a stopped one gives up its send), before the scope goes.
    drop(received_all);
    let sent = sender.join().map_err(|_| IpcBenchError::Thread("the shm sender panicked".into()))?;
    let seconds = seconds?;
    sent?;
    Ok(gbps(floats * 4 * messages, seconds))
}

fn uds_bincode(floats: usize, messages: usize) -> Result<f64, IpcBenchError> {
    let (mut tx, mut rx) = UnixStream::pair()?;
    let config = bincode::config::standard().with_fixed_int_encoding();
    let sender = std::thread::spawn(move || -> Result<(), IpcBenchError> {
        let src = source(floats);
        // One buffer for every message, so the baseline pays for encoding, not for allocating.
        let mut bytes = vec![0u8; 8 + floats * size_of::<f32>()];
        for _ in 0..messages + 1 {
            let len = bincode::serde::encode_into_slice(&src, &mut bytes, config).expect("the buffer fits");
            tx.write_all(&(len as u64).to_le_bytes())?;
            tx.write_all(&bytes[..len])?;
        }
        Ok(())
    });
    let mut start = Instant::now();
    let mut checksum = 0.0f32;
    let mut buf = Vec::new();
    for i in 0..messages + 1 {
        let mut len = [0u8; 8];
        rx.read_exact(&mut len)?;
        buf.resize(u64::from_le_bytes(len) as usize, 0);
        rx.read_exact(&mut buf)?;
        let (values, _): (Vec<f32>, usize) =
            bincode::serde::decode_from_slice(&buf, config).map_err(|e| IpcBenchError::Thread(e.to_string()))?;
        checksum += touch(&values);
        if i == 0 {
            start = Instant::now();
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    std::hint::black_box(checksum);
    sender.join().map_err(|_| IpcBenchError::Thread("the socket sender panicked".into()))??;
    Ok(gbps(floats * 4 * messages, seconds))
}

/// Broadcasts the default teacher's weights `rounds` times to `actors` receiving threads.
fn weights(actors: usize, rounds: usize) -> Result<(usize, f64, f64), IpcBenchError> {
    in_scope("weights", |scope| weights_in(scope, actors, rounds))
}

fn weights_in(scope: &Scope, actors: usize, rounds: usize) -> Result<(usize, f64, f64), IpcBenchError> {
    let config = nets::TrainConfig::default();
    let device = Device::flex();
    let teacher = MlpActorCritic::init(&config, &device).map_err(|e| IpcBenchError::Thread(e.to_string()))?;
    let (rms, return_rms) = (RunningMeanStd::new(TEACHER_LEN), RunningMeanStd::new(1));
    let size = encode_weights(&snapshot(&teacher, &rms, &return_rms)?, PolicyId::default(), 0).1.len();
    let mut learner_link = IpcLearnerLink::connect(scope, size + 4096)?;
    let start_line = Arc::new(Barrier::new(actors + 1));
    let done = Arc::new(AtomicBool::new(false));
    let mut receivers = Vec::new();
    for id in 0..actors {
        let (scope, start_line, done, teacher) = (scope.clone(), start_line.clone(), done.clone(), teacher.clone());
        receivers.push(std::thread::spawn(move || -> Result<Vec<(u64, Instant, f64)>, IpcBenchError> {
            let mut link = IpcActorLink::connect(&scope, id as u32, 1)?;
            start_line.wait();
            let mut seen = Vec::new();
            let mut model = teacher;
            while !done.load(Ordering::Acquire) {
                match link.newest_weights()? {
                    Some(w) => {
                        let arrived = Instant::now();
                        let snapshot = w.snapshot.map_err(|e| IpcBenchError::Thread(e.to_string()))?;
                        let applying = Instant::now();
                        model = apply(model, &snapshot, TEACHER_LEN)?.model;
                        seen.push((w.header.policy_version, arrived, applying.elapsed().as_secs_f64()));
                        if w.header.flags & WEIGHTS_FINAL != 0 {
                            break;
                        }
                    }
                    None => std::hint::spin_loop(),
                }
            }
            Ok(seen)
        }));
    }
    start_line.wait();
    let mut sent = Vec::new();
    for round in 0..rounds {
        // Spaced out so each broadcast is measured on its own, not queued behind the last.
        std::thread::sleep(Duration::from_millis(20));
        let t0 = Instant::now();
        let snapshot = snapshot(&teacher.valid(), &rms, &return_rms)?;
        let flags = if round + 1 == rounds { WEIGHTS_FINAL } else { 0 };
        let (header, bytes) = encode_weights(&snapshot, PolicyId { generation: 0, version: round as u64 + 1 }, flags);
        learner_link.publish_weights(&header, &bytes)?;
        sent.push(t0);
    }
    std::thread::sleep(Duration::from_millis(100));
    done.store(true, Ordering::Release);
    let mut latest = vec![(0usize, None::<Instant>); rounds];
    let mut apply_s = Vec::new();
    for receiver in receivers {
        let seen = receiver.join().map_err(|_| IpcBenchError::Thread("a weights receiver panicked".into()))??;
        for (version, arrived, apply) in seen {
            let (count, last) = &mut latest[version as usize - 1];
            *count += 1;
            *last = Some(last.map_or(arrived, |t: Instant| t.max(arrived)));
            apply_s.push(apply);
        }
    }
    // A round counts only if every actor saw it (a newer one can overtake it: history 1).
    let broadcast_ms: Vec<f64> = latest
        .iter()
        .zip(&sent)
        .filter(|((count, _), _)| *count == actors)
        .filter_map(|((_, arrived), t0)| arrived.map(|a| (a - *t0).as_secs_f64() * 1e3))
        .collect();
    drop(learner_link);
    Ok((size, super::median(&broadcast_ms), super::median(&apply_s) * 1e3))
}

/// A free TCP port on this machine's loopback (the system's pick; free until someone takes it).
fn free_port() -> Result<u16, IpcBenchError> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

/// How long the receiver waits for the rest once the sender has finished.
const AFTER_THE_SENDER: Duration = Duration::from_secs(5);

/// How long the receiver waits for the next message (the first included, which waits for the
/// sender to connect) before it calls the transfer stalled.
const STALLED: Duration = Duration::from_secs(30);

/// Receives `messages + 1` rollout messages on `learner` and returns the rate from the first to
/// the last. `sender_done` says whether the sender has finished: when what is missing has not
/// arrived [`AFTER_THE_SENDER`] later, the messages were lost, and it says how many came.
fn receive_over_zenoh(
    learner: &mut NetLearnerLink,
    floats: usize,
    messages: usize,
    sender_done: &mut dyn FnMut() -> bool,
) -> Result<f64, IpcBenchError> {
    let expected = messages + 1;
    let mut received = 0;
    let mut start = Instant::now();
    let mut checksum = 0.0f32;
    let mut sender_finished: Option<Instant> = None;
    let mut last_message = Instant::now();
    while received < expected {
        if learner.wait(Duration::from_millis(100))? == link::Wake::Stop {
            return Err(IpcBenchError::Stopped { received, expected });
        }
        while let Some(chunk) = learner.receive_chunk()? {
            checksum += touch(chunk.payload());
            received += 1;
            last_message = Instant::now();
            if received == 1 {
                start = Instant::now();
            }
        }
        if last_message.elapsed() > STALLED {
            return Err(IpcBenchError::Stalled { received, expected });
        }
        if sender_finished.is_none() && sender_done() {
            sender_finished = Some(Instant::now());
        }
        if received < expected && sender_finished.is_some_and(|at| at.elapsed() > AFTER_THE_SENDER) {
            return Err(IpcBenchError::Lost { received, expected });
        }
    }
    std::hint::black_box(checksum);
    Ok(gbps(floats * 4 * messages, start.elapsed().as_secs_f64()))
}

/// `quadtrack bench zenoh-sender`: sends `messages + 1` rollout messages as actor 0 of `run`
/// through the router at `endpoint`, plain TCP.
pub fn send_over_zenoh(endpoint: &Endpoint, run: &str, floats: usize, messages: usize) -> Result<(), IpcBenchError> {
    send_through(&unsecured(endpoint)?, run, floats, messages)
}

/// Sends `messages + 1` rollout messages as actor 0 of `run` through `router`.
fn send_through(router: &Router, run: &str, floats: usize, messages: usize) -> Result<(), IpcBenchError> {
    let mut actor = NetActorLink::connect(router, run, 0, 1)?;
    let src = source(floats);
    for _ in 0..messages + 1 {
        let mut chunk = actor.loan_chunk(floats)?;
        chunk.payload_mut().copy_from_slice(&src);
        actor.send_chunk(chunk)?;
    }
    // The session is closed on drop; give the last messages time to leave first.
    std::thread::sleep(Duration::from_millis(500));
    Ok(())
}

/// The benchmark's router at `endpoint`, plain TCP.
fn unsecured(endpoint: &Endpoint) -> Result<Router, IpcBenchError> {
    Router::connecting(endpoint.clone(), None).map_err(|e| IpcBenchError::Thread(e.to_string()))
}

/// The router and learner of one measurement: a router on `endpoint` and the learner's client.
fn zenoh_receiver(endpoint: &Endpoint, run: &str) -> Result<(NetMonitor, NetLearnerLink), IpcBenchError> {
    secured_receiver(&unsecured(endpoint)?, run)
}

/// The same with `router` as given (secured or not).
fn secured_receiver(router: &Router, run: &str) -> Result<(NetMonitor, NetLearnerLink), IpcBenchError> {
    let monitor = NetMonitor::listen(router, run, |_| Err("a benchmark takes no hosts".into()))?;
    let learner = NetLearnerLink::connect(router, run)?;
    Ok((monitor, learner))
}

/// The rate over loopback, plain TCP or (with `certificates`, a directory to write them in)
/// QUIC.
fn zenoh_loopback(floats: usize, messages: usize, certificates: Option<&Path>) -> Result<f64, IpcBenchError> {
    let run = format!("bench-zenoh-{}", std::process::id());
    let bad = |e: String| IpcBenchError::Thread(e);
    let router = match certificates {
        None => {
            let port = free_port()?;
            unsecured(&format!("tcp/127.0.0.1:{port}").parse().map_err(|e| bad(format!("{e}")))?)?
        }
        Some(dir) => {
            let port = std::net::UdpSocket::bind("127.0.0.1:0")?.local_addr()?.port();
            let endpoint = format!("quic/127.0.0.1:{port}").parse().map_err(|e| bad(format!("{e}")))?;
            let security = Security::load(&loopback_certificates(dir)?).map_err(|e| bad(e.to_string()))?;
            Router::listening(endpoint, Some(security)).map_err(|e| bad(e.to_string()))?
        }
    };
    let (_router, mut learner) = secured_receiver(&router, &run)?;
    let sender = {
        let (router, run) = (router.from_same_machine(), run.clone());
        std::thread::spawn(move || send_through(&router, &run, floats, messages))
    };
    let received = receive_over_zenoh(&mut learner, floats, messages, &mut || sender.is_finished());
    if received.is_err() {
        // A sender blocked on a stalled link returns once the sessions it sends to are gone.
        drop(learner);
        drop(_router);
    }
    // The sender's own error, if it failed, says more than the messages it did not send.
    sender.join().map_err(|_| IpcBenchError::Thread("the zenoh sender panicked".into()))??;
    received
}

/// The rate from a sender process in another namespace across a veth pair, limited to `rate`.
fn zenoh_veth(floats: usize, messages: usize, rate: Option<&str>) -> Result<f64, IpcBenchError> {
    use crate::measure::netns::{End, Namespace, limit_rate, veth};
    let tag = format!("qtb{}", std::process::id() % 100_000);
    let ns = Namespace::create(&tag).map_err(IpcBenchError::Veth)?;
    let near = End { namespace: None, device: format!("{tag}h"), address: "192.0.2.9/30" };
    let far = End { namespace: Some(&ns), device: format!("{tag}n"), address: "192.0.2.10/30" };
    veth(&near, &far).map_err(IpcBenchError::Veth)?;
    // The sender's direction is the one that carries rollouts.
    limit_rate(Some(&ns), &far.device, rate).map_err(IpcBenchError::Veth)?;
    let run = format!("bench-zenoh-{}", std::process::id());
    let endpoint: Endpoint = "tcp/192.0.2.9:7448".parse().map_err(|e| IpcBenchError::Thread(format!("{e}")))?;
    let (_router, mut learner) = zenoh_receiver(&endpoint, &run)?;
    let exe = std::env::current_exe()?;
    let mut sender = ns
        .command(exe)
        .args(["bench", "zenoh-sender", "--connect", &endpoint.to_string(), "--run", &run])
        .args(["--floats", &floats.to_string(), "--messages", &messages.to_string()])
        .stdin(std::process::Stdio::null())
        .spawn()?;
    let received =
        receive_over_zenoh(&mut learner, floats, messages, &mut || sender.try_wait().is_ok_and(|s| s.is_some()));
    if received.is_err() {
        let _ = sender.kill();
    }
    let status = sender.wait()?;
    let rate = received?;
    if !status.success() {
        return Err(IpcBenchError::Veth(format!("the sender in namespace {tag} failed ({status})")));
    }
    Ok(rate)
}

/// Writes an authority, a certificate for 127.0.0.1 signed by it and its key into `dir`, with a
/// security file naming them (TLS only: the measurement is of the encryption), and returns the
/// file's path.
fn loopback_certificates(dir: &Path) -> Result<PathBuf, IpcBenchError> {
    use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, IsCa, KeyPair};
    let failed = |e: rcgen::Error| IpcBenchError::Thread(format!("making certificates: {e}"));
    std::fs::create_dir_all(dir)?;
    let mut authority = CertificateParams::new(Vec::<String>::new()).map_err(failed)?;
    authority.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    let issuer = CertifiedIssuer::self_signed(authority, KeyPair::generate().map_err(failed)?).map_err(failed)?;
    let key = KeyPair::generate().map_err(failed)?;
    let certificate = CertificateParams::new(vec!["127.0.0.1".to_string()])
        .map_err(failed)?
        .signed_by(&key, &issuer)
        .map_err(failed)?;
    std::fs::write(dir.join("ca.pem"), issuer.pem())?;
    std::fs::write(dir.join("host.pem"), certificate.pem())?;
    std::fs::write(dir.join("host.key"), key.serialize_pem())?;
    let file = dir.join("security.toml");
    std::fs::write(
        &file,
        "[tls]\nca_certificate = \"ca.pem\"\ncertificate = \"host.pem\"\nprivate_key = \"host.key\"\n",
    )?;
    Ok(file)
}

fn zenoh_figures(
    floats: usize,
    messages: usize,
    view: &crate::watch::console::View,
) -> Result<ZenohFigures, IpcBenchError> {
    // Fewer messages over the limited links: 1 Gbit/s moves a 4 MiB message in 34 ms.
    let limited = (messages / 10).max(10);
    let mut best = [0.0f64; 4];
    let mut quic = 0.0f64;
    let certificates = std::env::temp_dir().join(format!("quadtrack-bench-quic-{}", std::process::id()));
    let unavailable = crate::measure::netns::unavailable();
    let mut lost = Vec::new();
    // A measurement whose messages did not all arrive is counted and made again, up to twice.
    let mut measure = |what: &str, one: &mut dyn FnMut() -> Result<f64, IpcBenchError>| {
        for _ in 0..3 {
            match one() {
                Err(
                    e @ (IpcBenchError::Lost { received, expected } | IpcBenchError::Stalled { received, expected }),
                ) => {
                    view.println(&format!("zenoh {what}: {e}; measuring again"));
                    lost.push(LostMessages { measurement: what.into(), received, expected });
                }
                Err(e @ IpcBenchError::Stopped { .. }) => {
                    return Err(IpcBenchError::Thread(format!("zenoh {what}: {e}")));
                }
                rate => return rate,
            }
        }
        Err(IpcBenchError::Thread(format!("zenoh {what}: messages were lost or stalled three times over")))
    };
    for _ in 0..REPETITIONS {
        best[0] = best[0].max(measure("loopback", &mut || zenoh_loopback(floats, messages, None))?);
        view.advance();
        quic = quic.max(measure("loopback QUIC", &mut || zenoh_loopback(floats, messages, Some(&certificates)))?);
        view.advance();
        if unavailable.is_none() {
            best[1] = best[1].max(measure("veth", &mut || zenoh_veth(floats, messages, None))?);
            view.advance();
            best[2] = best[2].max(measure("veth 10gbit", &mut || zenoh_veth(floats, limited, Some("10gbit")))?);
            view.advance();
            best[3] = best[3].max(measure("veth 1gbit", &mut || zenoh_veth(floats, limited, Some("1gbit")))?);
            view.advance();
        }
    }
    let _ = std::fs::remove_dir_all(&certificates);
    let veth = |x: f64| unavailable.is_none().then_some(x);
    Ok(ZenohFigures {
        loopback_gbps: best[0],
        loopback_quic_gbps: quic,
        veth_gbps: veth(best[1]),
        veth_10gbit_gbps: veth(best[2]),
        veth_1gbit_gbps: veth(best[3]),
        veth_unavailable: unavailable,
        lost,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_that_never_come_are_reported_lost_with_the_counts_not_waited_for() {
        let port = free_port().unwrap();
        let endpoint: Endpoint = format!("tcp/127.0.0.1:{port}").parse().unwrap();
        let run = format!("bench-lost-{}", std::process::id());
        let (_router, mut learner) = zenoh_receiver(&endpoint, &run).unwrap();
        // The sender sends 4 messages where the receiver expects 11.
        let sender = {
            let (router, run) = (unsecured(&endpoint).unwrap(), run.clone());
            std::thread::spawn(move || send_through(&router, &run, 1024, 3))
        };
        let start = Instant::now();
        let outcome = receive_over_zenoh(&mut learner, 1024, 10, &mut || sender.is_finished());
        assert!(matches!(outcome, Err(IpcBenchError::Lost { received: 4, expected: 11 })), "{outcome:?}");
        assert!(start.elapsed() < AFTER_THE_SENDER + Duration::from_secs(20), "{:?}", start.elapsed());
        sender.join().unwrap().unwrap();
    }
}
