//! `quadtrack plot`: mean episode return against environment steps or wall clock, from
//! `curve.csv` files, as a PNG for the docs. Each curve is drawn raw (thin) and as a moving
//! average over updates (thick).

use std::path::{Path, PathBuf};

use anyhow::bail;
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
    /// What the x axis shows.
    #[arg(long, value_enum, default_value_t = XAxis::Steps)]
    pub x: XAxis,
}

/// The x axis of a plot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum XAxis {
    /// Environment steps (`global_step`).
    Steps,
    /// Seconds of the run's wall clock (`wall_s`).
    Wall,
}

impl XAxis {
    fn column(self) -> &'static str {
        match self {
            XAxis::Steps => "global_step",
            XAxis::Wall => "wall_s",
        }
    }

    fn description(self) -> &'static str {
        match self {
            XAxis::Steps => "environment steps",
            XAxis::Wall => "wall clock (s)",
        }
    }

    fn label(self, x: f64, x_max: f64) -> String {
        match self {
            XAxis::Steps if x_max >= 2e6 => format!("{:.0}M", x / 1e6),
            XAxis::Steps => format!("{:.0}k", x / 1e3),
            XAxis::Wall => format!("{x:.0}"),
        }
    }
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
    crate::fonts::register_font()?;
    let mut curves = Vec::new();
    for spec in &args.curves {
        let (label, path) = spec.split_once('=').unwrap_or((spec.as_str(), spec.as_str()));
        let points = crate::tables::read_pairs(Path::new(path), args.x.column(), "mean_return")?;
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
        .x_desc(args.x.description())
        .y_desc("mean episode return")
        .x_label_formatter(&|x| args.x.label(*x, x_max))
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
