//! Stability margins of the Segway's inner loops at T = 5 ms, the evidence docs/rg-design.md
//! weighs with the speed of each design: the loop u = -K x broken at the plant input,
//! L(z) = K (zI - A_ol)^-1 B_ol on the unit circle. Reported: the gain interval (from the
//! Nyquist crossings of the negative real axis, the Nyquist frequency included, checked against the spectral radius of
//! A_ol - k B_ol K at the interval's ends), the phase margin and the symmetric disk margin
//! α = 1 / max |1/(1 + L) - 1/2| with the gain and phase variations it guarantees.
//!
//! `cargo test -p safeloop-tests --test it rg_nonlinear_margins -- --nocapture`

use nalgebra::{Complex, DMatrix};
use plant::builtin::{
    SEGWAY_K, segway_inner_loop, segway_nonlinear_inner_loop, segway_nonlinear_open_loop,
    segway_open_loop,
};
use plant::lqr::spectral_radius;

const PERIOD: f64 = 0.005;

/// Frequency points on (0, π/T).
const POINTS: usize = 40_000;

/// The margins of one loop.
#[derive(Debug)]
struct Margins {
    /// Gains k on K for which the crossings of the negative real axis bound stability.
    gain: (f64, f64),
    /// Smallest angle between L and -1 where |L| = 1 (degrees).
    phase_deg: f64,
    /// The symmetric disk margin α.
    disk: f64,
}

fn return_ratio(a: &DMatrix<f64>, b: &DMatrix<f64>, k: &DMatrix<f64>, w: f64) -> Complex<f64> {
    let n = a.nrows();
    let z = Complex::from_polar(1.0, w * PERIOD);
    let m = DMatrix::from_fn(n, n, |i, j| {
        let d = if i == j { z } else { Complex::new(0.0, 0.0) };
        d - Complex::new(a[(i, j)], 0.0)
    });
    let bc = DMatrix::from_fn(n, 1, |i, _| Complex::new(b[(i, 0)], 0.0));
    let x = m
        .lu()
        .solve(&bc)
        .expect("z on the unit circle is not an eigenvalue");
    (0..n)
        .map(|i| Complex::new(k[(0, i)], 0.0) * x[(i, 0)])
        .sum()
}

fn margins(a: &DMatrix<f64>, b: &DMatrix<f64>, k: &DMatrix<f64>) -> Margins {
    let nyq = std::f64::consts::PI / PERIOD;
    let ls: Vec<(f64, Complex<f64>)> = (1..POINTS)
        .map(|i| {
            // Log-spaced from 1e-3 rad/s to Nyquist: the loop's crossings sit low.
            let w = 1e-3 * (nyq / 1e-3).powf(i as f64 / POINTS as f64);
            (w, return_ratio(a, b, k, w))
        })
        .collect();
    let (mut lo, mut hi) = (0.0f64, f64::INFINITY);
    let mut phase = f64::INFINITY;
    let mut disk_peak = 0.0f64;
    for pair in ls.windows(2) {
        let ((_, l0), (_, l1)) = (pair[0], pair[1]);
        disk_peak = disk_peak.max((Complex::new(1.0, 0.0) / (l0 + 1.0) - 0.5).norm());
        // A crossing of the negative real axis at -c: the gain 1/c makes the loop marginal.
        if l0.im.signum() != l1.im.signum() {
            let s = l0.im / (l0.im - l1.im);
            let re = l0.re + s * (l1.re - l0.re);
            if re < 0.0 {
                let g = 1.0 / -re;
                if g > 1.0 {
                    hi = hi.min(g);
                } else {
                    lo = lo.max(g);
                }
            }
        }
        if (l0.norm() - 1.0).signum() != (l1.norm() - 1.0).signum() {
            let arg = l0.arg();
            let pm = (std::f64::consts::PI - arg.abs()).to_degrees();
            phase = phase.min(pm);
        }
    }
    // At the Nyquist frequency L is real (z = -1): a crossing there has no sign change of
    // Im L on the grid.
    let l_nyq = return_ratio(a, b, k, nyq);
    if l_nyq.re < 0.0 {
        let g = 1.0 / -l_nyq.re;
        if g > 1.0 {
            hi = hi.min(g);
        } else {
            lo = lo.max(g);
        }
    }
    Margins {
        gain: (lo, hi),
        phase_deg: phase,
        disk: 1.0 / disk_peak,
    }
}

#[test]
fn the_inner_loops_margins_at_5ms() {
    let started = std::time::Instant::now();
    let (a_ol, b_ol) = segway_open_loop(PERIOD).unwrap();
    let (k_dlqr, _) = segway_inner_loop(PERIOD).unwrap();
    let k_printed = DMatrix::from_row_slice(1, 4, &SEGWAY_K);
    let (a_nl, b_nl) = segway_nonlinear_open_loop(PERIOD).unwrap();
    let (k_nl, _) = segway_nonlinear_inner_loop(PERIOD).unwrap();
    let mut all = Vec::new();
    for (name, a, b, k) in [
        ("segway, dlqr at 5 ms", &a_ol, &b_ol, &k_dlqr),
        ("segway, printed A.2 K", &a_ol, &b_ol, &k_printed),
        ("segway-nonlinear, its dlqr at 5 ms", &a_nl, &b_nl, &k_nl),
    ] {
        let m = margins(a, b, k);
        let alpha = m.disk;
        let (g_lo, g_hi) = ((2.0 - alpha) / (2.0 + alpha), (2.0 + alpha) / (2.0 - alpha));
        let disk_phase = (2.0 * (alpha / 2.0).atan()).to_degrees();
        println!(
            "{name}: K = {:?}\n  gain interval [{:.4}, {:.4}] ({:.2} dB down, {:.2} dB up), phase margin {:.2} deg, disk margin {alpha:.4} (gain [{g_lo:.3}, {g_hi:.3}], phase +-{disk_phase:.2} deg)",
            k.as_slice(),
            m.gain.0,
            m.gain.1,
            -20.0 * m.gain.0.log10(),
            20.0 * m.gain.1.log10(),
            m.phase_deg
        );
        // Independent check of the gain interval: A_ol - k B_ol K is Schur stable just inside
        // it and not just outside.
        let rho = |g: f64| spectral_radius(&(a - b * k * g)).unwrap();
        assert!(rho(1.0) < 1.0, "{name}: the nominal loop is unstable");
        assert!(
            rho(m.gain.0 * 1.01) < 1.0 && rho(m.gain.0 * 0.99) > 1.0,
            "{name}: lower gain margin {}",
            m.gain.0
        );
        if m.gain.1.is_finite() {
            assert!(
                rho(m.gain.1 * 0.99) < 1.0 && rho(m.gain.1 * 1.01) > 1.0,
                "{name}: upper gain margin {}",
                m.gain.1
            );
        }
        // Above the nominal gain: the spectral radius at a few gains.
        let above: Vec<(f64, f64)> = [2.0, 5.0, 10.0, 100.0]
            .iter()
            .map(|&g| (g, rho(g)))
            .collect();
        println!("  spectral radius at gains above 1: {above:?}");
        // The disk's gain range is inside the gain interval (the disk is a stricter test).
        assert!(g_lo >= m.gain.0 * (1.0 - 1e-3) && g_hi <= m.gain.1 * (1.0 + 1e-3));
        all.push(m);
    }
    println!("{:.1} s", started.elapsed().as_secs_f64());
}
