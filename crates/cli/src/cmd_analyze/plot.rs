//! The drawings of `safeloop analyze`: error evolutions and tails (thesis Figs. 2.3-2.6),
//! arrival probabilities over power (6.2), error covariance against power (Figs. 6.6-6.8).

use std::path::Path;

use anyhow::{Result, anyhow};
use estimation::arrivals;
use estimation::channel::{Channel, outcome_label};
use estimation::intermittent::{Arrivals, ScalarEstimator};
use estimation::{lyapunov, mean_square};
use plotters::prelude::*;

use super::report::{PowerReport, TailsReport};

const PALETTE: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
];

fn err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("{e}")
}

/// Error evolution against a Gaussian of the same variance, the CCDF of |e| on log-log axes
/// with the power law of the tail exponent, and (scalar systems) the stability regions over
/// (gamma, A - KC).
pub fn tails(
    png: &Path,
    r: &TailsReport,
    errors: &[f64],
    scalar: Option<(f64, f64)>,
) -> Result<()> {
    crate::plot::ensure_font();
    let root = BitMapBackend::new(png, (1200, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (top, bottom) = root.split_vertically(450);
    let (left, right) = bottom.split_horizontally(600);
    if errors.is_empty() {
        top.titled(
            "no stationary error: the Lyapunov exponent is not negative",
            ("sans-serif", 22),
        )
        .map_err(err)?;
    } else {
        evolution(&top, errors)?;
        ccdf(&left, r, errors)?;
    }
    if let Some((a, a_kc)) = scalar {
        regions(&right, a, a_kc, r.arrival)?;
    }
    root.present().map_err(err)
}

fn evolution(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    errors: &[f64],
) -> Result<()> {
    let n = errors.len().min(1000);
    let sigma = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    // A = 0 and no arrivals: e(t+1) = w(t), i.i.d. N(0, sigma^2).
    let white = ScalarEstimator {
        a: 0.0,
        c: 1.0,
        k: 0.0,
        q: sigma * sigma,
        r: 0.0,
    };
    let gauss = white.simulate(Arrivals::Bernoulli(0.0), 0, n, 99);
    let ymax = errors[..n]
        .iter()
        .chain(&gauss)
        .map(|v| v.abs())
        .fold(1e-9, f64::max)
        * 1.05;
    let mut chart = ChartBuilder::on(area)
        .caption(
            "error evolution vs a Gaussian of the same variance (Fig. 2.3)",
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..n as f64, -ymax..ymax)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("step")
        .y_desc("e")
        .draw()
        .map_err(err)?;
    chart
        .draw_series(LineSeries::new(
            gauss.iter().enumerate().map(|(i, v)| (i as f64, *v)),
            PALETTE[1],
        ))
        .map_err(err)?
        .label("Gaussian, same variance")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], PALETTE[1]));
    chart
        .draw_series(LineSeries::new(
            errors[..n].iter().enumerate().map(|(i, v)| (i as f64, *v)),
            PALETTE[0],
        ))
        .map_err(err)?
        .label("estimation error")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], PALETTE[0]));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    Ok(())
}

fn ccdf(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    r: &TailsReport,
    errors: &[f64],
) -> Result<()> {
    let mut abs: Vec<f64> = errors
        .iter()
        .map(|e| e.abs())
        .filter(|v| *v > 0.0)
        .collect();
    abs.sort_unstable_by(|a, b| b.total_cmp(a));
    let n = abs.len() as f64;
    // Log-spaced ranks keep the drawing small.
    let mut pts = Vec::new();
    let mut k = 1.0f64;
    while (k as usize) <= abs.len() {
        pts.push((abs[k as usize - 1], k / n));
        k = (k * 1.05).max(k + 1.0);
    }
    let (xmin, xmax) = (abs[abs.len() - 1].max(abs[0] * 1e-4), abs[0] * 1.2);
    let ymin = (1.0 / n).max(1e-12);
    let mut chart = ChartBuilder::on(area)
        .caption("P(|e| > x)", ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d((xmin..xmax).log_scale(), (ymin..1.0).log_scale())
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("x")
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .draw()
        .map_err(err)?;
    chart
        .draw_series(LineSeries::new(
            pts.iter().copied().filter(|p| p.0 >= xmin),
            PALETTE[0],
        ))
        .map_err(err)?
        .label("simulated")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], PALETTE[0]));
    let sigma = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    let gauss = (0..200).map(|i| {
        let x = xmin * (xmax / xmin).powf(i as f64 / 199.0);
        (
            x,
            (2.0 * (1.0 - estimation::stats::normal_cdf(x / sigma))).max(ymin),
        )
    });
    chart
        .draw_series(LineSeries::new(gauss, PALETTE[1]))
        .map_err(err)?
        .label("Gaussian, same variance")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], PALETTE[1]));
    let alpha = r.tail_exponent.or(r.hill.map(|h| h.estimate));
    // The power law is anchored where the run's CCDF is 1e-3, inside the tail.
    let anchor = pts.iter().min_by(|a, b| {
        (a.1.ln() - 1e-3f64.ln())
            .abs()
            .total_cmp(&(b.1.ln() - 1e-3f64.ln()).abs())
    });
    if let (Some(alpha), Some(&(x0, y0))) = (alpha, anchor) {
        let law = (0..50)
            .map(|i| {
                let x = x0 / 3.0 * (3.0 * xmax / x0).powf(i as f64 / 49.0);
                (x, y0 * (x / x0).powf(-alpha))
            })
            .take_while(|p| p.1 >= ymin && p.0 <= xmax);
        chart
            .draw_series(LineSeries::new(law, PALETTE[2]))
            .map_err(err)?
            .label(format!("x^-{alpha:.2}"))
            .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], PALETTE[2]));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    Ok(())
}

fn regions(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    a: f64,
    a_kc: f64,
    gamma: f64,
) -> Result<()> {
    let span = (a.abs() + 0.5).max(a_kc.abs() + 0.5);
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!("stability regions, A = {a} (Fig. 2.4)"),
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..1.0, -span..span)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("arrival rate gamma")
        .y_desc("A - KC")
        .draw()
        .map_err(err)?;
    let (nx, ny) = (120, 120);
    let light = RGBColor(190, 215, 240);
    let dark = RGBColor(70, 130, 190);
    let cells = (0..nx)
        .flat_map(|i| (0..ny).map(move |j| (i, j)))
        .filter_map(|(i, j)| {
            let g = (i as f64 + 0.5) / nx as f64;
            let f = -span + 2.0 * span * (j as f64 + 0.5) / ny as f64;
            let color = if mean_square::scalar_factor(a, f, g) < 1.0 {
                dark
            } else if lyapunov::scalar_exponent(a, f, g) < 0.0 {
                light
            } else {
                return None;
            };
            let (x0, y0) = (
                i as f64 / nx as f64,
                -span + 2.0 * span * j as f64 / ny as f64,
            );
            Some(Rectangle::new(
                [
                    (x0, y0),
                    (x0 + 1.0 / nx as f64, y0 + 2.0 * span / ny as f64),
                ],
                color.filled(),
            ))
        });
    chart.draw_series(cells).map_err(err)?;
    chart
        .draw_series(std::iter::once(Circle::new(
            (gamma, a_kc),
            6,
            BLACK.filled(),
        )))
        .map_err(err)?;
    chart
        .draw_series(std::iter::once(Rectangle::new(
            [(0.0, 0.0), (0.0, 0.0)],
            dark.filled(),
        )))
        .map_err(err)?
        .label("mean-square stable")
        .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], dark.filled()));
    chart
        .draw_series(std::iter::once(Rectangle::new(
            [(0.0, 0.0), (0.0, 0.0)],
            light.filled(),
        )))
        .map_err(err)?
        .label("bounded in probability only")
        .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], light.filled()));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    Ok(())
}

/// The four outcome probabilities of two sensors as sensor 2's power sweeps 0..2 P_2.
pub fn arrivals(png: &Path, channel: &Channel, powers: &[f64]) -> Result<()> {
    crate::plot::ensure_font();
    let root = BitMapBackend::new(png, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let top = (2.0 * powers[1]).max(1.0);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "{} receiver, alpha {}, noise {}, P1 = {}",
                channel.receiver, channel.alpha, channel.noise, powers[0]
            ),
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..top, 0.0..1.0)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("P2")
        .y_desc("probability")
        .draw()
        .map_err(err)?;
    for mask in 0..4u32 {
        let pts: Vec<(f64, f64)> = (0..=200)
            .filter_map(|i| {
                let p2 = top * i as f64 / 200.0;
                arrivals::closed_form(channel, &[powers[0], p2])
                    .ok()
                    .map(|p| (p2, p[mask as usize]))
            })
            .collect();
        let color = PALETTE[mask as usize];
        chart
            .draw_series(LineSeries::new(pts, color))
            .map_err(err)?
            .label(format!("p{}", outcome_label(mask, 2)))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], color));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    root.present().map_err(err)
}

/// Mean Tr P against mean transmit power, one curve per policy (Figs. 6.6-6.8).
pub fn power(png: &Path, r: &PowerReport) -> Result<()> {
    crate::plot::ensure_font();
    let root = BitMapBackend::new(png, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let pts = r.policies.iter().flat_map(|c| c.points.iter());
    let (xmax, ymin, ymax) = pts.fold((0.0f64, f64::INFINITY, 0.0f64), |(x, lo, hi), p| {
        (
            x.max(p.mean_power),
            lo.min(p.mean_trace),
            hi.max(p.mean_trace),
        )
    });
    let ymin = if ymin.is_finite() { ymin * 0.9 } else { 0.0 };
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{}: mean Tr P vs mean power ({:?})", r.system, r.horizon),
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(
            0.0..(xmax * 1.05).max(0.1),
            ymin..(ymax * 1.05).max(ymin + 1e-6),
        )
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("mean transmit power / P_max")
        .y_desc("mean Tr P(t+1|t)")
        .draw()
        .map_err(err)?;
    for (i, c) in r.policies.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        let mut line: Vec<(f64, f64)> = c
            .points
            .iter()
            .map(|p| (p.mean_power, p.mean_trace))
            .collect();
        line.sort_by(|a, b| a.0.total_cmp(&b.0));
        chart
            .draw_series(LineSeries::new(line.clone(), color.stroke_width(2)))
            .map_err(err)?
            .label(c.name.clone())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], color));
        chart
            .draw_series(line.into_iter().map(|p| Circle::new(p, 4, color.filled())))
            .map_err(err)?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(err)?;
    root.present().map_err(err)
}
