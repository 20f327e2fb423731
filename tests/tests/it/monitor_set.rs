//! An independent check of the RG monitor's set M (`governor::monitor::rg_set`) on the Segway.
//!
//! For a pair z = (x, v) held from x, the output at step K is y_K = C̄ Ā^K z + Σ_{j<K} C A^{K-1-j} w_j,
//! so the worst case of row l over every disturbance sequence in W = Bw [-1, 1]^d is reached at
//! its vertices and equals H_l C̄ Ā^K z + Σ_{j<K} ||H_l C A^j Bw||_1. This file computes that by
//! direct iteration (no MOAS code) over a long horizon:
//!
//! * points just inside M (along random rays from the origin to M's boundary) never exceed h;
//! * points just outside M across a constraint row (not the steady-state margin O_ε, which is
//!   a deliberate restriction) have a violating disturbance sequence, and simulating that
//!   sequence on the model shows the violation;
//! * M is larger than Õ∞(0): some safe points just inside M lie outside Õ∞(0), which is one
//!   disturbance too strict on the measured state.

use actuator::Monitor;
use governor::MoasOptions;
use governor::moas::RowOrigin;
use governor::rg::RgDesign;
use nalgebra::{DMatrix, DVector};
use plant::builtin::{self, Loop};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Horizon of the direct check, in steps (the slowest Segway mode has decayed by then).
const HORIZON: usize = 4000;

/// H C A^j Bw for j = 0..HORIZON: how w_{K-1-j} moves H y_K.
fn impulse(d: &RgDesign) -> Vec<DMatrix<f64>> {
    let m = &d.model;
    let hc = &m.h * &m.c;
    let mut p = m.bw.clone();
    (0..=HORIZON)
        .map(|_| {
            let g = &hc * &p;
            p = &m.a * &p;
            g
        })
        .collect()
}

/// max over K <= HORIZON and rows l of the worst-case excess H_l y_K - h_l, and the (K, l) of it.
fn worst_excess(
    d: &RgDesign,
    g: &[DMatrix<f64>],
    x: &DVector<f64>,
    v: &DVector<f64>,
) -> (f64, usize, usize) {
    let m = &d.model;
    let hc = &m.h * &m.c;
    let hdv = &m.h * &m.d * v;
    let bv = &m.b * v;
    let mut xk = x.clone();
    let mut sigma = DVector::<f64>::zeros(m.q());
    let mut best = (f64::NEG_INFINITY, 0, 0);
    for (k, gk) in g.iter().enumerate() {
        let y = &hc * &xk + &hdv;
        for l in 0..m.q() {
            let e = y[l] + sigma[l] - m.h_rhs[l];
            if e > best.0 {
                best = (e, k, l);
            }
            sigma[l] += gk.row(l).iter().map(|a| a.abs()).sum::<f64>();
        }
        xk = &m.a * xk + &bv;
    }
    best
}

#[test]
fn the_monitor_set_is_exactly_the_future_only_safe_set() {
    let started = std::time::Instant::now();
    let model = builtin::model("segway", Loop::PreStabilized, None).unwrap();
    let d = RgDesign::new(model, &MoasOptions::default()).unwrap();
    let mon = Monitor::new(&governor::monitor::rg_set(&d)).unwrap();
    let (n, m) = (d.model.n(), d.model.m());
    let o0 = d.moas.set(0);
    let g = impulse(&d);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let (mut inside, mut outside_rows, mut outside_eps, mut stricter) = (0, 0, 0, 0);
    for _ in 0..60 {
        let dir: Vec<f64> = (0..n + m).map(|_| rng.random_range(-1.0..1.0)).collect();
        let at = |s: f64| -> (Vec<f64>, Vec<f64>) {
            let z: Vec<f64> = dir.iter().map(|c| c * s).collect();
            (z[..n].to_vec(), z[n..].to_vec())
        };
        assert!(
            mon.admits(&at(0.0).0, &at(0.0).1),
            "the origin is admissible"
        );
        // Bisect for the boundary of M along the ray.
        let (mut lo, mut hi) = (0.0, 1.0);
        while {
            let (x, v) = at(hi);
            mon.admits(&x, &v)
        } {
            hi *= 2.0;
        }
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            let (x, v) = at(mid);
            if mon.admits(&x, &v) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let (xi, vi) = at(lo * 0.999);
        let (e, k, l) = worst_excess(
            &d,
            &g,
            &DVector::from_column_slice(&xi),
            &DVector::from_column_slice(&vi),
        );
        assert!(
            e <= 1e-9,
            "inside M but row {l} at step {k} exceeds h by {e:e}"
        );
        inside += 1;
        // Outside Õ∞(0) although safe: Õ∞(0) is one disturbance too strict here.
        let zi = DVector::from_iterator(n + m, xi.iter().chain(&vi).copied());
        if !o0.poly.contains(&zi, 1e-12) {
            stricter += 1;
        }
        // Just outside: which rows of M fail? A constraint row means a real violation.
        let (xo, vo) = at(hi * 1.001);
        let xo_v = DVector::from_column_slice(&xo);
        let vo_v = DVector::from_column_slice(&vo);
        let next = &d.model.a * &xo_v + &d.model.b * &vo_v;
        let zn = DVector::from_iterator(n + m, next.iter().chain(&vo).copied());
        let y0 = &d.model.c * &xo_v + &d.model.d * &vo_v;
        let step0 = (&d.model.h * y0 - &d.model.h_rhs).max() > 0.0;
        let eps_only = !step0
            && (0..o0.rows())
                .filter(|&r| (o0.poly.a.row(r) * &zn)[0] > o0.poly.b[r])
                .all(|r| o0.origin[r] == RowOrigin::Epsilon);
        if eps_only {
            outside_eps += 1;
            continue;
        }
        let (e, k, l) = worst_excess(&d, &g, &xo_v, &vo_v);
        assert!(
            e > 0.0,
            "just outside M across a constraint row, but the worst case stays in Y ({e:e})"
        );
        // Simulate the violating sequence: w_j at the vertex that pushes row l up at step k.
        let mut x = xo_v.clone();
        for j in 0..k {
            let gj = &g[k - 1 - j];
            let w = DVector::from_fn(d.model.bw.ncols(), |c, _| gj[(l, c)].signum());
            x = &d.model.a * x + &d.model.b * &vo_v + &d.model.bw * w;
        }
        let y = &d.model.c * &x + &d.model.d * &vo_v;
        let excess = (d.model.h.row(l) * y)[0] - d.model.h_rhs[l];
        assert!(
            (excess - e).abs() <= 1e-9 * (1.0 + e.abs()) && excess > 0.0,
            "the simulated sequence gives {excess:e}, the worst case says {e:e}"
        );
        outside_rows += 1;
    }
    println!(
        "monitor set: {inside} points just inside safe over {HORIZON} steps ({stricter} of them outside Õ∞(0)); {outside_rows} just outside with a violating disturbance sequence, {outside_eps} outside only the O_ε margin ({:.1} s)",
        started.elapsed().as_secs_f64()
    );
    assert!(
        outside_rows >= 10,
        "too few boundary points on a constraint row"
    );
    assert!(stricter > 0, "Õ∞(0) was expected to be smaller than M");
}
