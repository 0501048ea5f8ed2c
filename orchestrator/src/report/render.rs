//! `quadtrack render`: a picture of one test episode of a trained policy (the paper's Fig. 8 and
//! Fig. 10): the arena from above with the obstacles, the target's and the tracker's paths,
//! strips of distance, altitude and reward over time, and for a student a row of the depth
//! images it acted on; with `--gif`, the episode as an animation.

use std::path::{Path, PathBuf};

use actor::eval::{EpisodeRecord, record_episode};
use anyhow::Context;
use burn::tensor::Device;
use learner::Learnable;
use learner::checkpoint;
use nets::{CnnActorCritic, MlpActorCritic, Stage};
use plotters::coord::Shift;
use plotters::prelude::*;
use sim::SimConfig;

/// Arguments of `quadtrack render`.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// The checkpoint directory (teacher or student).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// The episode: environment 0's first episode of `quadtrack eval --seed S`.
    #[arg(long, default_value_t = actor::eval::EVAL_SEED)]
    pub seed: u64,
    /// A scenario file (TOML: changes to `[obstacles]`, `[target]`, `[episode]`, `[quadrotor]`, `[camera.noise]`).
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Sample actions from the policy instead of taking its mean.
    #[arg(long)]
    pub stochastic: bool,
    /// The PNG to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the episode as an animated GIF beside it (the same name, `.gif`).
    #[arg(long)]
    pub gif: bool,
}

/// The picture's size in pixels: the map and the strips; a student's adds a row of depth images.
pub const SIZE: (u32, u32) = (1500, 800);
/// Height of a student's row of depth images.
pub const DEPTH_ROW: u32 = 200;
/// Depth images in that row, spread evenly over the episode.
const DEPTH_FRAMES: usize = 7;
/// The GIF's size and its most frames.
const GIF_SIZE: (u32, u32) = (1000, 600);
const GIF_FRAMES: usize = 120;

const OBSTACLE: RGBColor = RGBColor(110, 110, 110);
const TARGET: RGBColor = RGBColor(30, 90, 220);
const TRACKER: RGBColor = RGBColor(220, 40, 40);
const GOAL: RGBColor = RGBColor(20, 150, 60);

/// Runs `quadtrack render`.
pub fn run(args: RenderArgs) -> anyhow::Result<()> {
    match checkpoint::load_stage(&args.checkpoint)? {
        Stage::Teacher => render::<MlpActorCritic>(&args),
        Stage::Student => render::<CnnActorCritic>(&args),
    }
}

fn render<M: Learnable>(args: &RenderArgs) -> anyhow::Result<()> {
    let (mut config, state) = checkpoint::load::<M>(&args.checkpoint, &Device::flex().autodiff())
        .with_context(|| format!("cannot load {}", args.checkpoint.display()))?;
    config.sim = crate::report::eval::scenario_task(&config, args.scenario.as_deref())?;
    let record = record_episode(&config, &state.model, &state.obs_rms, !args.stochastic, args.seed)?;
    let title = format!(
        "{} {}, seed {}{}: return {:.2} over {} steps ({:.1} s), {}",
        M::STAGE,
        args.checkpoint.display(),
        args.seed,
        args.scenario.as_ref().map_or(String::new(), |s| format!(", scenario {}", s.display())),
        record.episode_return(),
        record.rewards.len(),
        record.rewards.len() as f64 * config.sim.quadrotor.control_dt_s,
        record.ending
    );
    crate::fonts::register_font()?;
    let size = picture_size(&record);
    draw_picture(&args.out, size, &record, &config.sim, &title)?;
    eprintln!("{title}\nwrote {} ({} x {})", args.out.display(), size.0, size.1);
    if args.gif {
        let path = args.out.with_extension("gif");
        draw_gif(&path, &record, &config.sim)?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

/// The PNG's size for this episode.
pub fn picture_size(record: &EpisodeRecord) -> (u32, u32) {
    let depth = if record.depth.is_empty() { 0 } else { DEPTH_ROW };
    (SIZE.0, SIZE.1 + depth)
}

/// Maps plotters' errors, whose types differ by backend, to one error.
fn drawn<T, E: std::fmt::Debug>(result: Result<T, E>) -> anyhow::Result<T> {
    result.map_err(|e| anyhow::anyhow!("cannot draw: {e:?}"))
}

fn draw_picture(
    path: &Path,
    size: (u32, u32),
    record: &EpisodeRecord,
    sim: &SimConfig,
    title: &str,
) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, size).into_drawing_area();
    drawn(root.fill(&WHITE))?;
    let root = drawn(root.titled(title, ("sans-serif", 20)))?;
    let (upper, lower) = root.split_vertically(SIZE.1 - 30);
    let (map, strips) = upper.split_horizontally(SIZE.1 - 30);
    draw_map(&map, record, sim, record.moments.len())?;
    draw_strips(&strips, record, sim)?;
    if !record.depth.is_empty() {
        let frames = lower.split_evenly((1, DEPTH_FRAMES));
        let last = record.depth.len() - 1;
        for (i, area) in frames.iter().enumerate() {
            let step = i * last / (DEPTH_FRAMES - 1).max(1);
            let caption = format!("depth at t = {:.1} s", step as f64 * sim.quadrotor.control_dt_s);
            draw_depth(area, &record.depth[step], sim, &caption)?;
        }
    }
    drawn(root.present()).with_context(|| format!("cannot write {}", path.display()))
}

/// The arena from above, showing the episode up to moment `upto`.
fn draw_map<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    record: &EpisodeRecord,
    sim: &SimConfig,
    upto: usize,
) -> anyhow::Result<()> {
    let moments = &record.moments[..upto.clamp(1, record.moments.len())];
    // A square view of the paths with room around them, inside the arena.
    let points = record.moments.iter().flat_map(|m| [(m.tracker.x, m.tracker.y), (m.target.x, m.target.y)]);
    let (lo_x, hi_x, lo_y, hi_y) = points.fold((f64::MAX, f64::MIN, f64::MAX, f64::MIN), |(a, b, c, d), (x, y)| {
        (a.min(x), b.max(x), c.min(y), d.max(y))
    });
    let half = ((hi_x - lo_x).max(hi_y - lo_y) / 2.0 + 3.0).max(4.0);
    let (cx, cy) = ((lo_x + hi_x) / 2.0, (lo_y + hi_y) / 2.0);
    let mut chart = drawn(
        ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(44)
            .build_cartesian_2d(cx - half..cx + half, cy - half..cy + half),
    )?;
    drawn(chart.configure_mesh().x_desc("x (m)").y_desc("y (m)").light_line_style(WHITE).draw())?;
    let [sx, sy] = sim.obstacles.arena_size_m;
    drawn(chart.draw_series(std::iter::once(Rectangle::new(
        [(-sx / 2.0, -sy / 2.0), (sx / 2.0, sy / 2.0)],
        BLACK.stroke_width(2),
    ))))?;
    let margin = sim.reward.occlusion_margin_m;
    for sphere in &record.obstacles {
        let (x, y) = (sphere.centre.x, sphere.centre.y);
        drawn(
            chart.draw_series(std::iter::once(Polygon::new(circle(x, y, sphere.radius), OBSTACLE.mix(0.55).filled()))),
        )?;
        // The occlusion radius, dashed: every other arc of the circle.
        let ring = circle(x, y, sphere.radius + margin);
        let dashes = (0..ring.len() - 1).step_by(2).map(|i| PathElement::new(vec![ring[i], ring[i + 1]], OBSTACLE));
        drawn(chart.draw_series(dashes))?;
    }
    let target: Vec<(f64, f64)> = moments.iter().map(|m| (m.target.x, m.target.y)).collect();
    let tracker: Vec<(f64, f64)> = moments.iter().map(|m| (m.tracker.x, m.tracker.y)).collect();
    let mut goals: Vec<(f64, f64)> = Vec::new();
    for m in moments {
        if goals.last() != Some(&(m.goal.x, m.goal.y)) {
            goals.push((m.goal.x, m.goal.y));
        }
    }
    drawn(chart.draw_series(LineSeries::new(target.iter().copied(), TARGET.stroke_width(3))))?
        .label("target")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], TARGET.stroke_width(3)));
    drawn(chart.draw_series(LineSeries::new(tracker.iter().copied(), TRACKER.stroke_width(3))))?
        .label("tracker")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], TRACKER.stroke_width(3)));
    drawn(chart.draw_series(goals.iter().map(|&g| Cross::new(g, 8, GOAL.stroke_width(3)))))?
        .label("the target's goals")
        .legend(|(x, y)| Cross::new((x + 10, y), 6, GOAL.stroke_width(3)));
    let starts = [(target[0], TARGET), (tracker[0], TRACKER)];
    drawn(chart.draw_series(starts.iter().map(|&(p, c)| Circle::new(p, 7, c.filled()))))?
        .label("start points")
        .legend(|(x, y)| Circle::new((x + 10, y), 5, BLACK.filled()));
    let ends = [(target[target.len() - 1], TARGET), (tracker[tracker.len() - 1], TRACKER)];
    drawn(chart.draw_series(ends.iter().map(|&(p, c)| TriangleMarker::new(p, 8, c.filled()))))?;
    drawn(
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw(),
    )?;
    Ok(())
}

/// Points of a circle in the plane, closed (the first point repeated at the end).
fn circle(x: f64, y: f64, radius: f64) -> Vec<(f64, f64)> {
    const SEGMENTS: usize = 48;
    (0..=SEGMENTS)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / SEGMENTS as f64;
            (x + radius * a.cos(), y + radius * a.sin())
        })
        .collect()
}

/// One strip: its caption, its (time, value) series and the levels drawn dashed across it.
type Strip = (&'static str, Vec<(f64, f64)>, Vec<f64>);

/// Distance, altitude and reward against time.
fn draw_strips<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    record: &EpisodeRecord,
    sim: &SimConfig,
) -> anyhow::Result<()> {
    let dt = sim.quadrotor.control_dt_s;
    let t_max = (record.moments.len() - 1).max(1) as f64 * dt;
    let time = |i: usize| i as f64 * dt;
    let distance: Vec<(f64, f64)> =
        record.moments.iter().enumerate().map(|(i, m)| (time(i), (m.target - m.tracker).norm())).collect();
    let altitude: Vec<(f64, f64)> = record.moments.iter().enumerate().map(|(i, m)| (time(i), m.tracker.z)).collect();
    let reward: Vec<(f64, f64)> =
        record.rewards.iter().enumerate().map(|(i, r)| (time(i + 1), r.total() as f64)).collect();
    let band = [sim.reward.distance_min_m, sim.reward.distance_max_m];
    let strips: [Strip; 3] = [
        ("distance to the target (m), the band dashed", distance, band.to_vec()),
        ("altitude (m), the target's dashed", altitude, vec![sim.target.altitude_m]),
        ("reward per step", reward, vec![0.0]),
    ];
    for (area, (caption, series, lines)) in area.split_evenly((3, 1)).iter().zip(strips) {
        let lo = series.iter().map(|p| p.1).chain(lines.iter().copied()).fold(f64::MAX, f64::min);
        let hi = series.iter().map(|p| p.1).chain(lines.iter().copied()).fold(f64::MIN, f64::max);
        let pad = ((hi - lo) * 0.08).max(0.1);
        let mut chart = drawn(
            ChartBuilder::on(area)
                .caption(caption, ("sans-serif", 16))
                .margin(8)
                .x_label_area_size(28)
                .y_label_area_size(48)
                .build_cartesian_2d(0.0..t_max, lo - pad..hi + pad),
        )?;
        drawn(chart.configure_mesh().x_desc("time (s)").light_line_style(WHITE).draw())?;
        for level in lines {
            let dashes = (0..40).step_by(2).map(|k| {
                let (a, b) = (t_max * k as f64 / 40.0, t_max * (k + 1) as f64 / 40.0);
                PathElement::new(vec![(a, level), (b, level)], BLACK.mix(0.6))
            });
            drawn(chart.draw_series(dashes))?;
        }
        drawn(chart.draw_series(LineSeries::new(series, TRACKER.stroke_width(2))))?;
    }
    Ok(())
}

/// One depth image, near bright and far dark, filling `area` under `caption`.
fn draw_depth<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    depth: &[f32],
    sim: &SimConfig,
    caption: &str,
) -> anyhow::Result<()> {
    let area = drawn(area.titled(caption, ("sans-serif", 14)))?;
    let (w, h) = (sim.camera.width_px as usize, sim.camera.height_px as usize);
    let (aw, ah) = area.dim_in_pixel();
    // The largest whole-pixel scale that fits, centred.
    let scale = ((aw as usize / w).min(ah as usize / h)).max(1) as i32;
    let (ox, oy) = ((aw as i32 - scale * w as i32) / 2, (ah as i32 - scale * h as i32) / 2);
    for row in 0..h {
        for col in 0..w {
            let grey = (255.0 * (1.0 - depth[row * w + col].clamp(0.0, 1.0))) as u8;
            let (x, y) = (ox + col as i32 * scale, oy + row as i32 * scale);
            drawn(area.draw(&Rectangle::new([(x, y), (x + scale, y + scale)], RGBColor(grey, grey, grey).filled())))?;
        }
    }
    Ok(())
}

fn draw_gif(path: &Path, record: &EpisodeRecord, sim: &SimConfig) -> anyhow::Result<()> {
    let steps = record.moments.len();
    let stride = steps.div_ceil(GIF_FRAMES).max(1);
    let delay_ms = (stride as f64 * sim.quadrotor.control_dt_s * 1000.0) as u32;
    let root = drawn(BitMapBackend::gif(path, GIF_SIZE, delay_ms))?.into_drawing_area();
    for upto in (1..=steps).step_by(stride).chain(std::iter::once(steps)) {
        drawn(root.fill(&WHITE))?;
        let t = (upto - 1) as f64 * sim.quadrotor.control_dt_s;
        let title = format!(
            "t = {t:.1} s, return so far {:.2}",
            record.rewards[..upto - 1].iter().map(|r| r.total() as f64).sum::<f64>()
        );
        let frame = drawn(root.titled(&title, ("sans-serif", 18)))?;
        let (map, side) = frame.split_horizontally(GIF_SIZE.1 - 30);
        draw_map(&map, record, sim, upto)?;
        if let Some(depth) = record.depth.get((upto - 1).min(record.depth.len().saturating_sub(1))) {
            draw_depth(&side, depth, sim, "what the student sees")?;
        }
        drawn(root.present()).with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}
