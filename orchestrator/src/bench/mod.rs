//! Benchmarks: each prints the machine, its baseline and ratios, and can write JSON.

/// The learner benchmark.
pub mod learner;
/// The simulator benchmark.
pub mod sim;

/// An IPC benchmark: shared memory against memcpy and bincode over a Unix socket.
pub mod ipc;
/// The scaling benchmark's remote section: actors on another host over zenoh.
pub mod remote;
/// A scaling benchmark: throughput with 1, 2 and 4 actor processes.
pub mod scaling;

/// A figure with its goal: name, value as shown, goal (empty: none; "baseline"), whether met.
pub(crate) type GoalRow = (&'static str, String, &'static str, bool);

/// The rows of a benchmark table, with "met" or "MISSED" beside each goal.
pub(crate) fn goal_rows(rows: &[GoalRow]) -> String {
    let mut out = format!("{:<34} {:>14}  {}\n", "figure", "value", "goal");
    for (name, value, goal, met) in rows {
        let mark = if goal.is_empty() || *goal == "baseline" {
            ""
        } else if *met {
            "  met"
        } else {
            "  MISSED"
        };
        out += &format!("{name:<34} {value:>14}  {goal}{mark}\n");
    }
    out
}

/// The median of `values` (the mean of the two middle ones for an even count; NaN for none): the
/// one every benchmark reports.
pub(crate) fn median(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => sorted[n / 2],
        _ => (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0,
    }
}

/// A rate with thousands separators.
pub(crate) fn fmt_rate(x: f64) -> String {
    let digits = format!("{:.0}", x);
    let mut grouped = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i) % 3 == 0 {
            grouped.push(',');
        }
        grouped.push(c);
    }
    grouped
}
