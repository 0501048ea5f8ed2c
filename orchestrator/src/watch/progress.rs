//! Progress of a training run, for either stage and either trainer: a log line per update on
//! stderr and a row per update in `curve.csv` (with the policy's own evaluation every
//! `run.eval_every` updates), the same scalars as TensorBoard events in `tb/`, and periodic
//! checkpoints.

use std::fs::File;
use std::io::Write;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

use actor::ActorError;
use actor::eval::EvalReport;
use learner::UpdateLog;
use learner::checkpoint::CheckpointError;
use link::log_line;
use nets::TrainConfig;

use crate::watch::console::{Display, View};

/// Why progress could not be recorded.
#[derive(Debug, thiserror::Error)]
pub enum ProgressError {
    /// The run directory or the curve file could not be written.
    #[error("{path}: {error}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// What the OS said.
        error: std::io::Error,
    },
    /// A periodic checkpoint could not be saved.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The evaluation of the policy alone failed.
    #[error("evaluation during training: {0}")]
    Eval(ActorError),
    /// The run directory's curve was written with other columns.
    #[error(
        "{path} has other columns than this build writes (an older build's?): move it aside to go on with this run"
    )]
    CurveColumns {
        /// The curve.
        path: PathBuf,
    },
}

/// The first line of `curve.csv`.
/// `wall_s` is the learner process's own clock (from its start); `run_wall_s` the run's, which
/// goes on over learner restarts and `--resume` (from the latest time any earlier row recorded).
const CURVE_HEADER: &str = "update,global_step,wall_s,mean_return,mean_length,episodes,policy_loss,value_loss,entropy,approx_kl,clipfrac,r_visibility,r_safe_distance,r_occlusion,r_collision,is_weight_mean,is_weight_max,is_weight_clipped,eval_return,eval_length,discarded,learner_generation,distill_loss,minibatch_steps,run_wall_s,fine_tuning,eps,distill_weight,policy_gradient,anchor_weight,anchor_loss";

/// Where the rows of a curve beyond the checkpoint a run went on from are kept.
const SUPERSEDED: &str = "curve.superseded.csv";

fn io_at(path: &Path) -> impl FnOnce(std::io::Error) -> ProgressError + '_ {
    move |error| ProgressError::Io { path: path.to_path_buf(), error }
}

/// Cuts the curve at `path` back to the rows of at most `start_step` environment steps, the
/// checkpoint a run goes on from (after a learner restart or `--resume`), so that its steps
/// only grow; the rows cut off (training lost with a dead learner) are appended, with their
/// header, to [`SUPERSEDED`] beside it. Returns the run's clock at the latest row, cut or kept
/// (0 for a new curve), where the run's clock goes on.
fn cut_curve(path: &Path, start_step: u64) -> Result<f64, ProgressError> {
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => return Ok(0.0),
        Err(error) => return Err(ProgressError::Io { path: path.to_path_buf(), error }),
    };
    let mut lines = text.lines();
    match lines.next() {
        None => return Ok(0.0),
        Some(header) if header != CURVE_HEADER => return Err(ProgressError::CurveColumns { path: path.to_path_buf() }),
        Some(_) => {}
    }
    let run_wall = CURVE_HEADER.split(',').position(|c| c == "run_wall_s").expect("the curve has a run clock");
    let run_wall_of = |line: &str| line.split(',').nth(run_wall).and_then(|s| s.parse::<f64>().ok());
    let clock = lines.clone().filter_map(run_wall_of).fold(0.0, f64::max);
    let step_of = |line: &str| line.split(',').nth(1).and_then(|s| s.parse::<u64>().ok());
    let (kept, cut): (Vec<&str>, Vec<&str>) = lines.partition(|line| step_of(line).is_some_and(|s| s <= start_step));
    if cut.is_empty() {
        return Ok(clock);
    }
    let superseded = path.with_file_name(SUPERSEDED);
    let mut file =
        std::fs::OpenOptions::new().create(true).append(true).open(&superseded).map_err(io_at(&superseded))?;
    writeln!(file, "{CURVE_HEADER}\n{}", cut.join("\n")).map_err(io_at(&superseded))?;
    let partial = path.with_extension("csv.partial");
    std::fs::write(&partial, format!("{CURVE_HEADER}\n{}", kept.iter().map(|l| format!("{l}\n")).collect::<String>()))
        .map_err(io_at(&partial))?;
    std::fs::rename(&partial, path).map_err(io_at(path))?;
    Ok(clock)
}

/// A run's budget in words: "360 updates, 1474560 steps", or "an unlimited budget".
pub fn budget_words(config: &TrainConfig) -> String {
    match config.budget_steps() {
        Some(steps) => format!("{} updates, {steps} steps", config.num_updates()),
        None => "an unlimited budget".to_string(),
    }
}

/// Prints, appends to the curve and saves periodic checkpoints, for either stage.
pub struct Progress {
    start: Instant,
    /// The run's clock when this process started recording.
    run_clock_s: f64,
    start_step: u64,
    display: Display,
    view: Option<View>,
    /// The terminal view's line of the latest evaluation (kept between evaluations).
    last_eval: String,
    checkpoint_every: usize,
    checkpoint_interval: Option<std::time::Duration>,
    last_checkpoint: Instant,
    curve: File,
    curve_path: PathBuf,
    events: crate::watch::tensorboard::EventWriter,
    error: Option<ProgressError>,
}

impl Progress {
    /// Opens (appending) `out/curve.csv` and prints what is being trained on `machine`; shows
    /// the updates as `display` says.
    pub fn new(
        out: &Path,
        config: &TrainConfig,
        start_step: u64,
        what: &str,
        machine: &str,
        display: Display,
    ) -> Result<Progress, ProgressError> {
        std::fs::create_dir_all(out).map_err(io_at(out))?;
        let curve_path = out.join("curve.csv");
        let run_clock_s = cut_curve(&curve_path, start_step)?;
        let mut curve =
            std::fs::OpenOptions::new().create(true).append(true).open(&curve_path).map_err(io_at(&curve_path))?;
        if curve.metadata().map(|m| m.len() == 0).unwrap_or(true) {
            writeln!(curve, "{CURVE_HEADER}").map_err(io_at(&curve_path))?;
        }
        let tb = out.join("tb");
        let events = crate::watch::tensorboard::EventWriter::create(&tb).map_err(io_at(&tb))?;
        log_line(format_args!(
            "training the {what}: {} envs x {} steps, {}; machine: {}",
            config.ppo.num_envs,
            config.ppo.num_steps,
            budget_words(config),
            machine
        ));
        let view = (display == Display::View).then(|| {
            let view = match config.budget_steps() {
                Some(steps) => View::new(what, steps, "steps", 2),
                None => View::unbounded(what, "steps", 2),
            };
            view.set_position(start_step);
            view
        });
        Ok(Progress {
            start: Instant::now(),
            run_clock_s,
            start_step,
            display,
            view,
            last_eval: "policy alone: not evaluated yet".into(),
            checkpoint_every: config.run.checkpoint_every,
            checkpoint_interval: (config.run.checkpoint_interval_s > 0.0)
                .then(|| std::time::Duration::from_secs_f64(config.run.checkpoint_interval_s)),
            last_checkpoint: Instant::now(),
            curve,
            curve_path,
            events,
            error: None,
        })
    }

    /// Shows (as a line every so many updates, or in the terminal view) and appends one update
    /// with the evaluation of its policy alone, if one was made; stops the run if the curve cannot be written or the
    /// evaluation failed.
    pub fn record(&mut self, log: &UpdateLog, eval: Option<Result<EvalReport, ActorError>>) -> ControlFlow<()> {
        let eval = match eval.transpose() {
            Ok(eval) => eval,
            Err(e) => {
                self.error = Some(ProgressError::Eval(e));
                return ControlFlow::Break(());
            }
        };
        let wall = self.start.elapsed().as_secs_f64();
        let sps = (log.global_step - self.start_step) as f64 / wall.max(1e-9);
        match (self.display, &self.view) {
            (Display::Lines(every), _) => {
                if let Some(e) = &eval {
                    log_line(format_args!("{}", eval_line(log.update, e)));
                }
                if every > 0 && log.update.is_multiple_of(every) {
                    log_line(format_args!("{} | {sps:6.0} steps/s", update_line(log)));
                }
            }
            (_, Some(view)) => {
                view.set_position(log.global_step);
                if let Some(e) = &eval {
                    self.last_eval = eval_line(log.update, e);
                }
                view.set_status(&[update_line(log), self.last_eval.clone()]);
                if log.discarded.is_some() {
                    view.println(&update_line(log));
                }
            }
            // A discarded update is told even when updates are not.
            (_, None) if log.discarded.is_some() => log_line(format_args!("{}", update_line(log))),
            (_, None) => {}
        }
        let opt = |x: Option<f64>| x.map_or(String::new(), |v| crate::tables::signless(v).to_string());
        let num = |x: f64| crate::tables::signless(x).to_string();
        let [rv, rs, ro, rc] = log.reward_terms;
        let w = log.is_weight;
        let (wm, wx, wc) = (opt(w.map(|w| w.mean)), opt(w.map(|w| w.max)), opt(w.map(|w| w.clipped)));
        let (er, el) = (opt(eval.as_ref().map(|e| e.mean_return)), opt(eval.as_ref().map(|e| e.mean_length)));
        let discarded = log.discarded.map_or(String::new(), |why| format!("{why:?}").to_lowercase());
        // A student's schedule; a teacher's columns stay empty.
        let schedule = log.schedule.map_or_else(
            || ",,,,".to_string(),
            |s| {
                let phase = if s.fine_tuning { 1 } else { 0 };
                format!(
                    "{phase},{},{},{},{}",
                    num(s.eps),
                    num(s.distill_weight),
                    num(s.policy_gradient),
                    num(s.anchor_weight)
                )
            },
        );
        let anchor_loss = opt(log.anchor_loss);
        let line = format!(
            "{},{},{:.3},{},{},{},{},{},{},{},{},{},{},{},{},{wm},{wx},{wc},{er},{el},{discarded},{},{},{},{:.3},{schedule},{anchor_loss}",
            log.update,
            log.global_step,
            wall,
            opt(log.mean_return),
            opt(log.mean_length),
            log.episodes,
            num(log.policy_loss),
            num(log.value_loss),
            num(log.entropy),
            num(log.approx_kl),
            num(log.clipfrac),
            num(rv),
            num(rs),
            num(ro),
            num(rc),
            log.generation,
            opt(log.distill_loss),
            log.minibatch_steps,
            self.run_clock_s + wall
        );
        if let Err(e) = writeln!(self.curve, "{line}") {
            self.error = Some(ProgressError::Io { path: self.curve_path.clone(), error: e });
            return ControlFlow::Break(());
        }
        if let Err(e) = self.write_events(log, eval.as_ref(), sps) {
            self.error = Some(ProgressError::Io { path: self.events.path().to_path_buf(), error: e });
            return ControlFlow::Break(());
        }
        ControlFlow::Continue(())
    }

    /// The update's scalars as TensorBoard events, tagged as CleanRL and Sample Factory tag
    /// theirs, at the update's environment step.
    fn write_events(&mut self, log: &UpdateLog, eval: Option<&EvalReport>, sps: f64) -> std::io::Result<()> {
        let scalars = [
            ("charts/episodic_return", log.mean_return),
            ("charts/episodic_length", log.mean_length),
            ("charts/eval_return", eval.map(|e| e.mean_return)),
            ("charts/eval_length", eval.map(|e| e.mean_length)),
            ("charts/learning_rate", Some(log.learning_rate)),
            ("charts/is_weight_mean", log.is_weight.map(|w| w.mean)),
            ("charts/is_weight_clipped", log.is_weight.map(|w| w.clipped)),
            ("losses/policy_loss", Some(log.policy_loss)),
            ("losses/value_loss", Some(log.value_loss)),
            ("losses/distill_loss", log.distill_loss),
            ("losses/anchor_loss", log.anchor_loss),
            ("schedule/eps", log.schedule.map(|s| s.eps)),
            ("schedule/distill_weight", log.schedule.map(|s| s.distill_weight)),
            ("schedule/policy_gradient", log.schedule.map(|s| s.policy_gradient)),
            ("schedule/anchor_weight", log.schedule.map(|s| s.anchor_weight)),
            ("losses/entropy", Some(log.entropy)),
            ("losses/approx_kl", Some(log.approx_kl)),
            ("losses/clipfrac", Some(log.clipfrac)),
            ("perf/env_steps_per_s", Some(sps)),
        ];
        for (tag, value) in scalars {
            if let Some(value) = value {
                self.events.scalar(tag, log.global_step, value)?;
            }
        }
        self.events.flush()
    }

    /// Saves a periodic checkpoint after `update` when one is due (`run.checkpoint_every`
    /// updates, or `run.checkpoint_interval_s` since the last save); stops the run if saving fails.
    pub fn checkpoint(&mut self, update: usize, save: impl FnOnce() -> Result<(), CheckpointError>) -> ControlFlow<()> {
        let by_count = self.checkpoint_every > 0 && update.is_multiple_of(self.checkpoint_every);
        let by_time = self.checkpoint_interval.is_some_and(|i| self.last_checkpoint.elapsed() >= i);
        if !(by_count || by_time) {
            return ControlFlow::Continue(());
        }
        if let Err(e) = save() {
            self.error = Some(e.into());
            return ControlFlow::Break(());
        }
        self.last_checkpoint = Instant::now();
        ControlFlow::Continue(())
    }

    /// The first error met, if any.
    pub fn finish(self) -> Result<(), ProgressError> {
        match self.error {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}

/// The line of an evaluation of the policy alone.
fn eval_line(update: usize, e: &EvalReport) -> String {
    format!(
        "update {update:5} evaluation, policy alone: return {:.2} ± {:.2}, length {:.0} ({} episodes)",
        e.mean_return, e.std_return, e.mean_length, e.episodes
    )
}

/// The line of one update: its returns, losses and, for the student, importance weights.
fn update_line(log: &UpdateLog) -> String {
    let weights = log.is_weight.map_or(String::new(), |w| format!(" w {:.2}/{:.2}", w.mean, w.clipped));
    let ret = log.mean_return.map_or("     n/a".into(), |r| format!("{r:8.2}"));
    let len = log.mean_length.map_or("  n/a".into(), |l| format!("{l:5.0}"));
    let discarded = log.discarded.map_or(String::new(), |why| format!(" DISCARDED ({why})"));
    format!(
        "update {:5} step {:9} return {ret} len {len} eps {:4} pi {:+.4} v {:.4} ent {:.3} kl {:.4} clip {:.3}{weights}{discarded}",
        log.update,
        log.global_step,
        log.episodes,
        log.policy_loss,
        log.value_loss,
        log.entropy,
        log.approx_kl,
        log.clipfrac
    )
}
