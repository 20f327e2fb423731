//! Decimation of dense series to their per-pixel envelope, and lines drawn so that a thick
//! stroke stays within its data.

use plotters::coord::types::RangedCoordf64;
use plotters::drawing::DrawingAreaErrorKind;
use plotters::prelude::*;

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
pub(super) fn draw_line<DB: DrawingBackend>(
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

/// A held signal drawn as a staircase: each value lasts until the next sample (and `hold`
/// after the last one).
pub(super) fn stairs(points: &[(f64, f64)], hold: Option<f64>) -> Vec<(f64, f64)> {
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
}
