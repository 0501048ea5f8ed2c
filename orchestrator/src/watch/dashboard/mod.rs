//! The web dashboard: one page (`page.html`, drawn by its own small script) and the JSON
//! snapshot it polls, for a live run (`quadtrack train --dashboard`) or finished ones
//! (`quadtrack dashboard DIR...`). The snapshot is built from the run directories' files
//! (`curve.csv`, `throughput.csv`, the config, `run-info.json`) and, for a live run, the
//! orchestrator's view of its processes ([`LiveStatus`]); the server only reads.

mod experiment;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use anyhow::Context;
use serde::{Deserialize, Serialize};

use crate::tables::Table;
pub use experiment::{ExperimentSource, ExperimentView};

/// The page, served as it is: no build step, no third-party code.
const PAGE: &str = include_str!("page.html");

/// The most rows of a table a snapshot carries (more than a chart has points across).
const MAX_ROWS: usize = 800;

/// The address the dashboard listens on by default.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8600";

/// `--dashboard [ADDR]` and `--dashboard-public`, for the commands that serve a dashboard while
/// they run.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ServeArgs {
    /// Serve a live dashboard on this address (loopback; port 0 picks a free one).
    #[arg(long, num_args = 0..=1, default_missing_value = DEFAULT_ADDR)]
    pub dashboard: Option<String>,
    /// Let --dashboard listen on an address other machines can reach (it has no authentication).
    #[arg(long, requires = "dashboard")]
    pub dashboard_public: bool,
}

/// Why a dashboard address is refused.
#[derive(Debug, thiserror::Error)]
pub enum AddrError {
    /// Not an IP address and port.
    #[error("--dashboard {0:?}: not an address and port such as 127.0.0.1:8600")]
    Unparsable(String),
    /// Not a loopback address, and public serving was not asked for.
    #[error(
        "--dashboard {0}: not a loopback address; the dashboard has no authentication, so pass --dashboard-public to serve it to other machines"
    )]
    NotLoopback(SocketAddr),
}

/// The address to serve on: `addr` parsed, refused unless loopback or `public`.
pub fn parse_addr(addr: &str, public: bool) -> Result<SocketAddr, AddrError> {
    let parsed: SocketAddr = addr.parse().map_err(|_| AddrError::Unparsable(addr.to_string()))?;
    if !parsed.ip().is_loopback() && !public {
        return Err(AddrError::NotLoopback(parsed));
    }
    Ok(parsed)
}

/// What the launching orchestrator writes into a run directory for the dashboard and for
/// anyone reading the run later: what ran, where, since when.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunInfo {
    /// The run's iceoryx2 name.
    pub run: String,
    /// Teacher or student.
    pub stage: nets::Stage,
    /// Actor processes asked for.
    pub actors: usize,
    /// The machine, as benchmarks print it.
    pub machine: String,
    /// Seconds since the Unix epoch at the launch.
    pub started_unix_s: f64,
}

/// Seconds since the Unix epoch now.
pub fn unix_now_s() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// The file [`RunInfo`] is kept in.
pub const RUN_INFO: &str = "run-info.json";

impl RunInfo {
    /// Writes it into `dir`.
    pub fn save(&self, dir: &Path) -> anyhow::Result<()> {
        crate::files::write_json(&dir.join(RUN_INFO), self)
    }

    fn load(dir: &Path) -> Option<RunInfo> {
        serde_json::from_str(&std::fs::read_to_string(dir.join(RUN_INFO)).ok()?).ok()
    }
}

/// One process of a live run, as the process table shows it.
#[derive(Debug, Clone, Serialize)]
pub struct ProcessRow {
    /// "learner" or "actor N".
    pub label: String,
    /// Its process id.
    pub pid: u32,
    /// Its scheduling state from the kernel, or "exited".
    pub state: String,
    /// How often its slot was restarted.
    pub restarts: u32,
    /// Seconds since its last heartbeat (None before the first).
    pub heartbeat_age_s: Option<f64>,
    /// CPU use over the last second, percent of one core.
    pub cpu_percent: Option<f64>,
    /// Resident memory, MB.
    pub rss_mb: Option<f64>,
    /// Environment steps (an actor) or samples trained (the learner) by this process.
    pub work: u64,
    /// The policy version it last took up (an actor) or published (the learner).
    pub policy_version: u64,
}

/// The orchestrator's view of a live run, refreshed by its watch loop.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LiveStatus {
    /// The run's clock: seconds over its launches (`--resume`) and learner generations.
    pub elapsed_s: f64,
    /// The learner's environment step counter.
    pub global_step: u64,
    /// The steps the run trains for (None: unlimited, until stopped).
    pub budget_steps: Option<u64>,
    /// Environment steps per second over the last report interval, all actors.
    pub steps_per_s: f64,
    /// Seconds left at the rate of the run so far (None before any progress).
    pub eta_s: Option<f64>,
    /// Chunk counters of the run, over its learner generations: received (this launch), stale,
    /// rejected, missing.
    pub chunks: [u64; 4],
    /// Actor restarts and learner restarts so far.
    pub restarts: (u32, u32),
    /// Whether the run has ended (the page then stops polling).
    pub finished: bool,
    /// Every process, learner first.
    pub processes: Vec<ProcessRow>,
}

/// Shared between the run's watch loop (which writes) and the server (which reads).
pub type Live = Arc<Mutex<LiveStatus>>;

/// One run as the page draws it.
#[derive(Debug, Clone, Serialize)]
pub struct RunView {
    /// The run directory as given.
    pub dir: String,
    /// Its launch record, if it has one.
    pub info: Option<RunInfo>,
    /// Teacher or student: from the launch record, else from its checkpoint.
    pub stage: Option<nets::Stage>,
    /// The config's main fields as (name, value).
    pub config: Vec<(String, String)>,
    /// The steps its config trains for (None: unlimited, or no config found).
    pub budget_steps: Option<u64>,
    /// Whether its config trains until stopped.
    pub unlimited: bool,
    /// `curve.csv`, thinned.
    pub curve: Option<Table>,
    /// `throughput.csv`, thinned.
    pub throughput: Option<Table>,
    /// The live status, for the run being trained.
    pub live: Option<LiveStatus>,
    /// Faults a soak injected into it, from its `soak-report.json` (empty for other runs).
    pub events: Vec<RunEvent>,
}

/// Something that happened to a run at a point of its clock, marked on its charts.
#[derive(Debug, Clone, Serialize)]
pub struct RunEvent {
    /// The run's clock, seconds.
    pub run_wall_s: f64,
    /// What happened, as a person reads it ("fault: kill learner").
    pub kind: String,
}

/// The faults of a soak's report in `dir`, if it has one.
fn soak_faults(dir: &Path) -> Vec<RunEvent> {
    let Ok(text) = std::fs::read_to_string(dir.join("soak-report.json")) else { return Vec::new() };
    let Ok(report) = serde_json::from_str::<serde_json::Value>(&text) else { return Vec::new() };
    let faults = report["faults"].as_array().cloned().unwrap_or_default();
    // Serde's forms of the soak's enums: "learner" or {"actor": 1}; "kill" or {"stop": {"seconds": 3.0}}.
    let words = |v: &serde_json::Value| match v {
        serde_json::Value::String(name) => name.clone(),
        serde_json::Value::Object(map) => map
            .iter()
            .map(|(name, inner)| match inner {
                serde_json::Value::Object(fields) => {
                    let fields: Vec<String> = fields.iter().map(|(k, v)| format!("{v} {k}")).collect();
                    format!("{name} {}", fields.join(" "))
                }
                other => format!("{name} {other}"),
            })
            .collect::<Vec<_>>()
            .join(" "),
        other => other.to_string(),
    };
    faults
        .iter()
        .filter_map(|f| {
            let kind = format!("fault: {} {}", words(&f["kind"]), words(&f["target"]));
            Some(RunEvent { run_wall_s: f["at_s"].as_f64()?, kind })
        })
        .collect()
}

/// What the page polls: `/api/snapshot`.
#[derive(Debug, Clone, Serialize)]
pub struct Snapshot {
    /// Seconds since the Unix epoch when it was made.
    pub now_unix_s: f64,
    /// The runs shown (one for a live run; one or more overlaid for finished ones).
    pub runs: Vec<RunView>,
    /// The experiments shown.
    pub experiments: Vec<ExperimentView>,
}

/// What a dashboard shows: the run directories, and the live status of the first if it is
/// being trained.
#[derive(Debug, Clone)]
pub struct Source {
    /// The run directories.
    pub dirs: Vec<PathBuf>,
    /// The first run's live status.
    pub live: Option<Live>,
    /// The experiments.
    pub experiments: Vec<ExperimentSource>,
}

/// The config fields the page lists.
fn config_summary(config: &nets::TrainConfig, stage: Option<nets::Stage>) -> Vec<(String, String)> {
    let p = &config.ppo;
    let mut fields = vec![
        ("envs x steps".to_string(), format!("{} x {}", p.num_envs, p.num_steps)),
        (
            "total timesteps".into(),
            if config.budget_steps().is_some() { p.total_timesteps.to_string() } else { "unlimited".into() },
        ),
        ("learning rate".into(), p.learning_rate.to_string()),
        ("epochs x minibatches".into(), format!("{} x {}", p.update_epochs, p.num_minibatches)),
        ("gamma / lambda".into(), format!("{} / {}", p.gamma, p.gae_lambda)),
        ("clip / entropy".into(), format!("{} / {}", p.clip_coef, p.ent_coef)),
        ("seed".into(), config.run.seed.to_string()),
        ("max policy lag".into(), config.runtime.max_policy_lag.to_string()),
    ];
    if stage == Some(nets::Stage::Student) {
        let s = &config.student;
        fields.push(("student algorithm".into(), format!("{:?}", s.algorithm).to_lowercase()));
        fields.push(("eps start / end".into(), format!("{} / {}", s.eps_start, s.eps_end)));
    }
    fields
}

/// The config a run directory was trained with: the checkpoint's, else the one the runtime
/// handed its processes.
fn read_config(dir: &Path) -> Option<nets::TrainConfig> {
    learner::checkpoint::load_config(dir).ok().or_else(|| {
        let text = std::fs::read_to_string(dir.join("runtime-config.toml")).ok()?;
        toml::from_str(&text).ok()
    })
}

fn view(dir: &Path, live: Option<&Live>) -> RunView {
    let config = read_config(dir);
    let table = |name: &str| Table::read(&dir.join(name)).ok().map(|t| t.thinned(MAX_ROWS));
    let info = RunInfo::load(dir);
    let stage = info.as_ref().map(|i| i.stage).or_else(|| learner::checkpoint::load_stage(dir).ok());
    RunView {
        dir: dir.display().to_string(),
        info,
        stage,
        config: config.as_ref().map(|c| config_summary(c, stage)).unwrap_or_default(),
        budget_steps: config.as_ref().and_then(nets::TrainConfig::budget_steps),
        unlimited: config.as_ref().is_some_and(|c| c.budget_steps().is_none()),
        curve: table("curve.csv"),
        throughput: table(crate::watch::throughput::FILE),
        live: live.map(|l| l.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).clone()),
        events: soak_faults(dir),
    }
}

/// The snapshot of `source` now.
pub fn snapshot(source: &Source) -> Snapshot {
    let now_unix_s = unix_now_s();
    let runs =
        source.dirs.iter().enumerate().map(|(i, dir)| view(dir, source.live.as_ref().filter(|_| i == 0))).collect();
    let experiments = source.experiments.iter().map(|e| experiment::view(e, MAX_ROWS)).collect();
    Snapshot { now_unix_s, runs, experiments }
}

/// A dashboard being served; stops serving when dropped.
pub struct Dashboard {
    server: Arc<tiny_http::Server>,
    thread: Option<std::thread::JoinHandle<()>>,
    addr: SocketAddr,
}

impl Dashboard {
    /// Serves `source` on `addr` (port 0: any free port) from a thread of its own.
    pub fn serve(addr: SocketAddr, source: Source) -> anyhow::Result<Dashboard> {
        let server = Arc::new(
            tiny_http::Server::http(addr).map_err(|e| anyhow::anyhow!("cannot serve the dashboard on {addr}: {e}"))?,
        );
        let addr = server.server_addr().to_ip().context("the dashboard's server has no IP address")?;
        let serving = server.clone();
        let thread = std::thread::Builder::new()
            .name("dashboard".into())
            .spawn(move || {
                for request in serving.incoming_requests() {
                    respond(request, &source);
                }
            })
            .context("cannot start the dashboard's thread")?;
        Ok(Dashboard { server, thread: Some(thread), addr })
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The page's address.
    pub fn url(&self) -> String {
        format!("http://{}/", self.addr)
    }
}

impl Drop for Dashboard {
    fn drop(&mut self) {
        self.server.unblock();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn respond(request: tiny_http::Request, source: &Source) {
    let header =
        |value: &str| tiny_http::Header::from_bytes(&b"Content-Type"[..], value.as_bytes()).expect("a valid header");
    let no_store = tiny_http::Header::from_bytes(&b"Cache-Control"[..], &b"no-store"[..]).expect("a valid header");
    let path = request.url().split('?').next().unwrap_or("").to_string();
    let response = match (request.method(), path.as_str()) {
        (tiny_http::Method::Get, "/") => {
            tiny_http::Response::from_string(PAGE).with_header(header("text/html; charset=utf-8"))
        }
        (tiny_http::Method::Get, "/api/snapshot") => match serde_json::to_string(&snapshot(source)) {
            Ok(json) => tiny_http::Response::from_string(json).with_header(header("application/json")),
            Err(e) => {
                tiny_http::Response::from_string(format!("cannot encode the snapshot: {e}")).with_status_code(500)
            }
        },
        _ => tiny_http::Response::from_string("not found").with_status_code(404),
    };
    // A viewer that closed the connection needs no answer.
    let _ = request.respond(response.with_header(no_store));
}

/// Arguments of `quadtrack dashboard`.
#[derive(Debug, clap::Args)]
pub struct DashboardArgs {
    /// Run directories, whose curves are overlaid, or experiment directories (of `ARM-sSEED`
    /// runs, as `quadtrack experiment` writes them).
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// The address to serve on.
    #[arg(long, default_value = DEFAULT_ADDR)]
    pub addr: String,
    /// Allow an address other machines can reach (the dashboard has no authentication).
    #[arg(long)]
    pub dashboard_public: bool,
}

/// Runs `quadtrack dashboard`: serves the runs' files until Ctrl-C.
pub fn run(args: DashboardArgs) -> anyhow::Result<()> {
    let (mut dirs, mut experiments) = (Vec::new(), Vec::new());
    for dir in args.dirs {
        if dir.join("curve.csv").is_file() || dir.join(crate::watch::throughput::FILE).is_file() {
            dirs.push(dir);
        } else if let Some(experiment) = ExperimentSource::from_dir(&dir) {
            experiments.push(experiment);
        } else {
            anyhow::bail!(
                "{} is neither a run directory (no curve.csv or {}) nor an experiment's (no ARM-sSEED runs)",
                dir.display(),
                crate::watch::throughput::FILE
            );
        }
    }
    let addr = parse_addr(&args.addr, args.dashboard_public)?;
    let dashboard = Dashboard::serve(addr, Source { dirs, live: None, experiments })?;
    eprintln!("dashboard at {} (Ctrl-C stops)", dashboard.url());
    // The first question installs the handler of SIGINT and SIGTERM.
    while !link::ipc::stop_requested() {
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loopback_addresses_are_served_and_others_only_when_public() {
        for ok in ["127.0.0.1:8600", "127.0.0.1:0", "[::1]:8600"] {
            assert!(parse_addr(ok, false).is_ok(), "{ok}");
        }
        assert!(matches!(parse_addr("0.0.0.0:8600", false), Err(AddrError::NotLoopback(_))));
        assert!(matches!(parse_addr("192.0.2.7:80", false), Err(AddrError::NotLoopback(_))));
        assert!(parse_addr("0.0.0.0:8600", true).is_ok());
        for bad in ["localhost", "127.0.0.1", "127.0.0.1:99999", ""] {
            assert!(matches!(parse_addr(bad, true), Err(AddrError::Unparsable(_))), "{bad}");
        }
    }

    #[test]
    fn a_thinned_table_keeps_its_first_and_last_rows_and_at_most_the_count() {
        let table =
            |n: usize| Table { columns: vec!["x".into()], rows: (0..n).map(|i| vec![Some(i as f64)]).collect() };
        for (n, max) in [(10, 800), (801, 800), (5000, 800), (3, 2)] {
            let thinned = table(n).thinned(max);
            assert_eq!(thinned.rows.len(), n.min(max), "{n} rows to {max}");
            assert_eq!(thinned.rows.first(), Some(&vec![Some(0.0)]));
            assert_eq!(thinned.rows.last(), Some(&vec![Some((n - 1) as f64)]));
            let xs: Vec<f64> = thinned.rows.iter().map(|r| r[0].unwrap()).collect();
            assert!(xs.windows(2).all(|w| w[0] < w[1]), "in order, no row twice");
        }
    }
}
