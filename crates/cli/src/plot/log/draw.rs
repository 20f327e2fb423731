//! Rendering of a log drawing: one chart per panel on a shared time axis, a legend column at
//! the right, and the strip of lost packets at the bottom.

use std::path::Path;

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use super::drawing::LogDrawing;
use super::panels::{LinkStrip, Panel};
use crate::plot::PlotError;
use crate::plot::envelope::{draw_line, envelope};
use crate::plot::style::{
    LEGEND_WIDTH, LIMIT, OFF_SCALE_SPANS, PALETTE, SHADE, ensure_font, padded, text,
};

/// Width of a [`plot_log`](super::plot_log) drawing, in pixels.
pub const LOG_PLOT_WIDTH: u32 = 1200;

/// Height of a [`plot_log`](super::plot_log) drawing of `panels` panels, in pixels.
pub fn log_plot_height(panels: usize) -> u32 {
    (190 * panels as u32).max(900)
}

/// The color of a link's strip, the same whichever links a log has.
fn link_color(name: &str) -> RGBColor {
    if name == "uplink" {
        PALETTE[0]
    } else {
        PALETTE[1]
    }
}

/// The share of each of `columns` equal columns of `t_range` covered by the intervals `runs`.
fn loss_columns(runs: &[(f64, f64)], (t_lo, t_hi): (f64, f64), columns: usize) -> Vec<f64> {
    let columns = columns.max(1);
    let width = (t_hi - t_lo) / columns as f64;
    let mut covered = vec![0.0; columns];
    if width.is_nan() || width <= 0.0 {
        return covered;
    }
    let col = |t: f64| (((t - t_lo) / width).floor().max(0.0) as usize).min(columns - 1);
    for &(a, b) in runs {
        let (a, b) = (a.max(t_lo), b.min(t_hi));
        if a.is_nan() || b.is_nan() || b <= a {
            continue;
        }
        for (c, share) in covered.iter_mut().enumerate().take(col(b) + 1).skip(col(a)) {
            let start = t_lo + c as f64 * width;
            *share += (b.min(start + width) - a.max(start)).max(0.0) / width;
        }
    }
    covered.iter_mut().for_each(|f| *f = f.min(1.0));
    covered
}

/// Draws `drawing` in `panels` panels to the PNG `path`.
pub(super) fn draw_log(path: &Path, drawing: &LogDrawing, panels: usize) -> Result<(), PlotError> {
    let path_s = path.display().to_string();
    let draw_err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path_s.clone(),
        reason: e.to_string(),
    };
    ensure_font();
    let root =
        BitMapBackend::new(path, (LOG_PLOT_WIDTH, log_plot_height(panels))).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(&e))?;
    let root = root
        .titled(&drawing.title, ("sans-serif", 22))
        .map_err(|e| draw_err(&e))?;
    let areas = root.split_evenly((panels, 1));
    let (t_lo, t_hi) = drawing.time_range();
    let x_desc = drawing.clock.axis();
    for (k, panel) in drawing.panels.iter().enumerate() {
        let bottom = k + 1 == panels;
        draw_panel(&areas[k], panel, (t_lo, t_hi), bottom.then_some(x_desc))
            .map_err(|e| draw_err(&e))?;
    }
    if !drawing.links.is_empty() {
        draw_links(
            &areas[panels - 1],
            &drawing.links,
            (t_lo, t_hi),
            drawing.clock.hold(),
            x_desc,
        )
        .map_err(|e| draw_err(&e))?;
    }
    root.present().map_err(|e| draw_err(&e))?;
    Ok(())
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

/// A chart with the layout every [`plot_log`](super::plot_log) panel shares.
fn log_chart<'a, 'b>(
    area: &'a Area<'b>,
    (t_lo, t_hi): (f64, f64),
    (lo, hi): (f64, f64),
    bottom: bool,
) -> Result<ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>, String>
{
    ChartBuilder::on(area)
        .margin(8)
        .margin_right(LEGEND_WIDTH)
        .x_label_area_size(if bottom { 48 } else { 28 })
        .y_label_area_size(70)
        .build_cartesian_2d(t_lo..t_hi, lo..hi)
        .map_err(text)
}

/// Legend entries in the right margin (a line sample and a label each), then the notes.
fn legend(
    area: &Area<'_>,
    entries: &[(&str, RGBColor)],
    notes: &[String],
    note_color: RGBColor,
) -> Result<(), String> {
    let (w, _) = area.dim_in_pixel();
    let x0 = w as i32 - LEGEND_WIDTH as i32 + 12;
    let mut y = 20;
    for (label, color) in entries {
        area.draw(&PathElement::new(
            vec![(x0, y), (x0 + 24, y)],
            color.stroke_width(3),
        ))
        .map_err(text)?;
        area.draw(&Text::new(
            label.to_string(),
            (x0 + 32, y - 8),
            ("sans-serif", 15).into_font(),
        ))
        .map_err(text)?;
        y += 22;
    }
    for note in notes {
        area.draw(&Text::new(
            note.clone(),
            (x0, y - 8),
            ("sans-serif", 14).into_font().color(&note_color),
        ))
        .map_err(text)?;
        y += 18;
    }
    Ok(())
}

/// One panel of lines, with its limits shaded like [`plot_runs`](crate::plot::plot_runs) does.
fn draw_panel(
    area: &Area<'_>,
    panel: &Panel,
    t_range: (f64, f64),
    x_desc: Option<&str>,
) -> Result<(), String> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for line in &panel.lines {
        for (_, v) in line.points.iter().filter(|(_, v)| v.is_finite()) {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
    }
    let (data_lo, data_hi) = (lo, hi);
    let (lower, upper) = panel.limits;
    for b in [lower, upper].into_iter().flatten() {
        lo = lo.min(b);
        hi = hi.max(b);
    }
    if let (Some(l), Some(u)) = (lower, upper) {
        let span = (u - l).abs();
        lo = lo.max(l - OFF_SCALE_SPANS * span);
        hi = hi.min(u + OFF_SCALE_SPANS * span);
    }
    let (lo, hi) = padded(lo, hi);
    let (t_lo, t_hi) = t_range;
    let mut chart = log_chart(area, t_range, (lo, hi), x_desc.is_some())?;
    let mut mesh = chart.configure_mesh();
    mesh.y_desc(panel.desc.as_str())
        .label_style(("sans-serif", 14))
        .light_line_style(WHITE);
    if let Some(x) = x_desc {
        mesh.x_desc(x);
    }
    mesh.draw().map_err(text)?;
    let mut shade = Vec::new();
    if let Some(u) = upper {
        shade.push(Rectangle::new([(t_lo, u), (t_hi, hi)], SHADE.filled()));
    }
    if let Some(l) = lower {
        shade.push(Rectangle::new([(t_lo, lo), (t_hi, l)], SHADE.filled()));
    }
    chart.draw_series(shade).map_err(text)?;
    for b in [lower, upper].into_iter().flatten() {
        chart
            .draw_series(DashedLineSeries::new(
                [(t_lo, b), (t_hi, b)],
                10,
                6,
                LIMIT.stroke_width(2),
            ))
            .map_err(text)?;
    }
    for line in &panel.lines {
        let points: Vec<(f64, f64)> = line
            .points
            .iter()
            .map(|&(t, v)| (t, v.clamp(lo, hi)))
            .collect();
        if line.dashed {
            let points = envelope(&points, t_range, area.dim_in_pixel().0 as usize);
            chart
                .draw_series(DashedLineSeries::new(
                    points,
                    8,
                    5,
                    line.color.stroke_width(2),
                ))
                .map_err(text)?;
        } else {
            draw_line(&mut chart, &points, line.color.stroke_width(2)).map_err(text)?;
        }
    }
    if let Some((t, label)) = &panel.mark {
        chart
            .draw_series(DashedLineSeries::new(
                [(*t, lo), (*t, hi)],
                6,
                4,
                LIMIT.stroke_width(1),
            ))
            .map_err(text)?;
        chart
            .draw_series(std::iter::once(Text::new(
                label.clone(),
                (*t + 0.008 * (t_hi - t_lo), hi - 0.1 * (hi - lo)),
                ("sans-serif", 15).into_font().color(&LIMIT),
            )))
            .map_err(text)?;
    }
    let entries: Vec<(&str, RGBColor)> = if panel.lines.len() > 1 {
        panel
            .lines
            .iter()
            .map(|l| (l.label.as_str(), l.color))
            .collect()
    } else {
        Vec::new()
    };
    let mut notes = panel.notes.clone();
    if data_lo < lo || data_hi > hi {
        notes.push("off scale:".into());
        notes.push(format!("min {data_lo:.4}"));
        notes.push(format!("max {data_hi:.4}"));
    }
    legend(area, &entries, &notes, LIMIT)
}

/// The strip of lost packets: one row per link, a dark band over every run of losses.
fn draw_links(
    area: &Area<'_>,
    links: &[LinkStrip],
    t_range: (f64, f64),
    hold: Option<f64>,
    x_desc: &str,
) -> Result<(), String> {
    let rows = links.len() as f64;
    let mut chart = log_chart(area, t_range, (0.0, rows), true)?;
    chart
        .configure_mesh()
        .y_desc("lost packets")
        .y_labels(0)
        .x_desc(x_desc)
        .label_style(("sans-serif", 14))
        .light_line_style(WHITE)
        .draw()
        .map_err(text)?;
    let (t_lo, t_hi) = t_range;
    let mut notes = Vec::new();
    for (k, link) in links.iter().enumerate() {
        // The first link on top.
        let base = rows - 1.0 - k as f64;
        let color = link_color(link.name);
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(t_lo, base + 0.1), (t_hi, base + 0.9)],
                color.mix(0.12).filled(),
            )))
            .map_err(text)?;
        // One bar per pixel column, as tall as the share of its time lost (a lone lost step
        // of a long run would be narrower than a pixel and vanish).
        let columns = chart.plotting_area().dim_in_pixel().0 as usize;
        let width = (t_hi - t_lo) / columns.max(1) as f64;
        let lost = loss_columns(&link.lost_runs(hold), t_range, columns);
        chart
            .draw_series(
                lost.into_iter()
                    .enumerate()
                    .filter(|(_, f)| *f > 0.0)
                    .map(|(c, f)| {
                        let x = t_lo + c as f64 * width;
                        let top = base + 0.1 + 0.8 * f.max(0.08);
                        Rectangle::new([(x, base + 0.1), (x + width, top)], color.filled())
                    }),
            )
            .map_err(text)?;
        let (rate, longest) = link.stats();
        notes.push(format!("{}: {:.1}% in", link.name, 100.0 * rate));
        notes.push(format!("  longest loss {longest}"));
    }
    let entries: Vec<(&str, RGBColor)> =
        links.iter().map(|l| (l.name, link_color(l.name))).collect();
    legend(area, &entries, &notes, BLACK)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lost_time_is_counted_per_pixel_column() {
        // Ten columns of 1 s: a lone 0.1 s loss, a loss across a column boundary, a blackout.
        let runs = [(0.2, 0.3), (1.9, 2.2), (5.0, 8.0), (9.5, 12.0)];
        let f = loss_columns(&runs, (0.0, 10.0), 10);
        let expect = [0.1, 0.1, 0.2, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.5];
        for (c, (got, want)) in f.iter().zip(expect).enumerate() {
            assert!((got - want).abs() < 1e-9, "column {c}: {got} != {want}");
        }
        assert_eq!(loss_columns(&runs, (0.0, 0.0), 10), vec![0.0; 10]);
    }
}
