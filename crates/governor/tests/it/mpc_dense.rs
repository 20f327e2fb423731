//! The dense active-set solver of problem 4.15 with Õ∞ against Clarabel on the same problems:
//! random instances, warm against cold starts along a closed loop, and infeasible states.

use crate::common::{active_rows, kkt, kkt_residuals};

use std::sync::Arc;

use governor::mpc::{MpcDesign, MpcOptions, QpSolution, QpStatus, Terminal, TrackingQp, Variant};
use nalgebra::DVector;
use plant::Loop;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The benchmark's configuration: Segway open loop, T = 5 ms, N = 50, Õ∞.
fn design() -> Arc<MpcDesign> {
    let model = plant::builtin::model("segway", Loop::OpenLoop, Some(0.005)).unwrap();
    let opts = MpcOptions {
        horizon: 50,
        terminal: Terminal::Moas,
        ..MpcOptions::segway()
    };
    MpcDesign::new(&model, &opts).unwrap()
}

fn clarabel(d: &MpcDesign) -> TrackingQp {
    TrackingQp::clarabel(d.template(Variant::Tracking).unwrap()).unwrap()
}

fn random_state(rng: &mut ChaCha8Rng) -> DVector<f64> {
    DVector::from_row_slice(&[
        rng.random_range(-5.0..5.0),
        rng.random_range(-0.06..0.06),
        rng.random_range(-2.0..2.0),
        rng.random_range(-0.5..0.5),
    ])
}

#[test]
fn dense_matches_clarabel_on_random_feasible_instances() {
    let d = design();
    let mut dense = d.qp(Variant::Tracking).unwrap();
    let mut reference = clarabel(&d);
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let (mut checked, mut tries, mut constrained) = (0, 0, 0);
    let (mut worst_u, mut worst_obj) = (0.0f64, 0.0f64);
    let (mut worst_abs, mut worst_kkt, mut certified, mut dense_higher) = (0.0f64, 0.0f64, 0, 0);
    while checked < 150 {
        tries += 1;
        assert!(tries < 2000, "too few feasible instances");
        let x0 = random_state(&mut rng);
        let r = [rng.random_range(-1.0..1.0) * if checked % 2 == 0 { 0.05 } else { 2.0 }];
        let th = d.theta_for(&r).unwrap();
        let xr = &d.m_x * &th;
        let want = reference.solve(&x0, &th, &xr, &d).unwrap();
        let before = dense.dense_stats();
        let got = dense.solve(&x0, &th, &xr, &d).unwrap();
        let after = dense.dense_stats();
        assert_eq!(
            after.solves,
            before.solves + 1,
            "the dense path was not tried"
        );
        if want.status != QpStatus::Optimal {
            assert_eq!(got.status, want.status, "instance {tries}");
            continue;
        }
        assert_eq!(got.status, QpStatus::Optimal);
        assert_eq!(
            after.fallbacks, before.fallbacks,
            "instance {checked}: the dense solve fell back ({after:?})"
        );
        let du = got
            .u
            .iter()
            .zip(&want.u)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).amax()))
            .max((&got.theta - &want.theta).amax());
        let dobj = (got.objective - want.objective).abs() / want.objective.abs().max(1.0);
        // Clarabel stops at a duality gap of ~1e-11 relative, which leaves ~1e-6 in the flat
        // directions of this cost (|z| ~ 10): the tolerance is tests/mpc.rs's, 1e-6 max(1, |z|).
        let scale = DVector::from_column_slice(&want.z).amax().max(1.0);
        assert!(
            du <= 1e-6 * scale,
            "instance {checked}: |u - u_clarabel|, |θ - θ_clarabel| up to {du:e} (scale {scale})"
        );
        assert!(
            dobj <= 1e-8,
            "instance {checked}: objective {} vs Clarabel {} (relative {dobj:e})",
            got.objective,
            want.objective
        );
        // The dense solution itself, certified without either solver: the KKT system of the
        // rows it leaves active, solved by LU, must give a feasible point with multipliers >= 0
        // (then it is THE optimum of this strictly convex problem) and agree with it.
        let data = reference.data(&x0, &th, &xr);
        let z = DVector::from_column_slice(&got.z);
        let active = active_rows(&data, &z, 1e-9);
        match kkt(&data, &active) {
            Some((zk, lam))
                if {
                    let (feas, lam_min) = kkt_residuals(&data, &zk, &lam, &active);
                    feas <= 1e-9 && lam_min >= -1e-6
                } =>
            {
                let err = (&z - &zk).amax();
                assert!(
                    err <= 1e-9 * zk.amax().max(1.0),
                    "instance {checked}: |z - z_kkt| = {err:e}"
                );
                worst_kkt = worst_kkt.max(err);
                certified += 1;
            }
            // Singular KKT or a row at 1e-9 that is not binding: no certificate.
            _ => {}
        }
        worst_abs = worst_abs.max(du);
        if got.objective > want.objective {
            dense_higher += 1;
        }
        worst_u = worst_u.max(du / scale);
        worst_obj = worst_obj.max(dobj);
        constrained += usize::from(!active.is_empty());
        checked += 1;
    }
    println!(
        "{checked} instances ({tries} tried): worst |du|, |dθ| {worst_abs:.1e} (relative to max(1, |z|): {worst_u:.1e}), worst relative objective {worst_obj:.1e}, dense objective above Clarabel's in {dense_higher}; {certified} certified by the KKT solve (worst |z - z_kkt| {worst_kkt:.1e}); {constrained} with active rows; {:?}",
        dense.dense_stats()
    );
    assert!(certified >= 100, "only {certified} KKT certificates");
    assert!(
        constrained >= 30,
        "too few constrained instances: {constrained}"
    );
}

/// The closed loop of the benchmark (perfect channel, u(0) applied), driven by `qp`: the
/// state, θ_r, x̄_r and the solution of every step.
type Step = (DVector<f64>, DVector<f64>, DVector<f64>, QpSolution);

fn closed_loop(d: &MpcDesign, qp: &mut TrackingQp, steps: u64, segment: u64) -> Vec<Step> {
    let m = &d.model;
    let mut x = DVector::zeros(d.n());
    let mut out = Vec::new();
    for t in 1..=steps {
        let r = [[1.0], [-1.0], [2.0], [0.0]][(t / segment) as usize % 4];
        let th = d.theta_for(&r).unwrap();
        let xr = &d.m_x * &th;
        let sol = qp.solve(&x, &th, &xr, d).unwrap();
        assert_eq!(sol.status, QpStatus::Optimal, "step {t}");
        let next = &m.a * &x + &m.b * &sol.u[0];
        out.push((x, th, xr, sol));
        x = next;
    }
    out
}

#[test]
fn closed_loop_solutions_are_certified_where_they_differ_from_clarabel() {
    // Along the closed loop the two solvers differ by up to ~1e-3 in u: Clarabel's relative
    // gap (1e-11 of |V| ~ 1e7) leaves that much in the flattest directions of the cost. The
    // dense solution is the accurate one: its active rows give a KKT certificate that agrees
    // with it to ~1e-10, and its objective is never above Clarabel's.
    let d = design();
    let mut dense = d.qp(Variant::Tracking).unwrap();
    let mut reference = clarabel(&d);
    // The benchmark's run: 1,600 steps, references changing every 400.
    let run = closed_loop(&d, &mut dense, 1600, 400);
    let mut gaps: Vec<(f64, usize)> = Vec::new();
    for (t, (x, th, xr, sol)) in run.iter().enumerate() {
        let want = reference.solve(x, th, xr, &d).unwrap();
        assert_eq!(want.status, QpStatus::Optimal);
        let du = sol
            .u
            .iter()
            .zip(&want.u)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).amax()));
        let rel = (sol.objective - want.objective) / want.objective.abs().max(1.0);
        assert!(
            rel <= 1e-10,
            "step {t}: dense objective {} above Clarabel's {} (relative {rel:e})",
            sol.objective,
            want.objective
        );
        gaps.push((du, t));
    }
    gaps.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut certified = 0;
    // The ten largest gaps and every 160th step.
    let picks: Vec<usize> = gaps[..10]
        .iter()
        .map(|g| g.1)
        .chain((0..run.len()).step_by(160))
        .collect();
    let mut worst = 0.0f64;
    for &t in &picks {
        let (x, th, xr, sol) = &run[t];
        let data = reference.data(x, th, xr);
        let z = DVector::from_column_slice(&sol.z);
        let active = active_rows(&data, &z, 1e-9);
        let (zk, lam) = kkt(&data, &active).expect("nonsingular KKT system");
        let (feas, lam_min) = kkt_residuals(&data, &zk, &lam, &active);
        assert!(feas <= 1e-9, "step {t}: KKT point infeasible by {feas:e}");
        assert!(lam_min >= -1e-6, "step {t}: multiplier {lam_min:e}");
        let err = (&z - &zk).amax();
        assert!(
            err <= 1e-9 * zk.amax().max(1.0),
            "step {t}: |z - z_kkt| = {err:e}"
        );
        worst = worst.max(err);
        certified += 1;
    }
    println!(
        "1600 closed-loop steps: largest |u_dense - u_clarabel| {:.1e}; {certified} steps certified (the 10 largest gaps, every 160th step), worst |z - z_kkt| {worst:.1e}; {:?}",
        gaps[0].0,
        dense.dense_stats()
    );
    assert_eq!(dense.dense_stats().fallbacks, 0);
}

#[test]
fn warm_and_cold_starts_give_the_same_solution() {
    let d = design();
    let mut warm = d.qp(Variant::Tracking).unwrap();
    let mut cold = d.qp(Variant::Tracking).unwrap();
    cold.set_warm_start(false);
    let a: Vec<QpSolution> = closed_loop(&d, &mut warm, 400, 100)
        .into_iter()
        .map(|s| s.3)
        .collect();
    let mut it_cold = 0u64;
    let mut worst = 0.0f64;
    let m = &d.model;
    let mut x = DVector::zeros(d.n());
    for (t, sa) in a.iter().enumerate() {
        let r = [[1.0], [-1.0], [2.0], [0.0]][((t + 1) / 100) % 4];
        let th = d.theta_for(&r).unwrap();
        let xr = &d.m_x * &th;
        let sb = cold.solve(&x, &th, &xr, &d).unwrap();
        assert_eq!(sb.status, QpStatus::Optimal);
        it_cold += u64::from(sb.iterations);
        let du =
            sa.z.iter()
                .zip(&sb.z)
                .fold(0.0f64, |mx, (p, q)| mx.max((p - q).abs()));
        assert!(du <= 1e-8, "step {}: warm and cold differ by {du:e}", t + 1);
        worst = worst.max(du);
        x = &m.a * &x + &m.b * &sa.u[0];
    }
    let (sw, sc) = (warm.dense_stats(), cold.dense_stats());
    println!(
        "400 closed-loop steps: worst |z_warm - z_cold| {worst:.1e}; iterations warm {} / cold {it_cold}; warm {sw:?}; cold {sc:?}",
        sw.iterations
    );
    assert_eq!(sw.fallbacks, 0, "{sw:?}");
    assert_eq!(sc.fallbacks, 0, "{sc:?}");
    assert!(sw.iterations < it_cold, "the warm start saved nothing");
}

#[test]
fn infeasible_states_are_reported_infeasible() {
    let d = design();
    let mut dense = d.qp(Variant::Tracking).unwrap();
    let mut reference = clarabel(&d);
    let th = DVector::zeros(d.n_theta());
    let xr = DVector::zeros(d.n());
    // Tilted past the limit, and falling too fast to be caught.
    for x0 in [
        [0.0, 0.3, 0.0, 0.0],
        [0.0, 0.05, 0.0, 6.0],
        [0.0, -0.09, 0.0, -4.0],
    ] {
        let x0 = DVector::from_row_slice(&x0);
        let want = reference.solve(&x0, &th, &xr, &d).unwrap();
        assert_eq!(want.status, QpStatus::Infeasible, "Clarabel on {x0}");
        let before = dense.dense_stats();
        let got = dense.solve(&x0, &th, &xr, &d).unwrap();
        assert_eq!(got.status, QpStatus::Infeasible, "{x0}");
        assert_eq!(dense.dense_stats().infeasible, before.infeasible + 1);
    }
    // And a feasible solve afterwards is not disturbed by the failed warm start.
    let x0 = DVector::from_row_slice(&[0.5, 0.0, 0.0, 0.0]);
    let got = dense.solve(&x0, &th, &xr, &d).unwrap();
    let want = reference.solve(&x0, &th, &xr, &d).unwrap();
    assert_eq!(got.status, QpStatus::Optimal);
    assert!((&got.u[0] - &want.u[0]).amax() <= 1e-6);
}
