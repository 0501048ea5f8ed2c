//! `quadtrack plot`: mean episode return against environment steps, from `curve.csv` files, as a
//! PNG for the docs. Each curve is drawn raw (thin) and as a moving average over updates (thick).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use plotters::prelude::*;

/// Arguments of `quadtrack plot`.
#[derive(Debug, clap::Args)]
pub struct PlotArgs {
    /// A `curve.csv`, optionally as LABEL=PATH; repeat for several curves.
    #[arg(long = "curve", required = true)]
    pub curves: Vec<String>,
    /// The PNG to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Title above the plot.
    #[arg(long, default_value = "mean episode return")]
    pub title: String,
    /// Updates in the moving average.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u32).range(1..))]
    pub window: u32,
    /// A horizontal reference line, such as a goal return.
    #[arg(long, allow_hyphen_values = true)]
    pub reference: Option<f64>,
}

/// Font files tried in turn: plotters draws text with a TrueType font it is given.
const FONTS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

/// Registers the system's DejaVu Sans as plotters' "sans-serif" (plotters bundles no font).
pub(crate) fn register_font() -> anyhow::Result<()> {
    let font =
        FONTS.iter().find_map(|p| std::fs::read(p).ok()).context("no DejaVuSans.ttf font found for the plot's text")?;
    plotters::style::register_font("sans-serif", FontStyle::Normal, Box::leak(font.into_boxed_slice()))
        .map_err(|_| anyhow::anyhow!("the DejaVuSans.ttf font could not be loaded"))
}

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

/// (global_step, value) of every row of a `curve.csv` where the column `name` has a value (an
/// update in which no episode ended has no mean return, one without an evaluation no eval_return).
pub fn read_column(path: &Path, name: &str) -> anyhow::Result<Vec<(f64, f64)>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let column = |n: &str| header.iter().position(|h| *h == n);
    let (Some(step), Some(value)) = (column("global_step"), column(name)) else {
        bail!("{} has no global_step and {name} columns", path.display());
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

/// The mean of each point's last `window` values (fewer at the start), at the point's x.
pub(crate) fn moving_average(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    (0..points.len())
        .map(|i| {
            let from = (i + 1).saturating_sub(window);
            let slice = &points[from..=i];
            (points[i].0, slice.iter().map(|p| p.1).sum::<f64>() / slice.len() as f64)
        })
        .collect()
}

/// Runs `quadtrack plot`.
pub fn run(args: PlotArgs) -> anyhow::Result<()> {
    register_font()?;
    let mut curves = Vec::new();
    for spec in &args.curves {
        let (label, path) = spec.split_once('=').unwrap_or((spec.as_str(), spec.as_str()));
        let points = read_column(Path::new(path), "mean_return")?;
        if points.is_empty() {
            bail!("{path} has no update with a finished episode");
        }
        curves.push((label.to_string(), points));
    }
    let x_max = curves.iter().flat_map(|(_, p)| p.iter().map(|q| q.0)).fold(1.0, f64::max);
    let (mut y_min, mut y_max) = curves
        .iter()
        .flat_map(|(_, p)| p.iter().map(|q| q.1))
        .fold((0.0f64, -1e9f64), |(lo, hi), y| (lo.min(y), hi.max(y)));
    if let Some(r) = args.reference {
        (y_min, y_max) = (y_min.min(r), y_max.max(r));
    }
    y_max = y_max.max(0.0);
    let root = BitMapBackend::new(&args.out, (960, 600)).into_drawing_area();
    let draw = |e: DrawingAreaErrorKind<_>| anyhow::anyhow!("cannot draw {}: {e:?}", args.out.display());
    root.fill(&WHITE).map_err(draw)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(&args.title, ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..x_max, y_min..y_max)
        .map_err(draw)?;
    chart
        .configure_mesh()
        .x_desc("environment steps")
        .y_desc("mean episode return")
        .x_label_formatter(&|x| if x_max >= 2e6 { format!("{:.0}M", x / 1e6) } else { format!("{:.0}k", x / 1e3) })
        .draw()
        .map_err(draw)?;
    if let Some(r) = args.reference {
        chart.draw_series(LineSeries::new([(0.0, r), (x_max, r)], BLACK.mix(0.5))).map_err(draw)?;
    }
    for (i, (label, points)) in curves.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        chart.draw_series(LineSeries::new(points.iter().copied(), color.mix(0.25))).map_err(draw)?;
        chart
            .draw_series(LineSeries::new(moving_average(points, args.window as usize), color.stroke_width(3)))
            .map_err(draw)?
            .label(label.clone())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(3)));
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(draw)?;
    root.present().map_err(draw)?;
    eprintln!("wrote {}", args.out.display());
    Ok(())
}
