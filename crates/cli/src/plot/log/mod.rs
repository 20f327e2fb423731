//! Drawings of recorded runs from their MCAP logs.

mod draw;
mod drawing;
mod panels;
mod records;
#[cfg(test)]
mod tests;

use std::path::Path;

use daemon::log::{LogContents, read_log};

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
    plot_logs_png(png, &[log])
}

/// Draws several logs of one run together (the plant's, the actuator's and the controller's
/// daemon logs, say): their messages are drawn as if one log held them all, and a metadata
/// key takes the value of the first log that has it. Returns the number of panels drawn.
pub fn plot_logs_png(png: &Path, logs: &[&Path]) -> Result<usize, PlotError> {
    let mut merged: Option<LogContents> = None;
    for log in logs {
        let c = read_log(log)?;
        match &mut merged {
            None => merged = Some(c),
            Some(m) => {
                for (k, v) in c.meta.entries {
                    m.meta.entries.entry(k).or_insert(v);
                }
                m.messages.extend(c.messages);
                m.truncated |= c.truncated;
                if m.truncation.is_none() {
                    m.truncation = c.truncation;
                }
            }
        }
    }
    let Some(mut contents) = merged else {
        return Err(PlotError::Empty {
            path: png.display().to_string(),
            reason: "no log given".into(),
        });
    };
    // Several writers' messages are interleaved by log time (stable: one writer's order is
    // kept); one log is drawn in its own order.
    if logs.len() > 1 {
        contents.messages.sort_by_key(|m| m.log_time_ns);
    }
    let names: Vec<String> = logs.iter().map(|l| l.display().to_string()).collect();
    let log = names.join(" + ");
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
                "nothing to draw from {log}: none of {} ({found}{cut})",
                LOG_TOPICS.join(", ")
            ),
        });
    }
    draw_log(png, &drawing, panels)?;
    Ok(panels)
}
