//! Reading the CSV files a run writes (`curve.csv`, `throughput.csv`): the one parser of them, for
//! the terminal view, the dashboard, plots, experiments and `quadtrack runs`.

use std::path::Path;

use anyhow::{Context, bail};

/// A CSV file of numbers with a header line (`curve.csv`, `throughput.csv`): the column names and
/// every row's cells, None where a cell is empty or not a number (a text column such as
/// `discarded`, an update without an episode's end).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Table {
    /// The header's names.
    pub columns: Vec<String>,
    /// The rows, each with one cell per column (missing cells are None).
    pub rows: Vec<Vec<Option<f64>>>,
}

impl Table {
    /// Reads the table at `path`.
    pub fn read(path: &Path) -> anyhow::Result<Table> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let mut lines = text.lines();
        let columns: Vec<String> = lines.next().unwrap_or("").split(',').map(str::to_string).collect();
        let rows = lines
            .map(|line| {
                let fields: Vec<&str> = line.split(',').collect();
                (0..columns.len()).map(|i| fields.get(i).and_then(|f| f.parse::<f64>().ok())).collect()
            })
            .collect();
        Ok(Table { columns, rows })
    }

    /// The index of column `name`.
    pub fn column(&self, name: &str) -> Option<usize> {
        self.columns.iter().position(|c| c == name)
    }

    /// The table of only the columns `names` (those it has), in that order.
    pub fn select(self, names: &[&str]) -> Table {
        let picked: Vec<(String, usize)> =
            names.iter().filter_map(|&n| Some((n.to_owned(), self.column(n)?))).collect();
        let rows = self.rows.iter().map(|row| picked.iter().map(|&(_, i)| row[i]).collect()).collect();
        Table { columns: picked.into_iter().map(|(n, _)| n).collect(), rows }
    }

    /// At most `max` rows spread evenly over the table, the first and the last kept (for
    /// drawing: a long run's thousands of updates are more points than a chart has pixels).
    pub fn thinned(mut self, max: usize) -> Table {
        let n = self.rows.len();
        if n > max && max >= 2 {
            let keep: Vec<usize> = (0..max).map(|i| i * (n - 1) / (max - 1)).collect();
            let mut rows = std::mem::take(&mut self.rows);
            self.rows = keep.into_iter().map(|i| std::mem::take(&mut rows[i])).collect();
        }
        self
    }
}

/// `x` with a negative zero made positive, so that no file shows "-0".
pub fn signless(x: f64) -> f64 {
    if x == 0.0 { 0.0 } else { x }
}

/// (global_step, value) of every row of a `curve.csv` where the column `name` has a value (an
/// update in which no episode ended has no mean return, one without an evaluation no eval_return).
pub fn read_column(path: &Path, name: &str) -> anyhow::Result<Vec<(f64, f64)>> {
    read_pairs(path, "global_step", name)
}

/// The (`x`, `y`) pairs of the rows of the CSV at `path` where both columns hold a number.
pub fn read_pairs(path: &Path, x: &str, y: &str) -> anyhow::Result<Vec<(f64, f64)>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let column = |n: &str| header.iter().position(|h| *h == n);
    let (Some(step), Some(value)) = (column(x), column(y)) else {
        bail!("{} has no {x} and {y} columns", path.display());
    };
    let mut points = Vec::new();
    for (number, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        let parse = |i: usize| fields.get(i).filter(|f| !f.is_empty()).map(|f| f.parse::<f64>());
        match (parse(step), parse(value)) {
            (Some(Ok(s)), Some(Ok(v))) => points.push((s, v)),
            (_, None) => {}
            _ => bail!("{} line {}: not a number", path.display(), number + 2),
        }
    }
    Ok(points)
}
