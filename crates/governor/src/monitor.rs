//! The sets of the actuator-side admissibility monitor (beyond the thesis), built at design time
//! from the same model, constraints and W as the controller and handed to the actuator as plain
//! matrices ([`actuator::MonitorSet`]).
//!
//! # The set for the RG actuators
//!
//! The actuator measures x_t, so only the disturbances after t are unknown. Holding v from
//! (x_t, v) keeps every output in Y for every future disturbance iff
//!
//! ```text
//! H C̄ Ā^k z <= h - σ(F_{k-1})   for every k >= 0   (F_{-1} = {0}),
//! ```
//!
//! one disturbance less than Õ∞(0), whose step k is tightened by F_k: Õ∞(0) also covers the
//! disturbance between the controller's prediction x̂_t and x_t, so on the measured state it is
//! one disturbance too strict. Substituting k = k' + 1, the rows k >= 1 are exactly the rows of
//! Õ∞(0) applied to the nominal successor Ā z:
//!
//! ```text
//! M = {z : H C̄ z <= h} ∩ {z : Ā z ∈ Õ∞(0)}.
//! ```
//!
//! So the rows are [H C, H D] (step 0) and G Ā for the rows G z <= g of Õ∞(0) (its O_ε rows act
//! on v only and are unchanged by Ā). M is robustly invariant under holding v, and a correct
//! governor's (x̂_t, v) ∈ Õ∞(i) gives (x_t, v) ∈ M for every realized disturbance, so the
//! monitor never refuses a correct command. The integrator's u_{t-1} + Δ is checked in the same
//! set.
//!
//! # The set for the MPC actuator
//!
//! The MPC for Tracking is nominal (thesis ch. 4): the monitor rolls a received sequence out on
//! the design model from x_t, checks the stage constraints [H C, H D] (x, u) <= h at every step
//! and that (x(N), v) lies in the tracking terminal set over (x, v) (the design's rows).

use actuator::monitor::{MonitorSet, PairRows, Rollout};
use nalgebra::DMatrix;
use plant::LinearModel;

use crate::GovernorError;
use crate::moas::{Moas, MoasOptions, MoasSet};
use crate::mpc::{BACKOFF, MpcDesign};
use crate::rg::RgDesign;

/// Slack of the RG monitor's rows (normalized rows): rounding of the governor's interval and of
/// the prediction, far below any physical margin.
pub const RG_TOLERANCE: f64 = 1e-9;

/// Slack of the MPC monitor's rows: half the design's back-off [`BACKOFF`], so that a solution
/// that meets the backed-off constraints to solver accuracy is accepted while the rollout
/// stays inside the real constraints.
pub const MPC_TOLERANCE: f64 = 0.5 * BACKOFF;

fn rows_of(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    m.row_iter().map(|r| r.iter().copied().collect()).collect()
}

/// The stage rows [H C, H D] over (x, u) with right-hand side h.
fn stage_rows(model: &LinearModel) -> (DMatrix<f64>, Vec<f64>) {
    let (n, m) = (model.n(), model.m());
    let mut s = DMatrix::zeros(model.q(), n + m);
    s.view_mut((0, 0), (model.q(), n))
        .copy_from(&(&model.h * &model.c));
    s.view_mut((0, n), (model.q(), m))
        .copy_from(&(&model.h * &model.d));
    (s, model.h_rhs.iter().copied().collect())
}

/// Normalizes rows (a row of norm ~0 with a non-negative bound says nothing and is dropped).
fn push_normalized(rows: &mut PairRows, a: &DMatrix<f64>, b: &[f64]) {
    for (r, b) in a.row_iter().zip(b) {
        let norm = r.norm();
        if norm > 1e-300 {
            rows.rows.push(r.iter().map(|v| v / norm).collect());
            rows.rhs.push(b / norm);
        } else if *b < 0.0 {
            // An infeasible empty row: keep it so that the set is empty, as it is.
            rows.rows.push(r.iter().map(|_| 0.0).collect());
            rows.rhs.push(-1.0);
        }
    }
}

/// The monitor set of the RG actuators: step-0 rows [H C, H D] z <= h and the rows of Õ∞(0)
/// shifted one step, G Ā z <= g (see the module docs).
pub fn rg_set(design: &RgDesign) -> MonitorSet {
    held_input_set(&design.model, design.moas.set(0), RG_TOLERANCE)
}

/// The monitor set of a zero-order hold over `model` and its admissible set `set` (of
/// (x, u)): step-0 rows [H C, H D] z <= h and the rows of `set` shifted one step, G Ā z <= g,
/// normalized, checked with `tolerance`.
pub fn held_input_set(model: &LinearModel, set: &MoasSet, tolerance: f64) -> MonitorSet {
    let (n, m) = (model.n(), model.m());
    let mut pairs = PairRows {
        rows: Vec::new(),
        rhs: Vec::new(),
    };
    let (s, h) = stage_rows(model);
    push_normalized(&mut pairs, &s, &h);
    let mut abar = DMatrix::zeros(n + m, n + m);
    abar.view_mut((0, 0), (n, n)).copy_from(&model.a);
    abar.view_mut((0, n), (n, m)).copy_from(&model.b);
    abar.view_mut((n, n), (m, m)).fill_with_identity();
    let shifted = &set.poly.a * abar;
    let rhs: Vec<f64> = set.poly.b.iter().copied().collect();
    push_normalized(&mut pairs, &shifted, &rhs);
    MonitorSet {
        n,
        m,
        pairs,
        rollout: None,
        tolerance,
        deviation: None,
    }
}

/// The monitor set of the MPC actuator: the design model, its stage rows and the tracking
/// terminal set over (x, v). A design without terminal rows (the singleton terminal set of
/// sec. 4.6) is checked against the tracking MOAS, which contains it.
pub fn mpc_set(design: &MpcDesign) -> Result<MonitorSet, GovernorError> {
    let model = &design.model;
    let (n, m) = (model.n(), model.m());
    let (g_x, g_v, b) = match &design.terminal_rows {
        Some(t) => (t.g_x.clone(), t.g_v.clone(), t.b.clone()),
        None => {
            let set = tracking_set(model, &design.k, design.epsilon)?;
            (
                set.poly.a.columns(0, n).into_owned(),
                set.poly.a.columns(n, m).into_owned(),
                set.poly.b.clone(),
            )
        }
    };
    let mut terminal = DMatrix::zeros(g_x.nrows(), n + m);
    terminal.view_mut((0, 0), (g_x.nrows(), n)).copy_from(&g_x);
    terminal.view_mut((0, n), (g_x.nrows(), m)).copy_from(&g_v);
    let (s, h) = stage_rows(model);
    Ok(MonitorSet {
        n,
        m,
        pairs: PairRows {
            rows: rows_of(&terminal),
            rhs: b.iter().copied().collect(),
        },
        rollout: Some(Rollout {
            a: rows_of(&model.a),
            b: rows_of(&model.b),
            stage: PairRows {
                rows: rows_of(&s),
                rhs: h,
            },
        }),
        tolerance: MPC_TOLERANCE,
        deviation: None,
    })
}

/// Õ∞ of the closed loop x+ = (A + B K) x + B v, y = (C + D K) x + D v (no disturbance).
fn tracking_set(
    model: &LinearModel,
    k: &DMatrix<f64>,
    epsilon: f64,
) -> Result<MoasSet, GovernorError> {
    let closed = LinearModel {
        name: format!("{} under u = Kx + v", model.name),
        a: &model.a + &model.b * k,
        c: &model.c + &model.d * k,
        bw: DMatrix::zeros(model.n(), 1),
        ..model.clone()
    };
    let moas = Moas::build(
        &closed,
        &MoasOptions {
            epsilon,
            exact_blackouts: 0,
            ..MoasOptions::default()
        },
    )?;
    Ok(moas.set(0).clone())
}
