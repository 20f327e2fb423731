//! Drawings of recorded runs from their MCAP logs.

mod draw;
mod drawing;
mod panels;
mod records;
#[cfg(test)]
mod tests;

use std::path::Path;

use daemon::log::read_log;

use super::PlotError;
use draw::draw_log;
use drawing::LogDrawing;

pub use draw::{LOG_PLOT_WIDTH, log_plot_height};
pub use records::LOG_TOPICS;

/// Draws a recorded run from the MCAP log at `log` to the PNG `png` (see [`plot_log_png`]).
///
/// Whatever the log holds is drawn, against `step * period` when the metadata names the period
/// (`period_s` or `period_ms`) and the steps only increase, else against the log time:
/// - the tracked output C_out x (true state from `/plant/state`, else the measured state of
///   `/actuator/tick`, else the downlinks `/controller/step` received), with the reference of
///   `/controller/step` in the same units; all the state components instead when the
///   metadata's `plant` does not resolve to a model (with `loop`, or the `controller`'s family);
/// - one panel per constrained output y (from `/plant/state` only: a measurement is not
///   evidence of safety), its limits taken from the model and the region beyond shaded;
/// - the applied input u, held over each step (from `/plant/state`, else `/actuator/tick`,
///   else the downlinks received, with the commands sent);
/// - a strip of the lost packets per link (`/link/uplink`, `/link/downlink`, else whether an
///   actuator tick had an uplink and whether a controller step had the previous downlink):
///   per pixel column, a bar as tall as the share of that column's time lost, with the
///   arrival rate and the longest loss run beside it.
///
/// The drawing is [`LOG_PLOT_WIDTH`] wide and [`log_plot_height`] of its panel count tall.
/// A log that cannot be read, or holds none of [`LOG_TOPICS`], is an error naming it.
pub fn plot_log(png: &Path, log: &Path) -> Result<(), PlotError> {
    plot_log_png(png, log).map(|_| ())
}

/// [`plot_log`], returning the number of panels drawn (the arrival strip counts as one).
pub fn plot_log_png(png: &Path, log: &Path) -> Result<usize, PlotError> {
    let contents = read_log(log)?;
    let drawing = LogDrawing::from_log(&contents)?;
    let panels = drawing.panels.len() + usize::from(!drawing.links.is_empty());
    if panels == 0 {
        let mut topics: Vec<&str> = contents.messages.iter().map(|m| m.topic.as_str()).collect();
        topics.sort_unstable();
        topics.dedup();
        let found = if topics.is_empty() {
            "the log holds no message".to_string()
        } else {
            format!("it holds only {}", topics.join(", "))
        };
        let cut = match (&contents.truncated, &contents.truncation) {
            (true, Some(why)) => format!("; it is cut short: {why}"),
            (true, None) => "; it is cut short".to_string(),
            _ => String::new(),
        };
        return Err(PlotError::Empty {
            path: png.display().to_string(),
            reason: format!(
                "nothing to draw from {}: none of {} ({found}{cut})",
                log.display(),
                LOG_TOPICS.join(", ")
            ),
        });
    }
    draw_log(png, &drawing, panels)?;
    Ok(panels)
}
