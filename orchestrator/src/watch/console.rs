//! The terminal view: when stderr (where quadtrack writes everything but reports) is a
//! terminal, a long command draws a progress bar with its steps, rate and ETA and a few status
//! lines under it, redrawn in place, instead of a scrolling line per update; log lines (a
//! restart, an error) are printed above it. Without a terminal nothing is drawn and the plain
//! lines are written as before.

use std::io::IsTerminal;
use std::sync::Arc;

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Whether the terminal view can be drawn: stderr is a terminal.
pub fn is_terminal() -> bool {
    std::io::stderr().is_terminal()
}

/// How a command shows its progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Display {
    /// Plain lines: every `n` updates a line (and the runtime's throughput lines).
    Lines(usize),
    /// No per-update lines (a learner process whose orchestrator draws the view).
    Quiet,
    /// The terminal view.
    View,
}

/// The command-line flags that choose a training command's [`Display`].
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct DisplayArgs {
    /// A line per this many updates instead of the terminal view (0: none).
    #[arg(long)]
    pub log_every: Option<usize>,
    /// Plain lines (every `run.log_every` updates, and the throughput lines) instead of the
    /// terminal view.
    #[arg(short, long)]
    pub verbose: bool,
}

impl DisplayArgs {
    /// The display: the view on a terminal, unless lines were asked for (`--log-every N`, or
    /// `--verbose` for the config's `log_every`, which is also what a run without a terminal gets).
    pub fn display(&self, config_log_every: usize) -> Display {
        match self.log_every {
            Some(n) => Display::Lines(n),
            None if self.verbose || !is_terminal() => Display::Lines(config_log_every),
            None => Display::View,
        }
    }
}

/// A progress bar and status lines under it; log lines print above them while it lives.
pub struct View {
    multi: MultiProgress,
    bar: ProgressBar,
    status: Vec<ProgressBar>,
}

impl View {
    /// A view counting to `total` `unit`s, labelled `what`, with `status_lines` lines under the
    /// bar. Draws to stderr (only if it is a terminal; else nothing, and log lines go to stderr).
    pub fn new(what: &str, total: u64, unit: &str, status_lines: usize) -> View {
        let template = format!(
            "{{prefix}} [{{bar:32.cyan/blue}}] {{human_pos}}/{{human_len}} {unit} | {{per_sec:0}} | {{elapsed}} elapsed, ETA {{eta}}"
        );
        View::with_template(what, total, &template, status_lines)
    }

    /// A view of a count with no end (a run with an unlimited budget): no bar and no ETA.
    pub fn unbounded(what: &str, unit: &str, status_lines: usize) -> View {
        let template =
            format!("{{prefix}} {{human_pos}} {unit} of an unlimited budget | {{per_sec:0}} | {{elapsed}} elapsed");
        View::with_template(what, u64::MAX, &template, status_lines)
    }

    fn with_template(what: &str, total: u64, template: &str, status_lines: usize) -> View {
        let multi = MultiProgress::with_draw_target(ProgressDrawTarget::stderr_with_hz(4));
        let style = ProgressStyle::with_template(template).expect("a valid template").progress_chars("=> ");
        let bar = multi.add(ProgressBar::new(total).with_style(style).with_prefix(what.to_string()));
        let line_style = ProgressStyle::with_template("  {msg}").expect("a valid template");
        let status = (0..status_lines).map(|_| multi.add(ProgressBar::new(1).with_style(line_style.clone()))).collect();
        if !multi.is_hidden() {
            let printer = multi.clone();
            link::set_log_sink(Some(Arc::new(move |line: &str| {
                // The bars are redrawn under the line; if the terminal is gone, so is the view.
                let _ = printer.println(line);
            })));
        }
        View { multi, bar, status }
    }

    /// Moves the bar to `position`.
    pub fn set_position(&self, position: u64) {
        self.bar.set_position(position);
    }

    /// Moves the bar one on.
    pub fn advance(&self) {
        self.bar.inc(1);
    }

    /// Replaces the status lines (extra lines are dropped, missing ones left empty).
    pub fn set_status(&self, lines: &[String]) {
        for (i, bar) in self.status.iter().enumerate() {
            bar.set_message(lines.get(i).cloned().unwrap_or_default());
        }
    }

    /// Prints a line above the view.
    pub fn println(&self, line: &str) {
        if self.multi.is_hidden() {
            link::log_line(format_args!("{line}"));
        } else {
            let _ = self.multi.println(line);
        }
    }
}

impl Drop for View {
    /// Leaves the bar and the status lines as last drawn, and log lines go to stderr again.
    fn drop(&mut self) {
        self.bar.abandon();
        for line in &self.status {
            line.abandon();
        }
        if !self.multi.is_hidden() {
            link::set_log_sink(None);
        }
    }
}

/// A rate in thousands where it is large: 38.5k.
pub fn rate(value: f64) -> String {
    if value >= 1e4 { format!("{:.1}k", value / 1e3) } else { format!("{value:.0}") }
}
