//! MPC for Tracking design and QP: the Riccati terminal cost, the terminal set for tracking, an
//! independent check of every Clarabel solution, and the errors for bad input.

use crate::common::{active_rows, kkt, kkt_residuals};

use governor::GovernorError;
use governor::mpc::{MpcDesign, MpcOptions, MpcTracking, Terminal, Variant};
use nalgebra::{DMatrix, DVector};
use plant::Loop;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use wire::Downlink;

fn segway() -> plant::LinearModel {
    plant::builtin::model("segway", Loop::OpenLoop, None).unwrap()
}

fn opts(horizon: usize, terminal: Terminal) -> MpcOptions {
    MpcOptions {
        horizon,
        terminal,
        ..MpcOptions::segway()
    }
}

#[test]
fn riccati_cost_and_steady_states_satisfy_assumption_4_1() {
    let model = segway();
    let d = MpcDesign::new(&model, &opts(10, Terminal::SteadyState)).unwrap();
    let ak = &model.a + &model.b * &d.k;
    // Item 3: P = (A+BK)' P (A+BK) + Q + K' R K.
    let res = &d.p - (ak.transpose() * &d.p * &ak + &d.q + d.k.transpose() * &d.r * &d.k);
    assert!(
        res.amax() < 1e-6 * d.p.amax(),
        "Lyapunov residual {}",
        res.amax()
    );
    assert!(governor::moas::spectral_radius(&ak) < 1.0);
    // Eq. 4.8: (A - I) x̄ + B ū = 0 for every θ, and r = 1 m maps to x̄ = (1 / 0.034, 0, 0, 0).
    let ss = (&model.a - DMatrix::identity(4, 4)) * &d.m_x + &model.b * &d.m_u;
    assert!(ss.amax() < 1e-12);
    let th = d.theta_for(&[1.0]).unwrap();
    let xb = &d.m_x * th;
    assert!(
        (xb[0] - 1.0 / 0.034).abs() < 1e-9 && xb.rows(1, 3).amax() < 1e-9,
        "{xb}"
    );
}

#[test]
fn terminal_set_is_invariant_and_admissible_under_the_auxiliary_law() {
    let model = segway();
    let d = MpcDesign::new(&model, &opts(5, Terminal::Moas)).unwrap();
    let t = d.terminal_rows.as_ref().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut inside = 0;
    let lv = &d.m_u - &d.k * &d.m_x;
    for _ in 0..4000 {
        let th = DVector::from_fn(1, |_, _| rng.random_range(-60.0..60.0));
        let v = &lv * &th;
        let xb = &d.m_x * &th;
        let mut x = &xb
            + DVector::from_row_slice(&[
                rng.random_range(-3.0..3.0),
                rng.random_range(-0.1..0.1),
                rng.random_range(-3.0..3.0),
                rng.random_range(-1.0..1.0),
            ]);
        let member = |x: &DVector<f64>| (&t.g_x * x + &t.g_v * &v - &t.b).max() <= 1e-9;
        if !member(&x) {
            continue;
        }
        inside += 1;
        // Under u = ū + K (x - x̄) the state stays in the set and the constraints hold.
        for _ in 0..400 {
            let u = &v + &d.k * &x;
            let y = model.output(&x, &u);
            assert!(
                model.excess(&y).max() <= 1e-9,
                "constraint violated from the set"
            );
            x = &model.a * &x + &model.b * &u;
            assert!(member(&x), "left the terminal set");
        }
    }
    assert!(inside > 50, "only {inside} samples fell in the set");
}

#[test]
fn clarabel_matches_an_independent_kkt_solve_on_100_random_instances() {
    let model = segway();
    for terminal in [Terminal::Moas, Terminal::SteadyState, Terminal::None] {
        let d = MpcDesign::new(&model, &opts(20, terminal)).unwrap();
        // Terminal::None stands for the Networked MPC problem (θ fixed to the set-point).
        let variant = if terminal == Terminal::None {
            Variant::NetworkedHard
        } else {
            Variant::Tracking
        };
        let mut qp = d.qp(variant).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let (mut checked, mut with_active, mut tries) = (0, 0, 0);
        let mut worst = 0.0f64;
        // Infeasible instance, singular KKT, wrong active-set guess.
        let mut skipped = [0usize; 3];
        while checked < 100 {
            tries += 1;
            assert!(tries < 1000, "too few usable instances: {skipped:?}");
            let x0 = DVector::from_row_slice(&[
                rng.random_range(-5.0..5.0),
                rng.random_range(-0.06..0.06),
                rng.random_range(-2.0..2.0),
                rng.random_range(-0.5..0.5),
            ]);
            // Small references leave the constraints inactive; large ones activate them.
            let r = [rng.random_range(-1.0..1.0) * if checked % 2 == 0 { 0.05 } else { 2.0 }];
            let th = d.theta_for(&r).unwrap();
            let xr = &d.m_x * &th;
            let sol = qp.solve(&x0, &th, &xr, &d).unwrap();
            if sol.status != governor::mpc::QpStatus::Optimal {
                skipped[0] += 1;
                continue;
            }
            let data = qp.data(&x0, &th, &xr);
            let z = DVector::from_column_slice(&sol.z);
            let active = active_rows(&data, &z, 1e-7);
            let Some((zk, lam)) = kkt(&data, &active) else {
                skipped[1] += 1;
                continue;
            };
            // The KKT point is a certified optimum: feasible, multipliers of the active
            // inequalities >= 0 (P z + q + A' λ = 0). Then it is THE optimum (strictly convex).
            let (feas, lam_min) = kkt_residuals(&data, &zk, &lam, &active);
            if feas > 1e-9 || lam_min < -1e-6 {
                // Degenerate active set guess (a row at 1e-7 that is not binding): skip.
                skipped[2] += 1;
                continue;
            }
            let scale = zk.amax().max(1.0);
            let err = (&z - &zk).amax();
            let obj = |z: &DVector<f64>| 0.5 * z.dot(&(&data.p * z)) + data.q.dot(z);
            if std::env::var("MPC_DEBUG").is_ok() {
                println!(
                    "err {err:e} obj {} vs {} it {}",
                    obj(&z),
                    obj(&zk),
                    sol.iterations
                );
            }
            assert!(
                err <= 1e-6 * scale,
                "{terminal:?}: instance {checked}: |z - z_kkt| = {err:e} (scale {scale}), {} active",
                active.len()
            );
            worst = worst.max(err / scale);
            with_active += usize::from(!active.is_empty());
            checked += 1;
        }
        println!(
            "{terminal:?}: 100 instances matched (worst |dz| / max(1, |z|) = {worst:.1e}), {with_active} with active inequalities, {tries} tried, skipped {skipped:?}"
        );
        assert!(
            with_active >= 20,
            "too few constrained instances: {with_active}"
        );
    }
}

#[test]
fn bad_input_gives_clear_errors() {
    let model = segway();
    // Horizon 0.
    let e = MpcDesign::new(&model, &opts(0, Terminal::Moas)).unwrap_err();
    assert!(e.to_string().contains("horizon"), "{e}");
    // Not stabilizable: an unstable mode the input cannot reach.
    let mut bad = model.clone();
    bad.a = DMatrix::from_diagonal(&DVector::from_row_slice(&[1.2, 0.5, 0.5, 0.5]));
    bad.b = DMatrix::from_row_slice(4, 1, &[0.0, 1.0, 1.0, 1.0]);
    let e = MpcDesign::new(&bad, &opts(10, Terminal::SteadyState)).unwrap_err();
    assert!(matches!(e, GovernorError::NotStabilizable { .. }), "{e}");
    assert!(e.to_string().contains("not stabilizable"), "{e}");
    // Infeasible initial state: tilted past the limit.
    let d = MpcDesign::new(&model, &opts(10, Terminal::Moas)).unwrap();
    let init = Downlink {
        step: 0,
        x: vec![0.0, 0.3, 0.0, 0.0],
        u: vec![0.0],
        s: vec![],
    };
    let e = MpcTracking::new(d.clone(), &init).unwrap_err();
    assert!(
        matches!(e, GovernorError::InfeasibleInitialState { .. }),
        "{e}"
    );
    assert!(e.to_string().contains("infeasible initial state"), "{e}");
    // Wrong dimensions and non-finite weights.
    let init = Downlink {
        step: 0,
        x: vec![0.0; 3],
        u: vec![0.0],
        s: vec![],
    };
    assert!(MpcTracking::new(d, &init).is_err());
    let mut o = opts(10, Terminal::Moas);
    o.q = Some(DMatrix::from_element(4, 4, f64::NAN));
    assert!(MpcDesign::new(&model, &o).is_err());
    o.q = Some(DMatrix::zeros(4, 4));
    assert!(
        MpcDesign::new(&model, &o)
            .unwrap_err()
            .to_string()
            .contains("positive definite")
    );
}
