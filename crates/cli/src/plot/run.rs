//! Drawings of simulated runs: the tracked output against the reference, the constrained
//! outputs with their limits, and the blackouts per link.

use std::path::Path;

use plotters::prelude::*;

use super::PlotError;
use super::envelope::draw_line;
use super::style::{LEGEND_WIDTH, LIMIT, OFF_SCALE_SPANS, PALETTE, SHADE, ensure_font, padded};
use crate::sim::{LoopInfo, StepRecord};

/// One labelled trajectory to draw.
#[derive(Debug, Clone, Copy)]
pub struct LabeledRun<'a> {
    /// Legend label (controller name).
    pub label: &'a str,
    /// Every step of the run, step 0 first.
    pub records: &'a [StepRecord],
}

/// Plots one run like thesis figures 3.6/3.8: the tracked output against the reference, each
/// constrained output with its inadmissible region shaded, and the blackout length per link.
pub fn plot_run(path: &Path, info: &LoopInfo, records: &[StepRecord]) -> Result<(), PlotError> {
    let title = format!(
        "{} / {}  (uplink {}, downlink {})",
        info.plant, info.controller, info.uplink, info.downlink
    );
    plot_runs(
        path,
        info,
        &title,
        &[LabeledRun {
            label: &info.controller,
            records,
        }],
    )
}

/// Plots several runs of the same plant on the same channel realization (a comparison of
/// controllers); the blackout panels show the channel of the first run.
pub fn plot_runs(
    path: &Path,
    info: &LoopInfo,
    title: &str,
    runs: &[LabeledRun<'_>],
) -> Result<(), PlotError> {
    let path_s = path.display().to_string();
    let draw_err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path_s.clone(),
        reason: e.to_string(),
    };
    let Some(first) = runs.first().filter(|r| !r.records.is_empty()) else {
        return Err(PlotError::Empty {
            path: path_s.clone(),
            reason: "no records to plot".into(),
        });
    };
    ensure_font();
    let p = info.output_names.len();
    let panels = 1 + p + 2;
    let height = (190 * panels as u32).max(900);
    let root = BitMapBackend::new(path, (1200, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(&e))?;
    let root = root
        .titled(title, ("sans-serif", 22))
        .map_err(|e| draw_err(&e))?;
    let areas = root.split_evenly((panels, 1));
    let t_end = runs
        .iter()
        .filter_map(|r| r.records.last())
        .map(|r| r.time)
        .fold(0.0, f64::max)
        .max(1e-9);
    let color_of = |i: usize| PALETTE[i % PALETTE.len()];
    let builder = |area, bottom: bool| {
        let mut b = ChartBuilder::on(area);
        b.margin(8)
            .margin_right(LEGEND_WIDTH)
            .x_label_area_size(if bottom { 48 } else { 28 })
            .y_label_area_size(70);
        b
    };

    // Panel 1: tracked output and reference; the legend sits in the right margin.
    {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        let (mut r_lo, mut r_hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for run in runs {
            for rec in run.records {
                for v in &rec.r {
                    r_lo = r_lo.min(*v);
                    r_hi = r_hi.max(*v);
                }
                for v in rec.tracked.iter().chain(&rec.r) {
                    lo = lo.min(*v);
                    hi = hi.max(*v);
                }
            }
        }
        // A diverging run must not flatten the others: keep the axis within a few reference
        // spans (lines leaving it are clipped at the edge).
        let span = (r_hi - r_lo).abs().max(r_hi.abs()).max(1e-9);
        let (lo, hi) = padded(lo.max(r_lo - 2.0 * span), hi.min(r_hi + 2.0 * span));
        let mut chart = builder(&areas[0], false)
            .build_cartesian_2d(0.0..t_end, lo..hi)
            .map_err(|e| draw_err(&e))?;
        chart
            .configure_mesh()
            .y_desc("tracked output")
            .label_style(("sans-serif", 14))
            .light_line_style(WHITE)
            .draw()
            .map_err(|e| draw_err(&e))?;
        for k in 0..info.tracked_dim {
            chart
                .draw_series(DashedLineSeries::new(
                    first.records.iter().map(|r| (r.time, r.r[k])),
                    8,
                    5,
                    BLACK.stroke_width(2),
                ))
                .map_err(|e| draw_err(&e))?;
        }
        for (i, run) in runs.iter().enumerate() {
            for k in 0..info.tracked_dim {
                let points: Vec<(f64, f64)> =
                    run.records.iter().map(|r| (r.time, r.tracked[k])).collect();
                draw_line(&mut chart, &points, color_of(i).stroke_width(2))
                    .map_err(|e| draw_err(&e))?;
            }
        }
        // A fallen robot explains a flat line; say so where it happened.
        for (i, run) in runs.iter().enumerate() {
            if let Some(fell) = run.records.iter().find(|r| r.fallen) {
                chart
                    .draw_series(DashedLineSeries::new(
                        [(fell.time, lo), (fell.time, hi)],
                        6,
                        4,
                        color_of(i).stroke_width(1),
                    ))
                    .map_err(|e| draw_err(&e))?;
                let y = hi - (hi - lo) * (0.1 + 0.1 * i as f64);
                chart
                    .draw_series(std::iter::once(Text::new(
                        format!("{} fell at {:.2} s", run.label, fell.time),
                        (fell.time + 0.008 * t_end, y),
                        ("sans-serif", 15).into_font().color(&color_of(i)),
                    )))
                    .map_err(|e| draw_err(&e))?;
            }
        }
        let (w, _) = areas[0].dim_in_pixel();
        let x0 = w as i32 - LEGEND_WIDTH as i32 + 12;
        let entries = std::iter::once(("reference", BLACK))
            .chain(runs.iter().enumerate().map(|(i, r)| (r.label, color_of(i))));
        for (k, (label, color)) in entries.enumerate() {
            let y = 20 + 22 * k as i32;
            areas[0]
                .draw(&PathElement::new(
                    vec![(x0, y), (x0 + 24, y)],
                    color.stroke_width(3),
                ))
                .map_err(|e| draw_err(&e))?;
            areas[0]
                .draw(&Text::new(
                    label.to_string(),
                    (x0 + 32, y - 8),
                    ("sans-serif", 15).into_font(),
                ))
                .map_err(|e| draw_err(&e))?;
        }
    }

    // One panel per constrained output, its inadmissible region shaded.
    for j in 0..p {
        let (lower, upper) = info.output_limits[j];
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for run in runs {
            for rec in run.records {
                lo = lo.min(rec.y[j]);
                hi = hi.max(rec.y[j]);
            }
        }
        let (data_lo, data_hi) = (lo, hi);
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
        let mut chart = builder(&areas[1 + j], false)
            .build_cartesian_2d(0.0..t_end, lo..hi)
            .map_err(|e| draw_err(&e))?;
        chart
            .configure_mesh()
            .y_desc(info.output_names[j].as_str())
            .label_style(("sans-serif", 14))
            .light_line_style(WHITE)
            .draw()
            .map_err(|e| draw_err(&e))?;
        let mut shade = Vec::new();
        if let Some(u) = upper {
            shade.push(Rectangle::new([(0.0, u), (t_end, hi)], SHADE.filled()));
        }
        if let Some(l) = lower {
            shade.push(Rectangle::new([(0.0, lo), (t_end, l)], SHADE.filled()));
        }
        chart.draw_series(shade).map_err(|e| draw_err(&e))?;
        for b in [lower, upper].into_iter().flatten() {
            chart
                .draw_series(DashedLineSeries::new(
                    [(0.0, b), (t_end, b)],
                    10,
                    6,
                    LIMIT.stroke_width(2),
                ))
                .map_err(|e| draw_err(&e))?;
        }
        for (i, run) in runs.iter().enumerate() {
            let points: Vec<(f64, f64)> = run
                .records
                .iter()
                .map(|r| (r.time, r.y[j].clamp(lo, hi)))
                .collect();
            draw_line(&mut chart, &points, color_of(i).stroke_width(2))
                .map_err(|e| draw_err(&e))?;
        }
        if data_lo < lo || data_hi > hi {
            let (w, h) = areas[1 + j].dim_in_pixel();
            let lines = [
                "off scale:".to_string(),
                format!("min {}", compact(data_lo)),
                format!("max {}", compact(data_hi)),
            ];
            let style = ("sans-serif", 14).into_font().color(&LIMIT);
            // The widest line decides, so that a long number is not cut at the right edge.
            let widest = lines
                .iter()
                .filter_map(|l| areas[1 + j].estimate_text_size(l, &style).ok())
                .map(|(tw, _)| tw)
                .max()
                .unwrap_or(0);
            let x = label_x(w, widest);
            for (k, line) in lines.into_iter().enumerate() {
                areas[1 + j]
                    .draw(&Text::new(
                        line,
                        (x, h as i32 / 2 - 26 + 18 * k as i32),
                        style.clone(),
                    ))
                    .map_err(|e| draw_err(&e))?;
            }
        }
    }

    // Blackout length per link, in seconds, of the first run's channel.
    let period = info.period_s;
    for (k, (name, get)) in [
        (
            "uplink b/o [s]",
            (|r: &StepRecord| r.blackout_up) as fn(&StepRecord) -> u64,
        ),
        ("downlink b/o [s]", |r: &StepRecord| r.blackout_down),
    ]
    .into_iter()
    .enumerate()
    {
        let max = first.records.iter().map(get).max().unwrap_or(0) as f64 * period;
        let mut chart = builder(&areas[1 + p + k], k == 1)
            .build_cartesian_2d(0.0..t_end, 0.0..(max * 1.1).max(period))
            .map_err(|e| draw_err(&e))?;
        let mut mesh = chart.configure_mesh();
        mesh.y_desc(name)
            .label_style(("sans-serif", 14))
            .light_line_style(WHITE);
        if k == 1 {
            mesh.x_desc("time [s]");
        }
        mesh.draw().map_err(|e| draw_err(&e))?;
        chart
            .draw_series(
                AreaSeries::new(
                    first
                        .records
                        .iter()
                        .map(|r| (r.time, get(r) as f64 * period)),
                    0.0,
                    PALETTE[0].mix(0.35),
                )
                .border_style(PALETTE[0]),
            )
            .map_err(|e| draw_err(&e))?;
    }
    root.present().map_err(|e| draw_err(&e))?;
    Ok(())
}

/// A peak as short text: 4 decimals, or 3 significant digits in exponent form past 1e4.
fn compact(v: f64) -> String {
    if v.abs() >= 1e4 {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
}

/// The left edge of the off-scale label in a panel `w` pixels wide: inside the legend column,
/// moved left as far as a `text_w`-pixel line needs to end 4 pixels before the edge.
fn label_x(w: u32, text_w: u32) -> i32 {
    let legend = w as i32 - LEGEND_WIDTH as i32 + 12;
    legend.min(w as i32 - text_w as i32 - 4)
}

#[cfg(test)]
mod label_tests {
    use super::*;

    #[test]
    fn the_off_scale_label_ends_inside_the_panel() {
        assert_eq!(compact(-0.12345), "-0.1235");
        assert_eq!(compact(123456.0), "1.235e5");
        assert_eq!(label_x(1200, 60), 1200 - LEGEND_WIDTH as i32 + 12);
        let x = label_x(1200, 200);
        assert!(x + 200 <= 1196, "{x}");
    }
}
