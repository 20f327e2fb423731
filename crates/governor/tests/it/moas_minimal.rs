//! The redundancy-free Õ∞(i) against the screened sets they replace: the same sets, proven
//! row by row with Clarabel (not the active-set LP the construction uses) and by membership.
//!
//! Bounded by default (Õ∞(0), and the tail set at 10 ms; 1e5 points over the three plants); `SAFELOOP_FULL=1` checks every set and
//! 1e5 points per set.

use std::time::{Duration, Instant};

use governor::lp::{self, LpOutcome};
use governor::moas::RowOrigin;
use governor::{Moas, MoasOptions, MoasSet};
use nalgebra::{DMatrix, DVector};
use plant::LinearModel;
use plant::builtin::{self, Loop};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn full() -> bool {
    std::env::var("SAFELOOP_FULL").is_ok_and(|v| v == "1")
}

fn both(model: &LinearModel, exact: usize) -> (Moas, Moas) {
    let opts = MoasOptions {
        exact_blackouts: exact,
        ..Default::default()
    };
    let start = Instant::now();
    let minimal = Moas::build(model, &opts).unwrap();
    println!(
        "{}: minimal sets built in {:?}",
        model.name,
        start.elapsed()
    );
    let screened = Moas::build(
        model,
        &MoasOptions {
            minimal: false,
            ..opts
        },
    )
    .unwrap();
    (minimal, screened)
}

/// max a'z over the set, by Clarabel.
fn support(set: &MoasSet, a: &DVector<f64>) -> f64 {
    match lp::maximize(a, &set.poly.a, &set.poly.b) {
        LpOutcome::Optimal(v, _) => v,
        other => panic!("support LP: {other:?}"),
    }
}

/// Every row of the screened set is either a row of the minimal one (same origin and bound) or
/// implied by it; every row of the minimal set is a row of the screened one and not implied by
/// the other minimal rows. Together: the same set, and no row to spare.
fn check_rows(label: &str, minimal: &MoasSet, screened: &MoasSet) {
    let find = |o: &RowOrigin, set: &MoasSet| set.origin.iter().position(|p| p == o);
    for (j, o) in minimal.origin.iter().enumerate() {
        // O_ε rows are matched by their normal (several share the origin tag).
        let k = match o {
            RowOrigin::Step { .. } => find(o, screened).expect("a minimal row the screening lacks"),
            RowOrigin::Epsilon => (0..screened.rows())
                .find(|&k| {
                    screened.origin[k] == RowOrigin::Epsilon
                        && (screened.poly.a.row(k) - minimal.poly.a.row(j)).amax() < 1e-12
                })
                .expect("an O_ε row the screening lacks"),
        };
        assert!(
            (screened.poly.b[k] - minimal.poly.b[j]).abs() < 1e-12,
            "{label}: row {o:?} has bound {} here, {} screened",
            minimal.poly.b[j],
            screened.poly.b[k]
        );
        // Not implied by the other minimal rows: dropping it enlarges the set.
        let keep: Vec<bool> = (0..minimal.rows()).map(|r| r != j).collect();
        let others = minimal.poly.select(&keep);
        let a = minimal.poly.a.row(j).transpose();
        let probe = others.stacked(
            &DMatrix::from_row_slice(1, a.len(), a.as_slice()),
            &DVector::from_element(1, minimal.poly.b[j] + 1.0),
        );
        let v = match probe.support(&a) {
            LpOutcome::Optimal(v, _) => v,
            other => panic!("{label}: {other:?}"),
        };
        assert!(
            v > minimal.poly.b[j] - 1e-9,
            "{label}: row {o:?} is implied by the others ({v} < {})",
            minimal.poly.b[j]
        );
    }
    for k in 0..screened.rows() {
        let a = screened.poly.a.row(k).transpose();
        let v = support(minimal, &a);
        assert!(
            v <= screened.poly.b[k] + 1e-9,
            "{label}: dropped row {:?} is not implied: max {v} > {}",
            screened.origin[k],
            screened.poly.b[k]
        );
    }
}

/// Points near the boundary (on random rays from the interior point 0, within ±1e-3 of the
/// screened set's boundary): both descriptions say the same, except within 1e-9 of a facet.
fn check_membership(label: &str, minimal: &MoasSet, screened: &MoasSet, points: usize, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let dim = screened.poly.dim();
    let (mut inside, mut compared) = (0usize, 0usize);
    for _ in 0..points {
        let d = DVector::from_fn(dim, |_, _| rng.random_range(-1.0..1.0));
        let ad = &screened.poly.a * &d;
        let t_max = (0..screened.rows())
            .filter(|&j| ad[j] > 0.0)
            .map(|j| screened.poly.b[j] / ad[j])
            .fold(f64::INFINITY, f64::min);
        assert!(t_max.is_finite(), "{label}: unbounded along {d}");
        let z = &d * (t_max * (1.0 + rng.random_range(-1e-3..1e-3)));
        let (vs, vm) = (
            screened.poly.max_violation(&z),
            minimal.poly.max_violation(&z),
        );
        if vs.abs() < 1e-9 || vm.abs() < 1e-9 {
            continue;
        }
        assert_eq!(
            vs <= 0.0,
            vm <= 0.0,
            "{label}: membership differs at {z} ({vs} vs {vm})"
        );
        compared += 1;
        inside += (vs <= 0.0) as usize;
    }
    // Both sides of the boundary are sampled, and almost no point falls in the tolerance band.
    assert!(
        compared >= points * 99 / 100,
        "{label}: {compared} of {points}"
    );
    assert!(
        inside > points / 5 && inside < points * 4 / 5,
        "{label}: {inside} inside"
    );
}

fn check_model(model: &LinearModel, exact: usize, points_total: usize, picked: &[usize]) {
    let start = Instant::now();
    let (minimal, screened) = both(model, exact);
    let picked: Vec<usize> = if full() {
        (0..=exact).chain([usize::MAX]).collect()
    } else {
        picked.to_vec()
    };
    let per_set = if full() {
        100_000
    } else {
        points_total.div_ceil(picked.len())
    };
    for (n, &i) in picked.iter().enumerate() {
        let label = format!("{} i = {i}", model.name);
        let (m, s) = (minimal.set(i), screened.set(i));
        println!(
            "{label}: {} rows (t_i = {}) instead of {} (t_i <= {})",
            m.rows(),
            m.t_star,
            s.rows(),
            s.t_star
        );
        assert!(m.rows() <= s.rows());
        check_rows(&label, m, s);
        check_membership(&label, m, s, per_set, 17 + n as u64);
    }
    // The same from rest: the u-rows of both give one interval of admissible constant inputs.
    for &i in &picked {
        let interval = |set: &MoasSet| {
            let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
            for r in 0..set.rows() {
                let g = set.g_u[(r, 0)];
                if g > 1e-14 {
                    hi = hi.min(set.poly.b[r] / g);
                } else if g < -1e-14 {
                    lo = lo.max(set.poly.b[r] / g);
                }
            }
            (lo, hi)
        };
        let (a, b) = (interval(minimal.set(i)), interval(screened.set(i)));
        assert!(
            (a.0 - b.0).abs() <= 1e-9 && (a.1 - b.1).abs() <= 1e-9,
            "{} i = {i}: step from rest {a:?} vs {b:?}",
            model.name
        );
    }
    // A bound, not the expected time (~15 s for the Segway at 10 ms on a quiet core): the
    // other tests of the binary share the two cores.
    let limit = if full() { 1200 } else { 90 };
    assert!(
        start.elapsed() < Duration::from_secs(limit),
        "{}: {:?}",
        model.name,
        start.elapsed()
    );
}

#[test]
fn minimal_segway_sets_equal_the_screened_ones() {
    let model = builtin::model("segway", Loop::PreStabilized, None).unwrap();
    check_model(&model, 20, 40_000, &[0, usize::MAX]);
}

#[test]
fn minimal_segway_sets_at_5ms_equal_the_screened_ones() {
    let model = builtin::model("segway", Loop::PreStabilized, Some(0.005)).unwrap();
    check_model(&model, if full() { 20 } else { 4 }, 30_000, &[0]);
}

#[test]
fn minimal_double_integrator_sets_equal_the_screened_ones() {
    let model = builtin::model("double-integrator", Loop::PreStabilized, None).unwrap();
    check_model(&model, 20, 30_000, &[0, 1, 20, usize::MAX]);
}
