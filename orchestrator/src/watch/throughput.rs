//! The runtime's throughput: measured from the processes' counters over one report interval,
//! printed as one line, written as TensorBoard scalars and as a row of `throughput.csv` (the
//! one place that file's columns are named; the dashboard reads it back through
//! [`crate::tables::Table`]).

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use link::wire::{ActorMetrics, LearnerMetrics};
use serde::Serialize;

/// Throughput figures of one report interval.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Throughput {
    /// Seconds since the start.
    pub wall_s: f64,
    /// Environment steps per second of each actor on the learner's machine, by actor id.
    pub actor_steps_per_s: Vec<f64>,
    /// Environment steps per second of each actor on another host, by actor id.
    pub remote_actor_steps_per_s: std::collections::BTreeMap<u32, f64>,
    /// The sum of the remote actors' rates.
    pub remote_steps_per_s: f64,
    /// Every actor's together, local and remote.
    pub total_steps_per_s: f64,
    /// Samples trained per second by the learner.
    pub learner_samples_per_s: f64,
    /// Updates per second.
    pub updates_per_s: f64,
    /// Policy lag of the chunks accepted in the interval: min, mean, max.
    pub lag: Option<(u64, f64, u64)>,
    /// Rollout payload received by the learner, MB/s.
    pub ipc_mb_per_s: f64,
    /// Share of the interval the learner waited for chunks.
    pub learner_wait_fraction: f64,
}

/// The counters at the start of a report interval, and the lag of the chunks accepted since.
#[derive(Debug, Clone)]
pub struct Interval {
    since: Instant,
    actor_steps: HashMap<u32, u64>,
    learner: LearnerMetrics,
    /// Lag of the chunks accepted so far: min, max, sum, count.
    lag: (u64, u64, u64, u64),
}

impl Interval {
    /// An interval starting now from these counters.
    pub fn start(actors: &HashMap<u32, ActorMetrics>, learner: LearnerMetrics) -> Interval {
        Interval {
            since: Instant::now(),
            actor_steps: actors.iter().map(|(&id, m)| (id, m.env_steps)).collect(),
            learner,
            lag: (u64::MAX, 0, 0, 0),
        }
    }

    /// Seconds since the interval started.
    pub fn elapsed_s(&self) -> f64 {
        self.since.elapsed().as_secs_f64()
    }

    /// Takes in the lag figures of one learner report.
    pub fn add_lag(&mut self, m: &LearnerMetrics) {
        if m.lag_count > 0 {
            self.lag.0 = self.lag.0.min(m.lag_min);
            self.lag.1 = self.lag.1.max(m.lag_max);
            self.lag.2 += m.lag_sum;
            self.lag.3 += m.lag_count;
        }
    }

    /// A learner process restarted: its counters start again from zero.
    pub fn learner_restarted(&mut self) {
        self.learner = LearnerMetrics::default();
    }

    /// The throughput of the local actors `0..actor_count`, of the remote ones (every other id
    /// heard from) and of the learner from the interval's start to these counters, at `run_s`
    /// into the run (a local actor not heard from counts 0).
    pub fn measure(
        &self,
        actors: &HashMap<u32, ActorMetrics>,
        actor_count: usize,
        learner: &LearnerMetrics,
        run_s: f64,
    ) -> Throughput {
        let dt = self.elapsed_s().max(1e-9);
        let rate = |id: u32| {
            let now = actors.get(&id).map_or(0, |m| m.env_steps);
            now.saturating_sub(self.actor_steps.get(&id).copied().unwrap_or(0)) as f64 / dt
        };
        let actor_steps_per_s: Vec<f64> = (0..actor_count as u32).map(rate).collect();
        let remote_actor_steps_per_s: std::collections::BTreeMap<u32, f64> =
            actors.keys().filter(|&&id| id as usize >= actor_count).map(|&id| (id, rate(id))).collect();
        let remote_steps_per_s = remote_actor_steps_per_s.values().sum::<f64>();
        let before = &self.learner;
        let lag = self.lag;
        Throughput {
            wall_s: run_s,
            total_steps_per_s: actor_steps_per_s.iter().sum::<f64>() + remote_steps_per_s,
            actor_steps_per_s,
            remote_actor_steps_per_s,
            remote_steps_per_s,
            learner_samples_per_s: learner.samples_trained.saturating_sub(before.samples_trained) as f64 / dt,
            updates_per_s: learner.updates.saturating_sub(before.updates) as f64 / dt,
            lag: (lag.3 > 0).then(|| (lag.0, lag.2 as f64 / lag.3 as f64, lag.1)),
            ipc_mb_per_s: learner.bytes_received.saturating_sub(before.bytes_received) as f64 / dt / 1e6,
            learner_wait_fraction: ((learner.wait_s - before.wait_s) / (learner.run_s - before.run_s).max(1e-9))
                .clamp(0.0, 1.0),
        }
    }
}

/// The throughput line the orchestrator prints every report interval.
pub fn line(t: &Throughput, learner: &LearnerMetrics) -> String {
    let per_actor: Vec<String> = t.actor_steps_per_s.iter().map(|s| format!("{:.0}", s)).collect();
    let lag = t.lag.map_or("n/a".into(), |(min, mean, max)| format!("{min}/{mean:.1}/{max}"));
    let ret = if learner.mean_return.is_nan() { "n/a".into() } else { format!("{:.2}", learner.mean_return) };
    format!(
        "[quadtrack] {:6.0} s | env steps/s {:.0} (actors {}) | learner {:.0} samples/s, {:.2} updates/s, v{}, waits {:.0}% | lag min/avg/max {lag} | IPC {:.1} MB/s | return {ret} | stale {} rejected {} missing {}",
        t.wall_s,
        t.total_steps_per_s,
        per_actor.join(" + "),
        t.learner_samples_per_s,
        t.updates_per_s,
        learner.policy_version,
        100.0 * t.learner_wait_fraction,
        t.ipc_mb_per_s,
        learner.chunks_stale,
        learner.chunks_rejected,
        learner.chunks_missing
    )
}

/// One throughput report as TensorBoard scalars at the learner's environment step.
pub fn write_events(
    events: &mut crate::watch::tensorboard::EventWriter,
    t: &Throughput,
    learner: &LearnerMetrics,
) -> std::io::Result<()> {
    let step = learner.global_step;
    let mut scalars = vec![
        ("perf/env_steps_per_s_all_actors", t.total_steps_per_s),
        ("perf/learner_samples_per_s", t.learner_samples_per_s),
        ("perf/updates_per_s", t.updates_per_s),
        ("perf/ipc_mb_per_s", t.ipc_mb_per_s),
        ("perf/learner_wait_fraction", t.learner_wait_fraction),
        ("chunks/stale", learner.chunks_stale as f64),
        ("chunks/rejected", learner.chunks_rejected as f64),
        ("chunks/missing", learner.chunks_missing as f64),
    ];
    if let Some((min, avg, max)) = t.lag {
        scalars.extend([("perf/lag_min", min as f64), ("perf/lag_avg", avg), ("perf/lag_max", max as f64)]);
    }
    for (tag, value) in scalars {
        events.scalar(tag, step, value)?;
    }
    events.flush()
}

/// The file name of the throughput log in a run directory.
pub const FILE: &str = "throughput.csv";

/// The columns of `throughput.csv` before the per-actor ones (`actor_ID_steps_per_s`).
/// `run_wall_s` is the run's clock, over learner restarts and `--resume`; the rates are over the
/// report interval; the chunk counters are cumulative over the run; `actor_restarts` counts this
/// launch's.
const COLUMNS: &str = "run_wall_s,global_step,env_steps_per_s,remote_env_steps_per_s,learner_samples_per_s,updates_per_s,ipc_mb_per_s,learner_wait_fraction,lag_min,lag_avg,lag_max,chunks_stale,chunks_rejected,chunks_missing,policy_version,learner_generation,actor_restarts";

/// `throughput.csv` of a run: a row per report interval, appended while the run goes.
pub struct ThroughputLog {
    file: std::fs::File,
    path: PathBuf,
    /// Seconds of earlier launches in the same file (a resumed run goes on from its last row).
    wall_offset_s: f64,
    /// The chunk counters (stale, rejected, missing) of earlier launches, which this launch's add to.
    earlier_chunks: [u64; 3],
}

/// Chunks the learner dropped as stale, rejected and found missing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ChunkCounts {
    /// Dropped as stale.
    pub stale: u64,
    /// Rejected as malformed.
    pub rejected: u64,
    /// Missing by sequence number.
    pub missing: u64,
}

impl ChunkCounts {
    /// The counts of one learner process.
    pub fn of(learner: &LearnerMetrics) -> ChunkCounts {
        ChunkCounts { stale: learner.chunks_stale, rejected: learner.chunks_rejected, missing: learner.chunks_missing }
    }

    /// The sum of both.
    pub fn plus(self, other: ChunkCounts) -> ChunkCounts {
        ChunkCounts {
            stale: self.stale + other.stale,
            rejected: self.rejected + other.rejected,
            missing: self.missing + other.missing,
        }
    }
}

impl ThroughputLog {
    /// Opens `dir/throughput.csv` for a run of `actors` actors: appended to if it has these
    /// columns (a resumed run), else started anew, an older file of other columns kept as
    /// `throughput.previous.csv`.
    pub fn open(dir: &Path, actors: usize) -> std::io::Result<ThroughputLog> {
        let path = dir.join(FILE);
        let header = Self::header(actors);
        let existing = std::fs::read_to_string(&path).unwrap_or_default();
        let (mut wall_offset_s, mut earlier_chunks) = (0.0, [0; 3]);
        if existing.lines().next() == Some(header.as_str()) {
            if let Some(last) = existing.lines().skip(1).last() {
                let cells: Vec<&str> = last.split(',').collect();
                let column = |name: &str| COLUMNS.split(',').position(|c| c == name).and_then(|i| cells.get(i));
                wall_offset_s = column("run_wall_s").and_then(|c| c.parse().ok()).unwrap_or(0.0);
                for (earlier, name) in
                    earlier_chunks.iter_mut().zip(["chunks_stale", "chunks_rejected", "chunks_missing"])
                {
                    *earlier = column(name).and_then(|c| c.parse().ok()).unwrap_or(0);
                }
            }
        } else {
            if !existing.is_empty() {
                std::fs::rename(&path, dir.join("throughput.previous.csv"))?;
            }
            std::fs::write(&path, format!("{header}\n"))?;
        }
        let file = std::fs::OpenOptions::new().append(true).open(&path)?;
        Ok(ThroughputLog { file, path, wall_offset_s, earlier_chunks })
    }

    /// The run's clock when this launch began: the seconds of earlier launches.
    pub fn earlier_s(&self) -> f64 {
        self.wall_offset_s
    }

    /// The chunk counts of the whole run, given this launch's (over its learner generations).
    pub fn run_chunks(&self, this_launch: ChunkCounts) -> ChunkCounts {
        let [stale, rejected, missing] = self.earlier_chunks;
        this_launch.plus(ChunkCounts { stale, rejected, missing })
    }

    fn header(actors: usize) -> String {
        let mut header = COLUMNS.to_string();
        for id in 0..actors {
            header += &format!(",actor_{id}_steps_per_s");
        }
        header
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one report; `chunks` are this launch's counts over its learner generations, and
    /// `actor_restarts` its actor restarts so far.
    pub fn append(
        &mut self,
        t: &Throughput,
        learner: &LearnerMetrics,
        chunks: ChunkCounts,
        actor_restarts: u32,
    ) -> std::io::Result<()> {
        use crate::tables::signless;
        let lag = |x: Option<f64>| x.map_or(String::new(), |v| v.to_string());
        let chunks = self.run_chunks(chunks);
        let mut row = format!(
            "{:.3},{},{:.1},{:.1},{:.1},{:.4},{:.3},{:.4},{},{},{},{},{},{},{},{},{actor_restarts}",
            t.wall_s + self.wall_offset_s,
            learner.global_step,
            signless(t.total_steps_per_s),
            signless(t.remote_steps_per_s),
            signless(t.learner_samples_per_s),
            signless(t.updates_per_s),
            signless(t.ipc_mb_per_s),
            signless(t.learner_wait_fraction),
            lag(t.lag.map(|l| l.0 as f64)),
            lag(t.lag.map(|l| signless(l.1))),
            lag(t.lag.map(|l| l.2 as f64)),
            chunks.stale,
            chunks.rejected,
            chunks.missing,
            learner.policy_version,
            learner.generation
        );
        for steps in &t.actor_steps_per_s {
            row += &format!(",{:.1}", signless(*steps));
        }
        writeln!(self.file, "{row}")
    }
}
