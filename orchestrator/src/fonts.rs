//! The font every drawn figure's text is set in (plots, episode pictures, benchmark figures).

use anyhow::Context;
use plotters::style::FontStyle;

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
