//! Colours, the embedded font and the axis helpers every drawing shares.

use std::sync::Once;

use plotters::prelude::*;

static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// Registers the embedded DejaVu Sans with plotters; plotters panics on text without a font.
pub fn ensure_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded font is a valid TTF; registration can only fail on a corrupt build.
        let _ =
            plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, FONT);
    });
}

/// Line colours, in the order runs and components take them.
pub(super) const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];
/// Fill of the inadmissible region beyond a limit.
pub(super) const SHADE: RGBColor = RGBColor(225, 225, 225);
/// Limit lines and warnings.
pub(super) const LIMIT: RGBColor = RGBColor(200, 30, 30);

/// The range [lo, hi] widened by 8 % on each side (a unit range when it is not finite).
pub(super) fn padded(lo: f64, hi: f64) -> (f64, f64) {
    let (lo, hi) = if lo.is_finite() && hi.is_finite() {
        (lo, hi)
    } else {
        (-1.0, 1.0)
    };
    let span = (hi - lo)
        .abs()
        .max(1e-9 * lo.abs().max(hi.abs()))
        .max(1e-12);
    (lo - 0.08 * span, hi + 0.08 * span)
}

/// Width kept free at the right of every panel for the legend, so panels share the time axis.
pub(super) const LEGEND_WIDTH: u32 = 150;

/// A constrained output is drawn at most this many admissible-interval widths beyond its
/// limits; farther values are clamped to the panel edge (and the peak is written), so that a
/// run far outside does not flatten the runs that respect the limits.
pub(super) const OFF_SCALE_SPANS: f64 = 2.0;

/// A drawing error as text (the caller names the file).
pub(super) fn text(e: impl std::fmt::Display) -> String {
    e.to_string()
}
