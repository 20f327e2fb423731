//! Plot helpers shared by every command that draws.

use std::sync::Once;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Registers the embedded DejaVu Sans with plotters; plotters panics on text without a font.
pub fn ensure_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded font is a valid TTF; registration can only fail on a corrupt build.
        let _ =
            plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, FONT);
    });
}

use std::path::Path;

use plotters::coord::types::RangedCoordf64;
use plotters::drawing::DrawingAreaErrorKind;
use plotters::prelude::*;

use daemon::log::{ActuatorTick, Arrival, ControllerStep, LogError, PlantState, read_log};

use crate::sim::{LoopInfo, StepRecord};

/// A drawing that could not be made or written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Nothing to draw.
    #[error("plot {path}: {reason}")]
    Empty {
        /// Output file.
        path: String,
        /// What is missing.
        reason: String,
    },
    /// The run log to draw could not be read or decoded (the error names the file).
    #[error("plot: {0}")]
    Log(#[from] LogError),
    /// plotters failed (typically: the file cannot be written).
    #[error("plot {path}: {reason}")]
    Draw {
        /// Output file.
        path: String,
        /// The backend's message.
        reason: String,
    },
}

/// One labelled trajectory to draw.
#[derive(Debug, Clone, Copy)]
pub struct LabeledRun<'a> {
    /// Legend label (controller name).
    pub label: &'a str,
    /// Every step of the run, step 0 first.
    pub records: &'a [StepRecord],
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];
const SHADE: RGBColor = RGBColor(225, 225, 225);
const LIMIT: RGBColor = RGBColor(200, 30, 30);

fn padded(lo: f64, hi: f64) -> (f64, f64) {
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

/// Reduces a time series, sorted by time, to at most four points per pixel column of
/// `columns` columns spanning `x_range`: the first, the lowest, the highest and the last point
/// of each column, in their original order (M4 decimation). A line through them lights up the
/// same pixel columns over the same vertical extent as a line through every point, and since
/// each returned point is an input point, the envelope never leaves the data's range.
/// Non-finite points are dropped (the line joins across them).
pub fn envelope(points: &[(f64, f64)], x_range: (f64, f64), columns: usize) -> Vec<(f64, f64)> {
    let finite = points
        .iter()
        .copied()
        .filter(|(x, y)| x.is_finite() && y.is_finite());
    let columns = columns.max(1);
    if points.len() <= 4 * columns {
        return finite.collect();
    }
    let (x0, x1) = x_range;
    let scale = if x1 > x0 {
        columns as f64 / (x1 - x0)
    } else {
        0.0
    };
    let column = |x: f64| ((x - x0) * scale).floor().clamp(0.0, (columns - 1) as f64) as usize;
    let mut out = Vec::with_capacity(4 * columns);
    // The open column and its first, lowest, highest and last points, each with its index so
    // that they are emitted in their original order (ties in time, as in a staircase, too).
    type Kept = [(usize, (f64, f64)); 4];
    let mut open: Option<(usize, Kept)> = None;
    let close = |out: &mut Vec<(f64, f64)>, mut kept: Kept| {
        kept.sort_by_key(|(i, _)| *i);
        let mut prev = None;
        for (i, p) in kept {
            if prev != Some(i) {
                out.push(p);
                prev = Some(i);
            }
        }
    };
    for (i, p) in finite.enumerate() {
        let c = column(p.0);
        match &mut open {
            Some((oc, [_, low, high, last])) if *oc == c => {
                if p.1 < low.1.1 {
                    *low = (i, p);
                }
                if p.1 > high.1.1 {
                    *high = (i, p);
                }
                *last = (i, p);
            }
            _ => {
                if let Some((_, kept)) = open.take() {
                    close(&mut out, kept);
                }
                open = Some((c, [(i, p); 4]));
            }
        }
    }
    if let Some((_, kept)) = open {
        close(&mut out, kept);
    }
    out
}

/// Draws a data line: decimated to its per-pixel envelope ([`envelope`]), and stroked one
/// segment at a time.
///
/// Not as one `LineSeries`: plotters strokes a path wider than 1 px as a single polygon whose
/// vertices are the miter points of consecutive segments, and only the outer miter is capped.
/// On dense noisy data (a few steps per pixel, nearly reversing at every step) the inner miter
/// of a sharp turn lands tens of pixels beyond the data: the voltage panel of a noisy run showed
/// spikes to ~13 V where the run never exceeded 10.8 V. A two-point segment has no join, so
/// each segment's stroke stays within half the stroke width of it.
fn draw_line<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    points: &[(f64, f64)],
    style: ShapeStyle,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let x = chart.x_range();
    let columns = chart.plotting_area().dim_in_pixel().0 as usize;
    let points = envelope(points, (x.start, x.end), columns);
    chart.draw_series(
        points
            .windows(2)
            .map(|w| PathElement::new(vec![w[0], w[1]], style)),
    )?;
    Ok(())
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

/// Width kept free at the right of every panel for the legend, so panels share the time axis.
const LEGEND_WIDTH: u32 = 150;

/// A constrained output is drawn at most this many admissible-interval widths beyond its
/// limits; farther values are clamped to the panel edge (and the peak is written), so that a
/// run far outside does not flatten the runs that respect the limits.
const OFF_SCALE_SPANS: f64 = 2.0;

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
            let x = w as i32 - LEGEND_WIDTH as i32 + 12;
            let lines = [
                "off scale:".to_string(),
                format!("min {data_lo:.4}"),
                format!("max {data_hi:.4}"),
            ];
            for (k, line) in lines.into_iter().enumerate() {
                areas[1 + j]
                    .draw(&Text::new(
                        line,
                        (x, h as i32 / 2 - 26 + 18 * k as i32),
                        ("sans-serif", 14).into_font().color(&LIMIT),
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

/// The topics [`plot_log`] draws.
pub const LOG_TOPICS: [&str; 5] = [
    "/plant/state",
    "/actuator/tick",
    "/controller/step",
    "/link/uplink",
    "/link/downlink",
];

/// Width of a [`plot_log`] drawing, in pixels.
pub const LOG_PLOT_WIDTH: u32 = 1200;

/// Height of a [`plot_log`] drawing of `panels` panels, in pixels.
pub fn log_plot_height(panels: usize) -> u32 {
    (190 * panels as u32).max(900)
}

/// How a log's records are placed in time.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Clock {
    /// `step * period`, from the metadata's `period_s` or `period_ms`.
    Steps { period: f64 },
    /// Log time since the first drawn record (no period, or steps restart: several sessions).
    LogTime { t0_ns: u64 },
}

impl Clock {
    fn at(self, step: u64, log_ns: u64) -> f64 {
        match self {
            Clock::Steps { period } => step as f64 * period,
            Clock::LogTime { t0_ns } => log_ns.saturating_sub(t0_ns) as f64 * 1e-9,
        }
    }

    /// The duration a held value lasts after its last sample.
    fn hold(self) -> Option<f64> {
        match self {
            Clock::Steps { period } => Some(period),
            Clock::LogTime { .. } => None,
        }
    }

    fn axis(self) -> &'static str {
        match self {
            Clock::Steps { .. } => "time [s] (step x period)",
            Clock::LogTime { .. } => "log time [s] since the first record",
        }
    }
}

/// The sampling period named by a log's metadata.
fn meta_period(meta: &daemon::log::RunMeta) -> Option<f64> {
    let parse = |key: &str| {
        meta.get(key)
            .and_then(|v| v.trim().parse::<f64>().ok())
            .filter(|p| p.is_finite() && *p > 0.0)
    };
    parse("period_s").or_else(|| parse("period_ms").map(|ms| ms * 1e-3))
}

/// The design model a log's metadata names, with the controller family when known: `plant`,
/// and the loop from `loop` (plant daemon) or from the family of `controller`.
fn meta_model(
    meta: &daemon::log::RunMeta,
    period: Option<f64>,
) -> Option<(plant::LinearModel, plant::Loop, Option<governor::Family>)> {
    let family = meta
        .get("controller")
        .and_then(|c| c.parse::<sim::ControllerKind>().ok())
        .map(sim::ControllerKind::family);
    let lp = match meta.get("loop").map(str::trim) {
        Some("pre-stabilized") => plant::Loop::PreStabilized,
        Some("open-loop") => plant::Loop::OpenLoop,
        _ => sim::catalogue::plant_loop(family?),
    };
    let model = plant::builtin::model(meta.get("plant")?, lp, period).ok()?;
    Some((model, lp, family))
}

/// A held signal drawn as a staircase: each value lasts until the next sample (and `hold`
/// after the last one).
fn stairs(points: &[(f64, f64)], hold: Option<f64>) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(2 * points.len() + 1);
    for (k, &(t, v)) in points.iter().enumerate() {
        out.push((t, v));
        match points.get(k + 1) {
            Some(&(next, _)) => out.push((next, v)),
            None => {
                if let Some(h) = hold {
                    out.push((t + h, v));
                }
            }
        }
    }
    out
}

/// One labelled line of a panel.
#[derive(Debug, Clone)]
struct Line {
    label: String,
    points: Vec<(f64, f64)>,
    color: RGBColor,
    dashed: bool,
}

/// One panel of [`plot_log`].
#[derive(Debug, Clone)]
struct Panel {
    desc: String,
    lines: Vec<Line>,
    limits: (Option<f64>, Option<f64>),
    /// Extra lines for the legend column (in red).
    notes: Vec<String>,
    /// A vertical marker and its text (the plant fell).
    mark: Option<(f64, String)>,
}

impl Panel {
    fn new(desc: impl Into<String>) -> Self {
        Panel {
            desc: desc.into(),
            lines: Vec::new(),
            limits: (None, None),
            notes: Vec::new(),
            mark: None,
        }
    }
}

/// Arrivals of one link: (time, arrived) in time order.
#[derive(Debug, Clone)]
struct LinkStrip {
    name: &'static str,
    arrivals: Vec<(f64, bool)>,
}

/// The color of a link's strip, the same whichever links a log has.
fn link_color(name: &str) -> RGBColor {
    if name == "uplink" {
        PALETTE[0]
    } else {
        PALETTE[1]
    }
}

impl LinkStrip {
    /// Arrived fraction and the longest run of lost packets.
    fn stats(&self) -> (f64, usize) {
        let arrived = self.arrivals.iter().filter(|(_, a)| *a).count();
        let mut longest = 0;
        let mut run = 0;
        for (_, a) in &self.arrivals {
            run = if *a { 0 } else { run + 1 };
            longest = longest.max(run);
        }
        (arrived as f64 / self.arrivals.len().max(1) as f64, longest)
    }

    /// Time intervals of consecutive losses.
    fn lost_runs(&self, hold: Option<f64>) -> Vec<(f64, f64)> {
        let mut runs = Vec::new();
        let mut start = None;
        for (k, &(t, a)) in self.arrivals.iter().enumerate() {
            match (a, start) {
                (false, None) => start = Some(t),
                (true, Some(s)) => {
                    runs.push((s, t));
                    start = None;
                }
                _ => {}
            }
            if k + 1 == self.arrivals.len()
                && let Some(s) = start
            {
                let end = hold.map_or(t, |h| t + h);
                runs.push((s, end.max(s)));
            }
        }
        runs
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

/// What [`plot_log`] draws, taken from a log.
#[derive(Debug, Clone)]
struct LogDrawing {
    title: String,
    clock: Clock,
    panels: Vec<Panel>,
    links: Vec<LinkStrip>,
}

fn by_time(points: &mut [(f64, f64)]) {
    points.sort_by(|a, b| a.0.total_cmp(&b.0));
}

impl LogDrawing {
    fn from_log(contents: &daemon::log::LogContents) -> Result<Self, LogError> {
        let meta = &contents.meta;
        let plant: Vec<(u64, PlantState)> = contents.records(LOG_TOPICS[0])?;
        let ticks: Vec<(u64, ActuatorTick)> = contents.records(LOG_TOPICS[1])?;
        let steps: Vec<(u64, ControllerStep)> = contents.records(LOG_TOPICS[2])?;
        let up: Vec<(u64, Arrival)> = contents.records(LOG_TOPICS[3])?;
        let down: Vec<(u64, Arrival)> = contents.records(LOG_TOPICS[4])?;

        let period = meta_period(meta);
        fn monotone(steps: impl Iterator<Item = u64>) -> bool {
            let mut prev = 0;
            for k in steps {
                if k < prev {
                    return false;
                }
                prev = k;
            }
            true
        }
        let steps_monotone = monotone(plant.iter().map(|(_, r)| r.step))
            && monotone(ticks.iter().map(|(_, r)| r.step))
            && monotone(steps.iter().map(|(_, r)| r.step))
            && monotone(up.iter().map(|(_, r)| r.step))
            && monotone(down.iter().map(|(_, r)| r.step));
        let clock = match period {
            Some(period) if steps_monotone => Clock::Steps { period },
            _ => Clock::LogTime {
                t0_ns: plant
                    .iter()
                    .map(|r| r.0)
                    .chain(ticks.iter().map(|r| r.0))
                    .chain(steps.iter().map(|r| r.0))
                    .chain(up.iter().map(|r| r.0))
                    .chain(down.iter().map(|r| r.0))
                    .min()
                    .unwrap_or(0),
            },
        };
        let hold = clock.hold();
        let model = meta_model(meta, period);
        let limits = model.as_ref().map(|(m, ..)| crate::sim::output_limits(m));

        // The state: true from the plant, else measured at the actuator, else as received by
        // the controller (at the step it was measured).
        let received: Vec<(f64, &wire::Downlink)> = steps
            .iter()
            .filter_map(|(ns, s)| {
                s.downlink.as_ref().map(|d| {
                    let t = match clock {
                        Clock::Steps { .. } => clock.at(d.step, 0),
                        Clock::LogTime { .. } => clock.at(0, *ns),
                    };
                    (t, d)
                })
            })
            .collect();
        let (states, which): (Vec<(f64, &[f64])>, &str) = if !plant.is_empty() {
            let x = plant
                .iter()
                .map(|(ns, p)| (clock.at(p.step, *ns), &p.x[..]));
            (x.collect(), "true")
        } else if !ticks.is_empty() {
            let x = ticks
                .iter()
                .map(|(ns, a)| (clock.at(a.step, *ns), &a.x[..]));
            (x.collect(), "measured")
        } else {
            let x = received.iter().map(|(t, d)| (*t, &d.x[..]));
            (x.collect(), "as received")
        };
        let mut panels = Vec::new();
        if let Some(n) = states.first().map(|(_, x)| x.len()) {
            let states: Vec<(f64, &[f64])> =
                states.into_iter().filter(|(_, x)| x.len() == n).collect();
            let tracked = model.as_ref().filter(|(m, ..)| m.n() == n);
            let mut panel;
            if let Some((m, _, family)) = tracked {
                panel = Panel::new("tracked output");
                // The reference the controller was handed, back in tracked-output units.
                let back = match family {
                    Some(governor::Family::Mpc) => Some(nalgebra::DMatrix::identity(
                        m.c_out.nrows(),
                        m.c_out.nrows(),
                    )),
                    Some(governor::Family::ReferenceGovernor) => m.tracking_gain(),
                    None => None,
                };
                if let Some(g) = back {
                    let mut r: Vec<Vec<(f64, f64)>> = vec![Vec::new(); g.nrows()];
                    for (ns, s) in &steps {
                        if s.r.len() == g.ncols() {
                            let rt = &g * nalgebra::DVector::from_column_slice(&s.r);
                            for (k, v) in rt.iter().enumerate() {
                                r[k].push((clock.at(s.step, *ns), *v));
                            }
                        }
                    }
                    for mut r in r.into_iter().filter(|r| !r.is_empty()) {
                        by_time(&mut r);
                        panel.lines.push(Line {
                            label: "reference".into(),
                            points: stairs(&r, hold),
                            color: BLACK,
                            dashed: true,
                        });
                    }
                }
                for k in 0..m.c_out.nrows() {
                    let mut points: Vec<(f64, f64)> = states
                        .iter()
                        .map(|(t, x)| {
                            let row = m.c_out.row(k);
                            (*t, x.iter().zip(row.iter()).map(|(a, b)| a * b).sum())
                        })
                        .collect();
                    by_time(&mut points);
                    panel.lines.push(Line {
                        label: which.to_string(),
                        points,
                        color: PALETTE[k % PALETTE.len()],
                        dashed: false,
                    });
                }
            } else {
                panel = Panel::new(format!("state x ({which})"));
                for i in 0..n {
                    let mut points: Vec<(f64, f64)> =
                        states.iter().map(|(t, x)| (*t, x[i])).collect();
                    by_time(&mut points);
                    panel.lines.push(Line {
                        label: format!("x[{i}]"),
                        points,
                        color: PALETTE[i % PALETTE.len()],
                        dashed: false,
                    });
                }
            }
            if let Some((ns, p)) = plant.iter().find(|(_, p)| p.fallen) {
                let t = clock.at(p.step, *ns);
                panel.mark = Some((t, format!("fell at {t:.2} s")));
            }
            panels.push(panel);
        }

        // The constrained outputs, from the plant's true state only.
        if let Some(p) = plant.first().map(|(_, s)| s.y.len()) {
            let model_fits = model.as_ref().is_some_and(|(m, ..)| m.p() == p);
            let violations = plant.iter().filter(|(_, s)| s.violation).count();
            for j in 0..p {
                let name = match &model {
                    Some((m, ..)) if model_fits => m.output_names[j].clone(),
                    _ => format!("y[{j}]"),
                };
                let mut panel = Panel::new(name);
                if model_fits && let Some(l) = &limits {
                    panel.limits = l[j];
                }
                let mut points: Vec<(f64, f64)> = plant
                    .iter()
                    .filter(|(_, s)| s.y.len() == p)
                    .map(|(ns, s)| (clock.at(s.step, *ns), s.y[j]))
                    .collect();
                by_time(&mut points);
                panel.lines.push(Line {
                    label: "y (true)".into(),
                    points,
                    color: PALETTE[0],
                    dashed: false,
                });
                if j == 0 && violations > 0 {
                    panel.notes.push(format!("violations: {violations}"));
                    panel.notes.push("steps".into());
                }
                panels.push(panel);
            }
        }

        // The applied input, held over each step; a controller log adds the commands.
        let (inputs, which): (Vec<(f64, &[f64])>, &str) = if !plant.is_empty() {
            let u = plant
                .iter()
                .map(|(ns, p)| (clock.at(p.step, *ns), &p.u[..]));
            (u.collect(), "applied")
        } else if !ticks.is_empty() {
            let u = ticks
                .iter()
                .map(|(ns, a)| (clock.at(a.step, *ns), &a.u[..]));
            (u.collect(), "applied")
        } else {
            let u = received.iter().map(|(t, d)| (*t, &d.u[..]));
            (u.collect(), "as received")
        };
        let commands: Vec<(f64, &[f64])> = if plant.is_empty() && ticks.is_empty() {
            steps
                .iter()
                .filter_map(|(ns, s)| {
                    let v = match &s.command {
                        wire::Command::Input(v) => v,
                        wire::Command::Sequence { inputs, .. } => inputs.first()?,
                        wire::Command::Empty => return None,
                    };
                    Some((clock.at(s.step, *ns), &v[..]))
                })
                .collect()
        } else {
            Vec::new()
        };
        if let Some(m) = inputs.first().or(commands.first()).map(|(_, u)| u.len()) {
            let desc = match model.as_ref().map(|(_, lp, _)| *lp) {
                Some(plant::Loop::PreStabilized) => "input v (inner loop)",
                _ => "input u",
            };
            let mut panel = Panel::new(desc);
            for (series, what, dashed) in [(&inputs, which, false), (&commands, "command", true)] {
                for i in 0..m {
                    let mut points: Vec<(f64, f64)> = series
                        .iter()
                        .filter(|(_, u)| u.len() == m)
                        .map(|(t, u)| (*t, u[i]))
                        .collect();
                    if points.is_empty() {
                        continue;
                    }
                    by_time(&mut points);
                    let label = if m == 1 {
                        what.to_string()
                    } else {
                        format!("u[{i}] {what}")
                    };
                    let color = if dashed {
                        PALETTE[(i + 1) % PALETTE.len()]
                    } else {
                        PALETTE[i % PALETTE.len()]
                    };
                    panel.lines.push(Line {
                        label,
                        points: stairs(&points, hold),
                        color,
                        dashed,
                    });
                }
            }
            panels.push(panel);
        }

        // Arrivals per link.
        let mut links = Vec::new();
        let uplink: Vec<(f64, bool)> = if !up.is_empty() {
            up.iter()
                .map(|(ns, a)| (clock.at(a.step, *ns), a.arrived))
                .collect()
        } else {
            ticks
                .iter()
                .map(|(ns, a)| (clock.at(a.step, *ns), a.uplink.is_some()))
                .collect()
        };
        // Without downlink records, gamma_{t-1} is whether step t was handed the downlink of
        // step t-1 (a controller log).
        let downlink: Vec<(f64, bool)> = if !down.is_empty() {
            down.iter()
                .map(|(ns, a)| (clock.at(a.step, *ns), a.arrived))
                .collect()
        } else {
            steps
                .iter()
                .filter(|(_, s)| s.step > 0)
                .map(|(ns, s)| {
                    let fresh = s.downlink.as_ref().is_some_and(|d| d.step + 1 == s.step);
                    let t = match clock {
                        Clock::Steps { .. } => clock.at(s.step - 1, 0),
                        Clock::LogTime { .. } => clock.at(0, *ns),
                    };
                    (t, fresh)
                })
                .collect()
        };
        for (name, mut arrivals) in [("uplink", uplink), ("downlink", downlink)] {
            if !arrivals.is_empty() {
                arrivals.sort_by(|a, b| a.0.total_cmp(&b.0));
                links.push(LinkStrip { name, arrivals });
            }
        }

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
        Ok(LogDrawing {
            title,
            clock,
            panels,
            links,
        })
    }

    /// The time span of everything drawn.
    fn time_range(&self) -> (f64, f64) {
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

fn draw_log(path: &Path, drawing: &LogDrawing, panels: usize) -> Result<(), PlotError> {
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

/// A drawing error as text (the caller names the file).
fn text(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// A chart with the layout every [`plot_log`] panel shares.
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

/// One panel of lines, with its limits shaded like [`plot_runs`] does.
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

    /// Deterministic noise in [-1, 1) (a 64-bit LCG), so the tests need no RNG crate.
    fn noise(n: usize, seed: u64) -> Vec<f64> {
        let mut state = seed;
        (0..n)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (state >> 11) as f64 / (1u64 << 52) as f64 - 1.0
            })
            .collect()
    }

    /// A noisy plateau like the motor voltage of a Reference Reset run on a lossy channel: a
    /// step of 0.01 s, values in 9.5 +- 1.25, about 2.6 samples per pixel column.
    fn voltage_like(n: usize) -> Vec<(f64, f64)> {
        noise(n, 7)
            .into_iter()
            .enumerate()
            .map(|(k, e)| (k as f64 * 0.01, 9.5 + 1.25 * e))
            .collect()
    }

    fn range(points: &[(f64, f64)]) -> (f64, f64) {
        points
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p.1), hi.max(p.1))
            })
    }

    #[test]
    fn envelope_keeps_every_column_extreme_and_nothing_else() {
        let data = voltage_like(10_000);
        let columns = 300;
        let x = (0.0, 100.0);
        let env = envelope(&data, x, columns);
        assert!(env.len() <= 4 * columns, "{} points", env.len());
        assert!(env.len() >= 2 * columns);
        // Only data points, in their order.
        let mut k = 0;
        for p in &env {
            while data[k] != *p {
                k += 1;
                assert!(k < data.len(), "{p:?} is not a data point in order");
            }
        }
        // The drawn range is the data's range, column by column.
        // The column as `envelope` computes it.
        let col = |t: f64| ((t - x.0) * (columns as f64 / (x.1 - x.0))).floor() as usize;
        for c in 0..columns {
            let raw: Vec<(f64, f64)> = data.iter().copied().filter(|p| col(p.0) == c).collect();
            let kept: Vec<(f64, f64)> = env.iter().copied().filter(|p| col(p.0) == c).collect();
            assert_eq!(range(&raw), range(&kept), "column {c}");
            assert_eq!(raw.first(), kept.first(), "column {c}");
            assert_eq!(raw.last(), kept.last(), "column {c}");
        }
        assert_eq!(range(&env), range(&data));
    }

    #[test]
    fn envelope_passes_short_series_and_drops_non_finite_points() {
        let data = vec![
            (0.0, 1.0),
            (1.0, f64::NAN),
            (2.0, 3.0),
            (f64::INFINITY, 0.0),
        ];
        assert_eq!(
            envelope(&data, (0.0, 2.0), 100),
            vec![(0.0, 1.0), (2.0, 3.0)]
        );
        // A staircase keeps its order within a column.
        let stairs = stairs(&[(0.0, 1.0), (0.1, 5.0), (0.2, -1.0)], Some(0.1));
        let env = envelope(&stairs, (0.0, 0.3), 1);
        assert_eq!(range(&env), (-1.0, 5.0));
        assert_eq!(env.first(), Some(&(0.0, 1.0)));
        assert_eq!(env.last(), Some(&(0.30000000000000004, -1.0)));
    }

    /// Renders `points` with [`draw_line`] on a y axis of `y` in a bare chart and returns the
    /// pixel rows lit by the line's color, and the rows of the data's max and min.
    fn render(points: &[(f64, f64)], y: (f64, f64)) -> (Vec<i32>, i32, i32) {
        let (w, h) = (1000u32, 300u32);
        let mut buf = vec![255u8; (w * h * 3) as usize];
        let color = RGBColor(31, 119, 180);
        let (max_row, min_row);
        {
            let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
            let t_end = points.last().map_or(1.0, |p| p.0);
            let mut chart = ChartBuilder::on(&root)
                .build_cartesian_2d(0.0..t_end, y.0..y.1)
                .unwrap();
            draw_line(&mut chart, points, color.stroke_width(2)).unwrap();
            let (lo, hi) = range(points);
            max_row = chart.backend_coord(&(0.0, hi)).1;
            min_row = chart.backend_coord(&(0.0, lo)).1;
            root.present().unwrap();
        }
        let rows = (0..h as usize)
            .filter(|r| {
                (0..w as usize).any(|c| {
                    let i = 3 * (r * w as usize + c);
                    buf[i..i + 3] == [color.0, color.1, color.2]
                })
            })
            .map(|r| r as i32)
            .collect();
        (rows, max_row, min_row)
    }

    /// The bug of the voltage panel: a 2 px polyline through dense noise drew spikes ~2 V
    /// beyond the data's max. The stroke may reach half its width (1 px) beyond the data, plus
    /// a pixel of rounding, and no more.
    #[test]
    fn a_dense_noisy_line_stays_within_its_data() {
        for n in [2500, 700, 20_000] {
            let data = voltage_like(n);
            let (rows, max_row, min_row) = render(&data, (-12.76, 12.76));
            let (top, bottom) = (rows[0], *rows.last().unwrap());
            assert!(
                top >= max_row - 2 && bottom <= min_row + 2,
                "{n} points: the line covers rows {top}..={bottom}, the data {max_row}..={min_row}"
            );
            // And it does reach the data's extremes.
            assert!(top <= max_row + 1 && bottom >= min_row - 1);
        }
    }

    fn contents(
        meta: daemon::log::RunMeta,
        messages: Vec<(&str, &str, u64, serde_json::Value)>,
    ) -> daemon::log::LogContents {
        daemon::log::LogContents {
            path: "/tmp/run.mcap".into(),
            meta,
            messages: messages
                .into_iter()
                .map(|(topic, schema, ns, json)| daemon::log::LoggedMessage {
                    topic: topic.into(),
                    schema_name: schema.into(),
                    log_time_ns: ns,
                    json,
                })
                .collect(),
            truncated: false,
            truncation: None,
        }
    }

    fn state(step: u64, x0: f64, y: [f64; 2]) -> serde_json::Value {
        serde_json::to_value(PlantState {
            step,
            time: step as f64 * 0.01,
            x: vec![x0, y[0], 0.0, 0.0],
            x_meas: vec![x0, y[0], 0.0, 0.0],
            u: vec![1.0],
            y: y.to_vec(),
            violation: false,
            max_excess: -1.0,
            fallen: step == 3,
        })
        .unwrap()
    }

    const PS: &str = "safeloop.PlantState";
    const CS: &str = "safeloop.ControllerStep";

    #[test]
    fn a_sim_log_gets_the_models_names_limits_and_reference() {
        use daemon::log::{Record, RunMeta};
        let meta = RunMeta::new("sim")
            .with("plant", "segway")
            .with("controller", "rg-rr")
            .with("period_s", "0.01");
        let model =
            plant::builtin::model("segway", plant::Loop::PreStabilized, Some(0.01)).unwrap();
        let v = model
            .reference_to_input(&nalgebra::DVector::from_column_slice(&[5.0]))
            .unwrap();
        let step = |k: u64| {
            serde_json::to_value(ControllerStep {
                step: k,
                downlink: None,
                r: v.as_slice().to_vec(),
                command: wire::Command::Empty,
                solve_us: 1.0,
                sent: true,
                feasible: false,
            })
            .unwrap()
        };
        let mut msgs = Vec::new();
        for k in 1..=5 {
            msgs.push(("/controller/step", CS, k * 10_000_000, step(k)));
            msgs.push((
                "/plant/state",
                PS,
                k * 10_000_000,
                state(k, 1.0, [0.01, 2.0]),
            ));
        }
        assert_eq!(ControllerStep::SCHEMA_NAME, CS);
        let d = LogDrawing::from_log(&contents(meta, msgs)).unwrap();
        assert_eq!(d.clock, Clock::Steps { period: 0.01 });
        assert_eq!(d.title, "sim log run.mcap: segway / rg-rr");
        let descs: Vec<&str> = d.panels.iter().map(|p| p.desc.as_str()).collect();
        assert_eq!(
            descs,
            [
                "tracked output",
                "tilt [rad]",
                "motor voltage [V]",
                "input v (inner loop)"
            ]
        );
        assert_eq!(d.panels[1].limits, (Some(-0.1), Some(0.1)));
        assert_eq!(d.panels[2].limits, (Some(-11.0), Some(11.0)));
        // The reference, handed to the RG as v, is drawn back in metres.
        let reference = &d.panels[0].lines[0];
        assert_eq!(reference.label, "reference");
        assert!(reference.points.iter().all(|p| (p.1 - 5.0).abs() < 1e-9));
        // C_out x of the true state: the wheel radius times the wheel angle.
        let tracked = &d.panels[0].lines[1];
        assert_eq!(tracked.points[0], (0.01, model.c_out[(0, 0)]));
        assert_eq!(d.panels[0].mark.as_ref().unwrap().1, "fell at 0.03 s");
        // The input is held over its step.
        assert_eq!(d.panels[3].lines[0].points.len(), 10);
        assert_eq!(
            d.panels[3].lines[0].points.last(),
            Some(&(0.060000000000000005, 1.0))
        );
        // No arrivals logged, none derived (the controller steps had no downlink at all).
        assert_eq!(d.links.len(), 1);
        assert_eq!(d.links[0].name, "downlink");
        assert!(d.links[0].arrivals.iter().all(|a| !a.1));
    }

    #[test]
    fn without_a_period_or_with_restarting_steps_the_log_time_is_the_clock() {
        use daemon::log::RunMeta;
        let msgs = |steps: &[u64]| {
            steps
                .iter()
                .enumerate()
                .map(|(i, k)| {
                    let ns = 5_000_000_000 + i as u64 * 20_000_000;
                    ("/plant/state", PS, ns, state(*k, 0.0, [0.0, 0.0]))
                })
                .collect::<Vec<_>>()
        };
        let d = LogDrawing::from_log(&contents(RunMeta::new("plant"), msgs(&[1, 2, 3]))).unwrap();
        assert_eq!(
            d.clock,
            Clock::LogTime {
                t0_ns: 5_000_000_000
            }
        );
        // No model: the state components and y[j], without limits.
        let descs: Vec<&str> = d.panels.iter().map(|p| p.desc.as_str()).collect();
        assert_eq!(descs, ["state x (true)", "y[0]", "y[1]", "input u"]);
        assert_eq!(d.panels[0].lines.len(), 4);
        assert_eq!(d.panels[1].limits, (None, None));
        assert_eq!(d.panels[1].lines[0].points[2], (0.04, 0.0));

        let meta = RunMeta::new("plant").with("period_ms", "10");
        let d = LogDrawing::from_log(&contents(meta.clone(), msgs(&[1, 2, 3]))).unwrap();
        assert_eq!(d.clock, Clock::Steps { period: 0.01 });
        // A second session restarts the steps: the log time keeps them apart.
        let d = LogDrawing::from_log(&contents(meta, msgs(&[1, 2, 1, 2]))).unwrap();
        assert!(matches!(d.clock, Clock::LogTime { .. }));
    }

    #[test]
    fn a_controller_log_derives_the_downlink_from_fresh_measurements() {
        use daemon::log::RunMeta;
        let meta = RunMeta::new("controller")
            .with("plant", "segway")
            .with("controller", "mpc-tracking")
            .with("period_s", "0.01");
        let msgs = (1..=4u64)
            .map(|k| {
                // Step 3 got a stale measurement (of step 1), step 4 none.
                let downlink = match k {
                    3 => Some(1),
                    4 => None,
                    _ => Some(k - 1),
                }
                .map(|s| wire::Downlink {
                    step: s,
                    x: vec![s as f64, 0.0, 0.0, 0.0],
                    u: vec![0.5],
                    s: Vec::new(),
                });
                let json = serde_json::to_value(ControllerStep {
                    step: k,
                    downlink,
                    r: vec![2.0],
                    command: wire::Command::Sequence {
                        q: k,
                        inputs: vec![vec![k as f64], vec![0.0]],
                    },
                    solve_us: 1.0,
                    sent: true,
                    feasible: true,
                })
                .unwrap();
                ("/controller/step", CS, k * 10_000_000, json)
            })
            .collect();
        let d = LogDrawing::from_log(&contents(meta, msgs)).unwrap();
        let descs: Vec<&str> = d.panels.iter().map(|p| p.desc.as_str()).collect();
        assert_eq!(descs, ["tracked output", "input u"]);
        // MPC is handed the reference in output units.
        assert!(d.panels[0].lines[0].points.iter().all(|p| p.1 == 2.0));
        assert_eq!(d.panels[0].lines[1].label, "as received");
        let labels: Vec<&str> = d.panels[1].lines.iter().map(|l| l.label.as_str()).collect();
        assert_eq!(labels, ["as received", "command"]);
        assert_eq!(d.links.len(), 1);
        assert_eq!(
            d.links[0].arrivals,
            [(0.0, true), (0.01, true), (0.02, false), (0.03, false)]
        );
        assert_eq!(d.links[0].stats(), (0.5, 2));
        assert_eq!(d.links[0].lost_runs(Some(0.01)), [(0.02, 0.04)]);
    }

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
