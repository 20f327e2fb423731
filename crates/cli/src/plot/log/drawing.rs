//! What a log drawing shows, taken from a log: its title, its clock, its panels and its
//! arrival strips.

use daemon::log::{LogContents, LogError};

use super::panels::{LinkStrip, Panel, input_panel, link_strips, output_panels, state_panel};
use super::records::{Clock, Records, meta_model, meta_period};

/// What [`plot_log`](super::plot_log) draws, taken from a log.
#[derive(Debug, Clone)]
pub(super) struct LogDrawing {
    /// The drawing's title: role, file, plant and controller.
    pub(super) title: String,
    /// How the records are placed in time.
    pub(super) clock: Clock,
    /// The panels, top first.
    pub(super) panels: Vec<Panel>,
    /// The arrival strips (drawn as one panel at the bottom).
    pub(super) links: Vec<LinkStrip>,
}

impl LogDrawing {
    /// Whatever `contents` holds of [`LOG_TOPICS`](super::LOG_TOPICS), placed on one clock.
    pub(super) fn from_log(contents: &LogContents) -> Result<Self, LogError> {
        let rec = Records::read(contents)?;
        let period = meta_period(&contents.meta);
        let clock = rec.clock(period);
        let model = meta_model(&contents.meta, period);
        let received = rec.received(clock);
        let mut panels = Vec::new();
        panels.extend(state_panel(&rec, &received, clock, model.as_ref()));
        panels.extend(output_panels(&rec, clock, model.as_ref()));
        panels.extend(input_panel(&rec, &received, clock, model.as_ref()));
        Ok(LogDrawing {
            title: title(contents),
            clock,
            panels,
            links: link_strips(&rec, clock),
        })
    }

    /// The time span of everything drawn.
    pub(super) fn time_range(&self) -> (f64, f64) {
        let (lo, hi) = self
            .panels
            .iter()
            .flat_map(|p| p.lines.iter().flat_map(|l| l.points.iter().map(|p| p.0)))
            .chain(
                self.links
                    .iter()
                    .flat_map(|l| l.arrivals.iter().map(|a| a.0)),
            )
            .filter(|t| t.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), t| {
                (lo.min(t), hi.max(t))
            });
        if !lo.is_finite() {
            return (0.0, 1.0);
        }
        let min_span = self.clock.hold().unwrap_or(1e-3);
        let hi = hi.max(lo + min_span);
        // A run from step 0 or 1 starts the axis at 0, as `plot_run` does.
        let lo = match self.clock {
            Clock::Steps { .. } if lo >= 0.0 && lo <= 0.05 * (hi - lo) => 0.0,
            _ => lo,
        };
        (lo, hi)
    }
}

/// "ROLE log FILE: PLANT / CONTROLLER", marked when the log is cut short.
fn title(contents: &LogContents) -> String {
    let meta = &contents.meta;
    let file = contents.path.file_name().map_or_else(
        || contents.path.display().to_string(),
        |f| f.to_string_lossy().into(),
    );
    let mut title = format!("{} log {file}", meta.role().unwrap_or("run"));
    match (meta.get("plant"), meta.get("controller")) {
        (Some(p), Some(c)) => title.push_str(&format!(": {p} / {c}")),
        (Some(p), None) => title.push_str(&format!(": {p}")),
        (None, Some(c)) => title.push_str(&format!(": {c}")),
        (None, None) => {}
    }
    if contents.truncated {
        title.push_str("  (cut short)");
    }
    title
}
