//! `quadtrack bench scaling`: throughput of the multi-process runtime against its actor count,
//! on the real environment. Collect-only (the learner receives and discards) with 1 and 2 actor
//! processes; full training with 1, 2 and 4. Each figure is the best of a few runs' steady
//! rates: steps between the learner's first and last update over the time between them.
//!
//! The training config is the default teacher's with the learning work per frame of CleanRL's
//! PPO (4 epochs x 8 minibatches), the setting of the Sample Factory figure it is compared with.
//! With `--stage student`: the default student (the teacher's config) with 1 and 2 actors, beside
//! the learner's bound measured in the same run (the CNN's training rate over the epochs).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use nets::{Stage, TrainConfig};
use plotters::prelude::*;
use serde::Serialize;

use super::{GoalRow, goal_rows, median};
use crate::machine::Machine;
use crate::run::launch::{LaunchOptions, launch};
use crate::watch::console::View;

/// Sample Factory 2.x on these 2 cores (APPO, CPU, the same 2 x 256 MLP, an almost free
/// 64-dimensional environment), as quoted by the issue: its best raw figure.
pub const SAMPLE_FACTORY_BEST_FRAMES_PER_S: f64 = 36_700.0;
/// Sample Factory doing CleanRL's learning work per frame (4 epochs x 8 minibatches).
pub const SAMPLE_FACTORY_CLEANRL_WORK_FRAMES_PER_S: f64 = 11_700.0;

/// The figures `quadtrack bench scaling` reports.
#[derive(Debug, Clone, Serialize)]
pub struct ScalingReport {
    /// Where it ran.
    pub machine: Machine,
    /// Environments in all (split over the actors) and steps per chunk.
    pub envs: usize,
    /// Steps per chunk.
    pub steps_per_chunk: usize,
    /// PPO epochs and minibatches per update in the training runs.
    pub epochs_x_minibatches: (usize, usize),
    /// Runs per figure; the best counts.
    pub repeats: usize,
    /// Collect-only environment steps per second, by actor count.
    pub collect_steps_per_s: BTreeMap<usize, f64>,
    /// Full training environment steps per second, by actor count.
    pub train_steps_per_s: BTreeMap<usize, f64>,
    /// Collect-only throughput of 2 actors over 1.
    pub collect_speedup_2_actors: f64,
    /// The best training figure over Sample Factory at the same learning work per frame.
    pub train_vs_sample_factory_same_work: f64,
    /// The best training figure over Sample Factory's best raw figure.
    pub train_vs_sample_factory_best: f64,
    /// Training with 2 actors with and without a live dashboard (`--dashboard`), if measured.
    pub dashboard: Option<DashboardCost>,
    /// Training with 2 actors at the config's share of the machine against plain actors.
    pub actor_share: ShareGain,
}

/// What the actors' share of the machine (`runtime.actor_nice`, `runtime.actor_threads`) buys:
/// 2-actor training runs with it and with plain actors (niceness 0, a thread per core each, as
/// rayon gives a process by default), alternating run by run.
#[derive(Debug, Clone, Serialize)]
pub struct ShareGain {
    /// The actors' niceness and threads in the runs with the share (0 threads: the cores shared
    /// among the actors).
    pub share: (i32, usize),
    /// Environment steps per second of each run with plain actors, in order.
    pub plain_steps_per_s: Vec<f64>,
    /// Of each run with the share, in order.
    pub shared_steps_per_s: Vec<f64>,
    /// The median with the share over the median with plain actors.
    pub median_ratio: f64,
}

/// A config whose actors run as plain processes: niceness 0 and a thread per core each.
fn with_plain_actors(config: &TrainConfig) -> TrainConfig {
    let mut plain = config.clone();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    (plain.runtime.actor_nice, plain.runtime.actor_threads) = (0, cores);
    plain
}

/// What a live dashboard costs the training loop: 2-actor training runs with and without one
/// (served, sampling the processes every second, and polled by a viewer every second as the
/// page polls), alternating run by run.
#[derive(Debug, Clone, Serialize)]
pub struct DashboardCost {
    /// Environment steps per second of each run without the dashboard, in order.
    pub without_steps_per_s: Vec<f64>,
    /// Of each run with it, in order.
    pub with_steps_per_s: Vec<f64>,
    /// The median with over the median without.
    pub median_ratio: f64,
    /// The best with over the best without.
    pub best_ratio: f64,
    /// Snapshots the viewer fetched over the runs with the dashboard.
    pub snapshots_served: u64,
}

/// Pairs of runs, without and with a dashboard, that `--dashboard` times (at least; more with
/// more `--repeats`): the cost is small beside this machine's run-to-run spread, so it takes
/// more runs than a best-of-3 to see.
const DASHBOARD_PAIRS: usize = 6;

impl ScalingReport {
    /// The table printed by the command.
    pub fn table(&self) -> String {
        let mut out = format!(
            "quadtrack bench scaling on {}\n{} envs in all, {} steps per chunk; training {} epochs x {} minibatches; best of {} runs\n\n",
            self.machine,
            self.envs,
            self.steps_per_chunk,
            self.epochs_x_minibatches.0,
            self.epochs_x_minibatches.1,
            self.repeats
        );
        out += &format!("{:<8} {:>18} {:>18}\n", "actors", "collect steps/s", "train steps/s");
        let counts: std::collections::BTreeSet<usize> =
            self.collect_steps_per_s.keys().chain(self.train_steps_per_s.keys()).copied().collect();
        for n in counts {
            let cell = |m: &BTreeMap<usize, f64>| m.get(&n).map_or("".into(), |x| super::fmt_rate(*x));
            out += &format!("{n:<8} {:>18} {:>18}\n", cell(&self.collect_steps_per_s), cell(&self.train_steps_per_s));
        }
        let rows: [GoalRow; 3] = [
            (
                "collect_speedup_2_actors",
                format!("{:.2}x", self.collect_speedup_2_actors),
                ">= 1.8x",
                self.collect_speedup_2_actors >= 1.8,
            ),
            (
                "train_vs_sample_factory_same_work",
                format!("{:.2}x", self.train_vs_sample_factory_same_work),
                ">= 2x (of 11.7k, quoted)",
                self.train_vs_sample_factory_same_work >= 2.0,
            ),
            (
                "train_vs_sample_factory_best",
                format!("{:.2}x", self.train_vs_sample_factory_best),
                "> 1x (of 36.7k, quoted)",
                self.train_vs_sample_factory_best > 1.0,
            ),
        ];
        out += "\n";
        out += &goal_rows(&rows);
        let share = &self.actor_share;
        let rates = |r: &[f64]| r.iter().map(|x| super::fmt_rate(*x)).collect::<Vec<_>>().join(", ");
        out += &format!(
            "\ntraining with 2 actors, alternating runs: plain actors (niceness 0, a thread per core) {} steps/s (median {}), actors at niceness {} with {}: {} (median {}): {:.2}x\n",
            rates(&share.plain_steps_per_s),
            super::fmt_rate(median(&share.plain_steps_per_s)),
            share.share.0,
            threads_in_words(share.share.1),
            rates(&share.shared_steps_per_s),
            super::fmt_rate(median(&share.shared_steps_per_s)),
            share.median_ratio
        );
        if let Some(d) = &self.dashboard {
            out += &format!(
                "\ntraining with 2 actors, alternating runs: without the dashboard {} steps/s (median {}), with it {} (median {}); {} snapshots served\n",
                rates(&d.without_steps_per_s),
                super::fmt_rate(median(&d.without_steps_per_s)),
                rates(&d.with_steps_per_s),
                super::fmt_rate(median(&d.with_steps_per_s)),
                d.snapshots_served
            );
            out += &goal_rows(&[
                (
                    "dashboard_median_with_over_without",
                    format!("{:.3}", d.median_ratio),
                    ">= 0.97 (within noise)",
                    d.median_ratio >= 0.97,
                ),
                ("dashboard_best_with_over_without", format!("{:.3}", d.best_ratio), "", true),
            ]);
        }
        out
    }
}

/// The steady rate of a run from its `curve.csv`: steps over time between the first and last update.
pub(crate) fn steady_rate(curve: &Path) -> anyhow::Result<f64> {
    let text = std::fs::read_to_string(curve).with_context(|| format!("cannot read {}", curve.display()))?;
    let rows: Vec<(f64, f64)> = text
        .lines()
        .skip(1)
        .filter_map(|line| {
            let mut fields = line.split(',');
            let (_, step, wall) = (fields.next()?, fields.next()?.parse().ok()?, fields.next()?.parse().ok()?);
            Some((step, wall))
        })
        .collect();
    anyhow::ensure!(rows.len() >= 3, "{} has too few updates to time", curve.display());
    let (first, last) = (rows[0], rows[rows.len() - 1]);
    Ok((last.0 - first.0) / (last.1 - first.1).max(1e-9))
}

/// What one benchmark run measured.
#[derive(Debug, Clone, Copy)]
struct RunFigures {
    /// The steady rate, environment steps per second.
    rate: f64,
    /// Chunks dropped as stale over chunks the learner received or dropped.
    stale_fraction: f64,
    /// Snapshots a viewer fetched from the run's dashboard (0 without one).
    snapshots_served: u64,
}

/// One benchmark run: its stage, actors, whether it only collects, and whether a dashboard of it
/// is served and polled.
#[derive(Debug, Clone, Copy)]
struct RunKind<'a> {
    stage: Stage,
    teacher: Option<&'a Path>,
    actors: usize,
    collect_only: bool,
    dashboard: bool,
    /// What else sets the run apart, in words (its directory takes them with dashes), or "".
    label: &'static str,
}

impl RunKind<'_> {
    fn teacher(actors: usize, collect_only: bool) -> RunKind<'static> {
        RunKind { stage: Stage::Teacher, teacher: None, actors, collect_only, dashboard: false, label: "" }
    }
}

fn one_run_of(config: &TrainConfig, kind: RunKind<'_>, dir: &Path, view: &View) -> anyhow::Result<RunFigures> {
    let RunKind { stage, teacher, actors, collect_only, dashboard, label } = kind;
    let what = if collect_only { "collect" } else { "train" };
    let and = match (dashboard, label) {
        (true, _) => " and a dashboard".to_string(),
        (false, "") => String::new(),
        (false, label) => format!(", {label}"),
    };
    view.set_status(&[format!("{stage} {what} with {actors} actors{and}")]);
    let suffix = match (dashboard, label) {
        (true, _) => "-dashboard".to_string(),
        (false, "") => String::new(),
        (false, label) => format!("-{}", label.replace(' ', "-")),
    };
    let out = dir.join(format!("{stage}-{what}-{actors}{suffix}"));
    let _ = std::fs::remove_dir_all(&out);
    let options = LaunchOptions {
        run: format!("bench-scaling-{}-{actors}-{}", u8::from(collect_only), std::process::id()),
        exe: std::env::current_exe().context("cannot find this executable")?,
        out: out.clone(),
        actors,
        resume: false,
        report_every: std::time::Duration::from_secs(3600),
        display: crate::watch::console::Display::Quiet,
        live: dashboard.then(crate::watch::dashboard::Live::default),
        listen: None,
        remote_actors: 0,
        collect_only,
        stage,
        teacher: teacher.map(Path::to_path_buf),
    };
    let served = match &options.live {
        Some(live) => {
            let source = crate::watch::dashboard::Source {
                dirs: vec![out.clone()],
                live: Some(live.clone()),
                experiments: Vec::new(),
            };
            let dashboard = crate::watch::dashboard::Dashboard::serve("127.0.0.1:0".parse()?, source)?;
            Some(Viewer::start(dashboard))
        }
        None => None,
    };
    let report = launch(config, &options)?;
    let snapshots_served = served.map_or(0, Viewer::stop);
    let rate = steady_rate(&out.join("curve.csv"))?;
    let learner = report.learner.unwrap_or_default();
    let stale_fraction = learner.chunks_stale as f64 / (learner.chunks_received + learner.chunks_stale).max(1) as f64;
    view.println(&format!(
        "{stage} {what} with {actors} actors{and}: {rate:.0} env steps/s, {:.1}% of chunks stale",
        100.0 * stale_fraction
    ));
    view.advance();
    Ok(RunFigures { rate, stale_fraction, snapshots_served })
}

/// A dashboard being served and a viewer fetching its snapshot every second, as the page does.
struct Viewer {
    dashboard: crate::watch::dashboard::Dashboard,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<u64>,
}

impl Viewer {
    fn start(dashboard: crate::watch::dashboard::Dashboard) -> Viewer {
        use std::io::{Read, Write};
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (addr, stopping) = (dashboard.addr(), stop.clone());
        let thread = std::thread::spawn(move || {
            let mut served = 0;
            while !stopping.load(std::sync::atomic::Ordering::Relaxed) {
                if let Ok(mut stream) = std::net::TcpStream::connect(addr) {
                    let request = "GET /api/snapshot HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n";
                    let mut body = Vec::new();
                    if stream.write_all(request.as_bytes()).is_ok() && stream.read_to_end(&mut body).is_ok() {
                        served += u64::from(body.starts_with(b"HTTP/1.1 200"));
                    }
                }
                std::thread::sleep(std::time::Duration::from_secs(1));
            }
            served
        });
        Viewer { dashboard, stop, thread }
    }

    /// Stops the viewer and the dashboard; the snapshots it was served.
    fn stop(self) -> u64 {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let served = self.thread.join().unwrap_or(0);
        drop(self.dashboard);
        served
    }
}

/// Runs the measurements: `updates` updates per run (fewer with `quick`), the best of `repeats`
/// runs per figure; run directories go under `dir`.
pub fn run(
    updates: usize,
    repeats: usize,
    quick: bool,
    dir: &Path,
    plot: Option<&Path>,
    dashboard: bool,
) -> anyhow::Result<ScalingReport> {
    let mut config = TrainConfig::default();
    config.ppo.update_epochs = 4;
    config.ppo.num_minibatches = 8;
    config.run.log_every = usize::MAX;
    let updates = if quick { updates.min(6) } else { updates };
    config.ppo.total_timesteps = (updates * config.batch_size()) as u64;
    let mut collect = BTreeMap::new();
    let mut train = BTreeMap::new();
    // Collecting is about ten times faster than training: ten times the updates give it as long to settle.
    let mut collect_config = config.clone();
    collect_config.ppo.total_timesteps *= 10;
    // Each figure is the best of `repeats` runs, as in `bench sim`: on a shared VM a slow run
    // says more about the neighbours than about the runtime.
    let repeats = repeats.max(1);
    let pairs = if dashboard { repeats.max(DASHBOARD_PAIRS) } else { 0 };
    let runs = repeats * 7 + 2 * pairs;
    let view = View::new("bench scaling", runs as u64, "runs", 1);
    let best = |config: &TrainConfig, actors: usize, collect_only: bool| -> anyhow::Result<f64> {
        let mut rate: f64 = 0.0;
        for _ in 0..repeats {
            rate = rate.max(one_run_of(config, RunKind::teacher(actors, collect_only), dir, &view)?.rate);
        }
        Ok(rate)
    };
    for actors in [1, 2] {
        collect.insert(actors, best(&collect_config, actors, true)?);
    }
    for actors in [1, 2, 4] {
        train.insert(actors, best(&config, actors, false)?);
    }
    // Plain actors and the config's share alternate, as without and with the dashboard do
    // below, so a slow spell of the machine lowers both.
    let plain_config = with_plain_actors(&config);
    let (mut plain_rates, mut shared_rates) = (Vec::new(), Vec::new());
    for _ in 0..repeats {
        plain_rates.push(
            one_run_of(&plain_config, RunKind { label: "plain actors", ..RunKind::teacher(2, false) }, dir, &view)?
                .rate,
        );
        shared_rates.push(one_run_of(&config, RunKind::teacher(2, false), dir, &view)?.rate);
    }
    let actor_share = ShareGain {
        share: (config.runtime.actor_nice, config.runtime.actor_threads),
        median_ratio: median(&shared_rates) / median(&plain_rates),
        plain_steps_per_s: plain_rates,
        shared_steps_per_s: shared_rates,
    };
    // Without and with alternate, so a slow spell of the machine lowers both.
    let dashboard = if dashboard {
        let (mut without, mut with, mut snapshots_served) = (Vec::new(), Vec::new(), 0);
        for _ in 0..pairs {
            without.push(one_run_of(&config, RunKind::teacher(2, false), dir, &view)?.rate);
            let figures = one_run_of(&config, RunKind { dashboard: true, ..RunKind::teacher(2, false) }, dir, &view)?;
            with.push(figures.rate);
            snapshots_served += figures.snapshots_served;
        }
        let best = |rates: &[f64]| rates.iter().copied().fold(0.0, f64::max);
        Some(DashboardCost {
            median_ratio: median(&with) / median(&without),
            best_ratio: best(&with) / best(&without),
            without_steps_per_s: without,
            with_steps_per_s: with,
            snapshots_served,
        })
    } else {
        None
    };
    let best_train = train.values().copied().fold(0.0, f64::max);
    let report = ScalingReport {
        machine: Machine::current(),
        envs: config.ppo.num_envs,
        steps_per_chunk: config.ppo.num_steps,
        epochs_x_minibatches: (config.ppo.update_epochs, config.ppo.num_minibatches),
        repeats,
        collect_speedup_2_actors: collect[&2] / collect[&1],
        train_vs_sample_factory_same_work: best_train / SAMPLE_FACTORY_CLEANRL_WORK_FRAMES_PER_S,
        train_vs_sample_factory_best: best_train / SAMPLE_FACTORY_BEST_FRAMES_PER_S,
        collect_steps_per_s: collect,
        train_steps_per_s: train,
        dashboard,
        actor_share,
    };
    if let Some(path) = plot {
        draw(&report, path)?;
    }
    Ok(report)
}

fn draw(report: &ScalingReport, path: &Path) -> anyhow::Result<()> {
    crate::fonts::register_font()?;
    let root = BitMapBackend::new(path, (800, 500)).into_drawing_area();
    let fail = |e: DrawingAreaErrorKind<_>| anyhow::anyhow!("cannot draw {}: {e:?}", path.display());
    root.fill(&WHITE).map_err(fail)?;
    let y_max = report
        .collect_steps_per_s
        .values()
        .chain(report.train_steps_per_s.values())
        .copied()
        .fold(SAMPLE_FACTORY_BEST_FRAMES_PER_S, f64::max)
        * 1.1;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("env steps/s against actor processes ({} cores)", report.machine.cores), ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(64)
        .build_cartesian_2d(0.5f64..4.5f64, 0.0..y_max)
        .map_err(fail)?;
    chart
        .configure_mesh()
        .x_desc("actor processes")
        .y_desc("environment steps per second")
        .x_labels(4)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| format!("{:.0}k", y / 1e3))
        .draw()
        .map_err(fail)?;
    let series = [
        ("collect only", &report.collect_steps_per_s, BLUE),
        ("training (4 epochs x 8 minibatches)", &report.train_steps_per_s, RED),
    ];
    for (label, points, color) in series {
        let line: Vec<(f64, f64)> = points.iter().map(|(&n, &r)| (n as f64, r)).collect();
        chart
            .draw_series(LineSeries::new(line.clone(), color.stroke_width(2)))
            .map_err(fail)?
            .label(label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
        chart.draw_series(line.iter().map(|&p| Circle::new(p, 4, color.filled()))).map_err(fail)?;
    }
    for (label, y, color) in [
        ("Sample Factory best raw (quoted)", SAMPLE_FACTORY_BEST_FRAMES_PER_S, BLACK),
        ("Sample Factory, CleanRL work (quoted)", SAMPLE_FACTORY_CLEANRL_WORK_FRAMES_PER_S, RGBColor(120, 120, 120)),
    ] {
        chart
            .draw_series(LineSeries::new([(0.5, y), (4.5, y)], color.stroke_width(1)))
            .map_err(fail)?
            .label(label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(1)));
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(fail)?;
    root.present().map_err(fail)?;
    eprintln!("wrote {}", path.display());
    Ok(())
}

/// The figures of `quadtrack bench scaling --stage student`.
#[derive(Debug, Clone, Serialize)]
pub struct StudentScalingReport {
    /// Where it ran.
    pub machine: Machine,
    /// The teacher the student learns from.
    pub teacher: PathBuf,
    /// Environments in all (split over the actors).
    pub envs: usize,
    /// Steps per chunk.
    pub steps_per_chunk: usize,
    /// PPO epochs and minibatches per update.
    pub epochs_x_minibatches: (usize, usize),
    /// The actor processes' niceness and threads (`runtime.actor_nice`, `runtime.actor_threads`).
    pub actor_share: (i32, usize),
    /// Rounds of runs; the best of each figure counts.
    pub repeats: usize,
    /// The learner alone, the median of its measurements: training samples per second of the
    /// student network on this machine's threads, at the run's minibatch size, divided by the
    /// epochs: the most env steps per second a learner that did nothing else could train on.
    pub learner_bound_steps_per_s: f64,
    /// Collect-only environment steps per second, by actor count.
    pub collect_steps_per_s: BTreeMap<usize, f64>,
    /// Full training environment steps per second, by actor count.
    pub train_steps_per_s: BTreeMap<usize, f64>,
    /// Share of the chunks dropped as stale in the training run counted, by actor count.
    pub train_stale_fraction: BTreeMap<usize, f64>,
    /// Training with 2 actors that run as plain processes (niceness 0, one thread per core),
    /// the baseline of the actors' share; None when the config's share is that already.
    pub plain_actors_train_steps_per_s: Option<f64>,
    /// Each round's figures, in order.
    pub rounds: Vec<StudentRound>,
    /// The median over the rounds of each round's best training figure over the learner's
    /// bound around it.
    pub train_over_bound: f64,
    /// The same of the plain actors' training, when measured.
    pub plain_actors_over_bound: Option<f64>,
    /// The share of the machine's CPU time that its hypervisor gave to other guests over the
    /// whole benchmark (steal): the larger, the less its figures say about this machine.
    pub stolen_share: f64,
}

/// One round of the student benchmark: the learner's bound, then each run followed by the
/// bound again.
#[derive(Debug, Clone, Serialize)]
pub struct StudentRound {
    /// The learner's bound, measured before the first training run and after each.
    pub learner_bound_steps_per_s: Vec<f64>,
    /// Training env steps per second, by actor count.
    pub train_steps_per_s: BTreeMap<usize, f64>,
    /// Each of those over the mean of the bounds measured before and after it.
    pub train_over_bound: BTreeMap<usize, f64>,
    /// Training with 2 plain actors, when measured.
    pub plain_actors_train_steps_per_s: Option<f64>,
    /// That over the bounds around it.
    pub plain_actors_over_bound: Option<f64>,
    /// The share of CPU time stolen during the round.
    pub stolen_share: f64,
}

impl StudentScalingReport {
    /// The table printed by the command.
    pub fn table(&self) -> String {
        let mut out = format!(
            "quadtrack bench scaling --stage student on {}
teacher {}; {} envs in all, {} steps per chunk; {} epochs x {} minibatches; actors at niceness {} with {}; {} rounds (collect and train: the best of them); {:.0}% of the CPU time stolen by the hypervisor

",
            self.machine,
            self.teacher.display(),
            self.envs,
            self.steps_per_chunk,
            self.epochs_x_minibatches.0,
            self.epochs_x_minibatches.1,
            self.actor_share.0,
            threads_in_words(self.actor_share.1),
            self.repeats,
            100.0 * self.stolen_share
        );
        out += &format!("{:<8} {:>18} {:>18} {:>12}\n", "actors", "collect steps/s", "train steps/s", "stale");
        for (n, train) in &self.train_steps_per_s {
            let collect = self.collect_steps_per_s.get(n).map_or(String::new(), |x| super::fmt_rate(*x));
            let stale = self.train_stale_fraction.get(n).map_or(String::new(), |x| format!("{:.1}%", 100.0 * x));
            out += &format!("{n:<8} {collect:>18} {:>18} {stale:>12}\n", super::fmt_rate(*train));
        }
        if let Some(plain) = self.plain_actors_train_steps_per_s {
            out += &format!(
                "{:<8} {:>18} {:>18}   (plain actors: niceness 0, a thread per core)\n",
                2,
                "",
                super::fmt_rate(plain)
            );
        }
        out += "\nround  bounds (env steps/s, before and after each run)  train 1 / 2 / 2 plain actors  over the bounds around them  stolen\n";
        for (i, round) in self.rounds.iter().enumerate() {
            let list = |xs: &mut dyn Iterator<Item = String>| xs.collect::<Vec<_>>().join(" / ");
            let bounds = list(&mut round.learner_bound_steps_per_s.iter().map(|x| super::fmt_rate(*x)));
            let plain = round.plain_actors_train_steps_per_s.iter().copied();
            let trains = list(&mut round.train_steps_per_s.values().copied().chain(plain).map(super::fmt_rate));
            let plain = round.plain_actors_over_bound.iter().copied();
            let ratios = list(&mut round.train_over_bound.values().copied().chain(plain).map(|x| format!("{x:.2}")));
            out += &format!(
                "{:<6} {bounds:>48}  {trains:>28}  {ratios:>27}  {:>5.0}%\n",
                i + 1,
                100.0 * round.stolen_share
            );
        }
        let rows: [GoalRow; 2] = [
            ("learner_bound_steps_per_s", super::fmt_rate(self.learner_bound_steps_per_s), "baseline", true),
            (
                "train_over_learner_bound",
                format!("{:.2}x", self.train_over_bound),
                ">= 0.8x",
                self.train_over_bound >= 0.8,
            ),
        ];
        if let Some(plain) = self.plain_actors_over_bound {
            out += &format!("plain actors' training over the bound: {plain:.2}x (median over the rounds)\n");
        }
        out + "\n" + &goal_rows(&rows)
    }
}

fn threads_in_words(threads: usize) -> String {
    if threads == 0 { "the cores shared among them".into() } else { format!("{threads} threads") }
}

/// The student's measurements, in `repeats` rounds: the learner's bound, then collect-only and
/// training runs with 1 and 2 actors of the default student config (the teacher's), `updates`
/// updates each, and, when the config's actors do not run as plain processes, training with 2
/// plain ones. The bound is measured before each training run and after it, and each run is
/// held against the two: on a machine whose speed drifts (a virtual machine's steal) a ratio of
/// figures measured minutes apart says more about the drift than about the runtime.
pub fn run_student(
    updates: usize,
    repeats: usize,
    quick: bool,
    dir: &Path,
    teacher: &Path,
) -> anyhow::Result<StudentScalingReport> {
    let mut config = crate::run::process::student_config_of(teacher)?;
    config.run.log_every = usize::MAX;
    // The evaluation during training would pause the learner inside the measured window.
    config.run.eval_every = 0;
    let updates = if quick { updates.min(6) } else { updates };
    config.ppo.total_timesteps = (updates * config.batch_size()) as u64;
    let plain = Some(with_plain_actors(&config)).filter(|plain| *plain != config);
    let minibatch = config.batch_size() / config.ppo.num_minibatches;
    let camera = [config.sim.camera.height_px as usize, config.sim.camera.width_px as usize];
    let budget = std::time::Duration::from_millis(if quick { 100 } else { 1500 });
    let repeats = repeats.max(1);
    let runs_per_round = 4 + usize::from(plain.is_some());
    let view = View::new("bench scaling", (runs_per_round * repeats) as u64, "runs", 1);
    let kind = |actors: usize, collect_only: bool, label: &'static str| RunKind {
        stage: Stage::Student,
        teacher: Some(teacher),
        actors,
        collect_only,
        dashboard: false,
        label,
    };
    let measure_bound = || {
        let samples_per_s = super::learner::student_train_rate(&config.model.student, camera, minibatch, budget);
        let bound = samples_per_s / config.ppo.update_epochs as f64;
        view.println(&format!(
            "learner alone: {samples_per_s:.0} samples/s at minibatch {minibatch}, {bound:.0} env steps/s"
        ));
        bound
    };
    let (mut collect, mut best_train) = (BTreeMap::<usize, f64>::new(), BTreeMap::<usize, RunFigures>::new());
    let (mut rounds, mut best_plain) = (Vec::new(), None::<f64>);
    let started = crate::watch::procfs::CpuTimes::now();
    for _ in 0..repeats {
        let round_start = crate::watch::procfs::CpuTimes::now();
        // The bound is measured before every training run and after the last, and each run is
        // held against the mean of the two measurements around it.
        let mut bounds = vec![measure_bound()];
        let (mut train, mut over_bound) = (BTreeMap::new(), BTreeMap::new());
        for actors in [1, 2] {
            let collected = one_run_of(&config, kind(actors, true, ""), dir, &view)?.rate;
            let best = collect.entry(actors).or_insert(0.0);
            *best = best.max(collected);
            let figures = one_run_of(&config, kind(actors, false, ""), dir, &view)?;
            bounds.push(measure_bound());
            over_bound.insert(actors, figures.rate / mean_of_last_two(&bounds));
            train.insert(actors, figures.rate);
            if best_train.get(&actors).is_none_or(|b| figures.rate > b.rate) {
                best_train.insert(actors, figures);
            }
        }
        let plain_figures = match &plain {
            Some(plain) => {
                let rate = one_run_of(plain, kind(2, false, "plain actors"), dir, &view)?.rate;
                bounds.push(measure_bound());
                Some((rate, rate / mean_of_last_two(&bounds)))
            }
            None => None,
        };
        best_plain = plain_figures.map(|(x, _)| best_plain.map_or(x, |b| b.max(x)));
        rounds.push(StudentRound {
            learner_bound_steps_per_s: bounds,
            train_steps_per_s: train,
            train_over_bound: over_bound,
            plain_actors_train_steps_per_s: plain_figures.map(|(rate, _)| rate),
            plain_actors_over_bound: plain_figures.map(|(_, ratio)| ratio),
            stolen_share: stolen_since(round_start),
        });
    }
    let all_bounds: Vec<f64> = rounds.iter().flat_map(|r| r.learner_bound_steps_per_s.iter().copied()).collect();
    let best_ratios: Vec<f64> =
        rounds.iter().map(|r| r.train_over_bound.values().copied().fold(0.0, f64::max)).collect();
    let plain_ratios: Vec<f64> = rounds.iter().filter_map(|r| r.plain_actors_over_bound).collect();
    Ok(StudentScalingReport {
        machine: Machine::current(),
        teacher: teacher.to_path_buf(),
        envs: config.ppo.num_envs,
        steps_per_chunk: config.ppo.num_steps,
        epochs_x_minibatches: (config.ppo.update_epochs, config.ppo.num_minibatches),
        actor_share: (config.runtime.actor_nice, config.runtime.actor_threads),
        repeats,
        learner_bound_steps_per_s: median(&all_bounds),
        collect_steps_per_s: collect,
        train_steps_per_s: best_train.iter().map(|(&n, f)| (n, f.rate)).collect(),
        train_stale_fraction: best_train.iter().map(|(&n, f)| (n, f.stale_fraction)).collect(),
        plain_actors_train_steps_per_s: best_plain,
        rounds,
        train_over_bound: median(&best_ratios),
        plain_actors_over_bound: (!plain_ratios.is_empty()).then(|| median(&plain_ratios)),
        stolen_share: stolen_since(started),
    })
}

/// The mean of the last two of `values`.
fn mean_of_last_two(values: &[f64]) -> f64 {
    values[values.len().saturating_sub(2)..].iter().sum::<f64>() / values.len().min(2) as f64
}

/// The share of CPU time stolen since `start` (0 without `/proc/stat`).
pub(crate) fn stolen_since(start: Option<crate::watch::procfs::CpuTimes>) -> f64 {
    match (start, crate::watch::procfs::CpuTimes::now()) {
        (Some(start), Some(now)) => now.stolen_share_since(&start),
        _ => 0.0,
    }
}

/// Where `bench scaling` keeps its run directories by default.
pub fn default_dir() -> PathBuf {
    std::env::temp_dir().join("quadtrack-bench-scaling")
}
