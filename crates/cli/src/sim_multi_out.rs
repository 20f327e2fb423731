//! Output of the multi-agent `safeloop sim`: stdout and the PNG.

use std::io::Write as _;
use std::path::Path;

use anyhow::Context as _;
use plotters::prelude::*;

use multi::{MultiDesign, RunResult};

use crate::plot::ensure_font;
use crate::sim::Summary;

const COLOURS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// Prints `text` and a newline on stdout; a closed pipe is not an error.
pub fn emit(text: &str) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{text}").and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e).context("stdout"),
        _ => Ok(()),
    }
}

/// One line or dot series: label, colour, points.
type Series = (String, RGBColor, Vec<(f64, f64)>);

/// One panel: series, optional band [lo, hi].
struct Panel {
    title: String,
    series: Vec<Series>,
    band: Option<(f64, f64)>,
    dots: bool,
}

fn colour(i: usize) -> RGBColor {
    COLOURS[i % COLOURS.len()]
}

/// The PNG of one run (see `sim_multi`).
pub fn plot(
    path: &Path,
    design: &MultiDesign,
    summary: &Summary,
    run: &RunResult,
) -> anyhow::Result<()> {
    ensure_font();
    let sys = &design.system;
    let model = &sys.model;
    let na = sys.n_actuators();
    let time = |t: u64| t as f64 * model.period;
    let recs = &run.records;
    let mut panels = Vec::new();
    let per_agent = |title: &str, value: &dyn Fn(&multi::StepRecord, usize) -> f64, band| Panel {
        title: title.to_string(),
        series: (0..na)
            .map(|i| {
                (
                    format!("agent {}", i + 1),
                    colour(i),
                    recs.iter().map(|r| (time(r.t), value(r, i))).collect(),
                )
            })
            .collect(),
        band,
        dots: false,
    };
    panels.push(per_agent(
        "position [m] (from rest)",
        &|r, i| r.tracked[i],
        None,
    ));
    let tilt_of = |i: usize| 2 * i;
    let volt_of = |i: usize| 2 * i + 1;
    panels.push(per_agent(
        "tilt [rad]",
        &|r, i| r.y[tilt_of(i)],
        Some((-0.1, 0.1)),
    ));
    panels.push(per_agent(
        "motor voltage [V]",
        &|r, i| r.y[volt_of(i)],
        Some((-11.0, 11.0)),
    ));
    let distances: Vec<usize> = (0..model.p())
        .filter(|o| sys.output_offset[*o] != 0.0)
        .collect();
    if !distances.is_empty() {
        panels.push(Panel {
            title: "distance [m]".into(),
            series: distances
                .iter()
                .enumerate()
                .map(|(k, o)| {
                    (
                        format!("d {}-{}", k + 1, k + 2),
                        colour(k),
                        recs.iter()
                            .map(|r| (time(r.t), r.y[*o] + sys.output_offset[*o]))
                            .collect(),
                    )
                })
                .collect(),
            band: Some((0.4, 0.6)),
            dots: false,
        });
    }
    panels.push(Panel {
        title: "schedule (actuator sent a new input)".into(),
        series: (0..na)
            .map(|i| {
                (
                    format!("agent {}", i + 1),
                    colour(i),
                    recs.iter()
                        .filter(|r| r.selected.contains(&i))
                        .map(|r| (time(r.t), (i + 1) as f64))
                        .collect(),
                )
            })
            .collect(),
        band: None,
        dots: true,
    });
    let height = 260 * panels.len() as u32 + 40;
    let root = BitMapBackend::new(path, (1200, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
    let (title, body) = root.split_vertically(40);
    title
        .draw_text(
            &format!(
                "{} / {} / θ {} / {} / reference {}",
                summary.plant,
                summary.controller,
                summary.uplink,
                summary.downlink,
                summary.reference
            ),
            &("sans-serif", 18).into_font().color(&BLACK),
            (10, 10),
        )
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let areas = body.split_evenly((panels.len(), 1));
    let t_end = recs.last().map_or(1.0, |r| time(r.t)).max(model.period);
    for (area, panel) in areas.iter().zip(&panels) {
        draw_panel(area, panel, t_end).map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}

fn draw_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    panel: &Panel,
    t_end: f64,
) -> Result<(), Box<dyn std::error::Error>> {
    let (mut lo, mut hi) = panel
        .series
        .iter()
        .flat_map(|s| s.2.iter().map(|p| p.1))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if let Some((blo, bhi)) = panel.band {
        lo = lo.min(blo);
        hi = hi.max(bhi);
    }
    if !(lo.is_finite() && hi.is_finite()) {
        (lo, hi) = (0.0, 1.0);
    }
    let span = (hi - lo).max(1e-6);
    let (lo, hi) = (lo - 0.08 * span, hi + 0.08 * span);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_end, lo..hi)?;
    chart.configure_mesh().x_desc("time [s]").draw()?;
    if let Some((blo, bhi)) = panel.band {
        for b in [blo, bhi] {
            chart.draw_series(LineSeries::new(
                [(0.0, b), (t_end, b)],
                ShapeStyle::from(&RGBColor(200, 30, 30)).stroke_width(1),
            ))?;
        }
    }
    for (label, c, pts) in &panel.series {
        let c = *c;
        if panel.dots {
            chart
                .draw_series(pts.iter().map(|p| Circle::new(*p, 2, c.filled())))?
                .label(label.as_str())
                .legend(move |(x, y)| Circle::new((x, y), 3, c.filled()));
        } else {
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), &c))?
                .label(label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c));
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}
