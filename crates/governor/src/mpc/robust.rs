//! Tube-based MPC for Tracking over lossy links (`mpc-tracking-robust`): the extension thesis
//! 4.8 names for plants with bounded disturbances, after the tube MPC for tracking of its
//! reference \[124\], with an inner loop that is always active as in ch. 3.
//!
//! # The scheme
//!
//! The plant is x+ = A x + B u + w with w in W = Bw [-1, 1]^d, y = C x + D u, H y <= h. The
//! smart actuator (`actuator::TubeActuator`) carries a *nominal* state z, with z_0 = x_0, and
//! at every step t
//!
//! * computes the nominal input v_t with the ch. 4 actuator law run on z (eq. 4.20-4.22: the
//!   accepted sequence's entry, or the auxiliary law v = ū - K x̄ + K z_t once it has expired;
//!   Θ_t and the mismatch test unchanged),
//! * applies u_t = v_t + K_a (x_t - z_t) (the ancillary law, on whether or not a packet came),
//! * advances z_{t+1} = A z_t + B v_t, and reports (s_t, z_t, v_t) on the downlink.
//!
//! The remote controller ([`RobustMpc`]) is the nominal [`super::MpcTracking`] of ch. 4, fed
//! (t, z_t, v_t, s_t) instead of (t, x_t, u_t, s_t), on the nominal model whose bounds are
//! tightened: h - τ, with τ_j = σ(F∞, (H (C + D K_a))_j') the support of the reachable set of
//! the error. The terminal set Õ∞ and the admissible steady states (1 - ε) Z of eq. 4.13 are
//! built by [`MpcDesign::new`] on that tightened model, so they are tightened the same way.
//! Here K_a = K, the terminal gain of the design (u = ū + K (x - x̄), A + B K Schur).
//!
//! # Why it is safe: every loss pattern, every disturbance sequence in W
//!
//! **Lemma A (the tube).** Let e_t = x_t - z_t. Then e_0 = 0 and e_{t+1} = A x_t + B v_t +
//! B K_a e_t + w_t - A z_t - B v_t = (A + B K_a) e_t + w_t. By induction e_t lies in F_t =
//! W ⊕ A_K W ⊕ ... ⊕ A_K^{t-1} W (A_K = A + B K_a), the reachable set in t steps, and since 0 is
//! in W, F_t ⊆ F_{t+1} ⊆ F∞ = the closure of their union (bounded: A_K is Schur). The
//! recursion contains neither γ nor θ nor the plan: the feedback is local, so F_t is the
//! same for every loss pattern and every blackout length. (Thesis eq. 3.11 writes F_k as the
//! sum up to A^k W, the set reached in k + 1 steps, and maps it by C alone; under an ancillary
//! law the error reaches the output through C + D K_a.)
//!
//! **Lemma B (output split).** y_t = C (z_t + e_t) + D (v_t + K_a e_t) = (C z_t + D v_t) +
//! (C + D K_a) e_t, so row j of H y_t is at most row j of H (C z_t + D v_t) plus
//! sup_{e ∈ F∞} (H (C + D K_a))_j e = τ_j. Hence H (C z_t + D v_t) <= h - τ implies H y_t <= h.
//!
//! **Lemma C (the nominal loop is the ch. 4 loop).** The pair (controller, actuator) restricted
//! to (z, v) is exactly the nominal loop of ch. 4 for the disturbance-free model (A, B, C, D, H,
//! h - τ): the controller predicts ẑ_{t+1} = A z_t + B v_t from the downlink or propagates its
//! own assumption, the actuator evolves z by the same recursion with the input it played, and
//! the actuator decides Θ_t on arrival stamps only. No disturbance enters z, so Lemma 4.1
//! (ẑ_{t|t-1} = z_t whenever Θ_t = 1) holds with no error term, and Prop. 4.1 (recursive
//! feasibility from a feasible start) and Prop. 4.2 (the nominal constraints hold for every
//! arrival pattern, blackouts of any length included, the auxiliary law keeping (z, v) in Õ∞
//! after the plan ends) hold verbatim for the tightened model. The start is feasible by
//! construction: [`RobustMpc::new`] refuses an initial condition from which problem 4.15 on
//! the tightened model is infeasible, and, as in the thesis' special case after Prop. 4.2, the
//! loop starts in an admissible steady state (x_0, u_0) of the tightened model (the auxiliary
//! law around it holds z there until the first sequence is accepted).
//!
//! Lemmas B and C give H (C z_t + D v_t) <= h - τ for every t, and with Lemma A, H y_t <= h for
//! every t, every arrival pattern on both links and every disturbance sequence in W. The QP is
//! never infeasible on the linear plant (Lemma C), so the recovery problem is never needed
//! there. During a blackout the actuator plays the nominal plan open loop on z with the
//! ancillary feedback on top, then the auxiliary law on z; with K_a = K the applied input is
//! then ū - K x̄ + K z + K (x - z) = ū - K x̄ + K x, the nominal actuator's law on the true
//! state. What the proof assumes: the measured x_t is the true state, the actuator runs every
//! step (a tick it skips applies no ancillary feedback), and the plant is the linear model;
//! on the nonlinear Segway these are margins, measured, not proved.
//!
//! # Computing τ exactly
//!
//! σ(F∞, c) = Σ_{i>=0} ||Bw' (A_K')^i c||_1 (the support of a box is the 1-norm of the
//! projected direction). [`reachable_support`] sums the terms i < k and bounds the rest
//! rigorously: the rest is σ(F∞, g_k) with g_k = (A_K')^k c, and with the Riccati P of the
//! design, A_K' P A_K = P - Q - K' R K <= (1 - λ) P for λ = λ_min(P^{-1} (Q + K' R K)) > 0, so
//! ||A_K e||_P <= ρ ||e||_P, ρ = sqrt(1 - λ). Every e in F∞ then has ||e||_P <= Σ_l
//! ||Bw_l||_P / (1 - ρ), and Cauchy-Schwarz in the P inner product gives σ(F∞, g_k) <=
//! ||g_k||_{P^-1} Σ_l ||Bw_l||_P / (1 - ρ). The sum stops when this bound is below 1e-12 of
//! the sum; τ is the partial sum plus the bound, an outer approximation by at most that much.
//!
//! # Against the tube variant of LinearMPCOverNetworks
//!
//! The public Python package LinearMPCOverNetworks (D. Umsonst, F. S. Barbosa, "Remote
//! Tube-based MPC for Tracking Over Lossy Networks", CDC 2024) builds its `TubeTrackingMPC` on
//! the tube MPC for tracking of Limon et al. (2010) and on the remote MPC for tracking of
//! ch. 4. What both share: a consistency-checking smart actuator that carries the nominal
//! state and adds the ancillary feedback, an estimator of the nominal state on the
//! controller side, the packet (U_t, q_t) with the steady-state wrap, constraints tightened by
//! a robust positively invariant set of the error and the terminal set built on the tightened
//! constraints. Where they differ:
//!
//! * The set: the package uses an ε outer approximation of the minimal RPI set (Raković et al.,
//!   2005) and Pontryagin differences on separate state and input polytopes X and U; here the
//!   constraints are mixed rows H (C x + D u) <= h, and only their supports are needed, computed
//!   to a certified 1e-12 relative bound without a polytope of the set.
//! * The initial nominal state: the package offers the nominal initial state as a decision
//!   variable in x̂ ⊕ Z (Mayne's form) and, over the network, fixes it to the estimate (its
//!   eq. 8d), plus an "extended" variant that re-optimizes it in x ⊕ (Z ⊖ W) when a fresh
//!   measurement arrives; here it is always fixed to the actuator's z, which the controller
//!   knows exactly whenever Θ_t = 1, so Lemma 4.1 needs no tube at all. The price: z never
//!   re-synchronizes with x, so the tube is the full F∞ forever.
//! * Guarantees: both claim constraint satisfaction for every loss pattern and every w in W
//!   and recursive feasibility; the package shows them in simulation of a double integrator
//!   and a cart-pole, here they are proved above and tested exhaustively over short blackout
//!   patterns, on random i.i.d. and bursty channels, at the vertices of W and uniform in W.
//! * Solving: the package solves with cvxpy per step; here the nominal problem 4.15 goes
//!   through the warm-started dense active-set solver of [`super::qp`] with Clarabel behind.

mod controller;

use std::sync::Arc;

use actuator::monitor::{MonitorSet, PairRows};
use nalgebra::{DMatrix, DVector};
use plant::LinearModel;

use super::{MpcDesign, MpcOptions};
use crate::GovernorError;

pub use controller::RobustMpc;

/// Relative accuracy of the certified tail bound of [`reachable_support`].
pub const TAIL_TOLERANCE: f64 = 1e-12;

/// The offline design of the tube-based MPC for Tracking: the nominal design on the tightened
/// model, the ancillary gain and the tightening.
#[derive(Debug, Clone)]
pub struct RobustDesign {
    /// The nominal MPC for Tracking design on the model with bounds h - τ.
    pub nominal: Arc<MpcDesign>,
    /// The plant model as given (with its disturbance set W = Bw [-1, 1]^d).
    pub model: LinearModel,
    /// The ancillary gain K_a (thesis sign, A + B K_a Schur): the design's terminal gain K.
    pub ancillary: DMatrix<f64>,
    /// τ_j = σ(F∞, (H (C + D K_a))_j'): how much each bound is tightened.
    pub tightening: DVector<f64>,
    /// Terms summed before the certified tail bound took over.
    pub terms: usize,
}

/// σ(F∞, c) for F∞ = W ⊕ A_K W ⊕ ... with W = Bw [-1, 1]^d, as a certified outer value: the
/// partial sum of ||Bw' (A_K')^i c||_1 plus a bound on the rest (module doc). `p` must satisfy
/// A_K' P A_K <= ρ² P with `rho` < 1. Returns the value and the number of terms summed.
pub fn reachable_support(
    a_k: &DMatrix<f64>,
    bw: &DMatrix<f64>,
    c: &DVector<f64>,
    p: &DMatrix<f64>,
    rho: f64,
) -> Result<(f64, usize), GovernorError> {
    if !(rho.is_finite() && (0.0..1.0).contains(&rho)) {
        return Err(GovernorError::Internal(format!(
            "contraction factor {rho} of A + B K in the P norm is not in [0, 1)"
        )));
    }
    let p_inv = p
        .clone()
        .try_inverse()
        .ok_or_else(|| GovernorError::Internal("the Riccati P is singular".into()))?;
    let p_norm = |v: DVector<f64>| (v.transpose() * p * &v)[0].max(0.0).sqrt();
    let radius: f64 = (0..bw.ncols())
        .map(|l| p_norm(bw.column(l).into_owned()))
        .sum::<f64>()
        / (1.0 - rho);
    let at = a_k.transpose();
    let mut g = c.clone();
    let mut sum = 0.0f64;
    for i in 0..10_000_000usize {
        let bound = (g.transpose() * &p_inv * &g)[0].max(0.0).sqrt() * radius;
        if bound <= TAIL_TOLERANCE * sum.max(f64::MIN_POSITIVE) || bound == 0.0 {
            return Ok((sum + bound, i));
        }
        sum += (bw.transpose() * &g).iter().map(|v| v.abs()).sum::<f64>();
        g = &at * g;
    }
    Err(GovernorError::Internal(
        "the support of F∞ did not converge within 10^7 terms".into(),
    ))
}

/// ρ = sqrt(1 - λ_min(P^-1 S)) for A_K' P A_K = P - S: then ||A_K e||_P <= ρ ||e||_P.
pub(crate) fn contraction(p: &DMatrix<f64>, s: &DMatrix<f64>) -> Result<f64, GovernorError> {
    let not_pd = || GovernorError::Internal("the Riccati P is not positive definite".into());
    let l_inv = p
        .clone()
        .cholesky()
        .ok_or_else(not_pd)?
        .l()
        .try_inverse()
        .ok_or_else(not_pd)?;
    // λ_min(P^-1 S) = λ_min(L^-1 S L^-T) for P = L L'.
    let lambda = (&l_inv * s * l_inv.transpose())
        .symmetric_eigen()
        .eigenvalues
        .min();
    Ok((1.0 - lambda.clamp(0.0, 1.0)).sqrt())
}

impl RobustDesign {
    /// Designs the tube-based MPC for Tracking for `model` (open loop, with its W): the
    /// tightening, then the nominal design of `opts` on the tightened model.
    ///
    /// Errors: those of [`MpcDesign::new`], and [`GovernorError::EmptySet`] when W is so large
    /// that some bound h_j - τ_j is not positive (no steady state keeps a margin).
    pub fn new(model: &LinearModel, opts: &MpcOptions) -> Result<Arc<Self>, GovernorError> {
        Self::with_terminal(model, opts, None)
    }

    /// The same, with the nominal design's tracking terminal set given (see
    /// [`MpcDesign::with_terminal`]) instead of built.
    pub fn with_terminal(
        model: &LinearModel,
        opts: &MpcOptions,
        terminal: Option<super::TerminalRows>,
    ) -> Result<Arc<Self>, GovernorError> {
        model.validate()?;
        let (n, m) = (model.n(), model.m());
        let q = opts.q.clone().unwrap_or_else(|| DMatrix::identity(n, n));
        let r = opts.r.clone().unwrap_or_else(|| DMatrix::identity(m, m));
        if q.shape() != (n, n) || r.shape() != (m, m) {
            // MpcDesign::new reports the weights' dimensions with its own error.
            return Err(MpcDesign::new(model, opts).err().unwrap_or_else(|| {
                GovernorError::Internal("weights of the wrong size were accepted".into())
            }));
        }
        let (k_lqr, p) = plant::lqr::dare(&model.a, &model.b, &q, &r).map_err(|e| {
            GovernorError::NotStabilizable {
                model: model.name.clone(),
                reason: e.to_string(),
            }
        })?;
        let k = -k_lqr;
        let a_k = &model.a + &model.b * &k;
        // A_K' P A_K = P - (Q + K' R K): the contraction factor of A_K in the P norm.
        let rho = contraction(&p, &(&q + k.transpose() * &r * &k))?;
        let rows = &model.h * (&model.c + &model.d * &k);
        let mut tightening = DVector::zeros(model.q());
        let mut terms = 0;
        for j in 0..model.q() {
            let (s, used) = reachable_support(&a_k, &model.bw, &rows.row(j).transpose(), &p, rho)?;
            tightening[j] = s;
            terms = terms.max(used);
        }
        let tight_rhs = &model.h_rhs - &tightening;
        if let Some((row, margin)) = tight_rhs.iter().enumerate().find(|(_, v)| **v <= 0.0) {
            return Err(GovernorError::EmptySet {
                row,
                margin: *margin,
            });
        }
        let mut nominal_model = model.clone();
        nominal_model.name = format!("{} (nominal, bounds tightened by F∞)", model.name);
        nominal_model.h_rhs = tight_rhs;
        // The nominal system has no disturbance: z+ = A z + B v exactly.
        nominal_model.bw = DMatrix::zeros(n, model.bw.ncols().max(1));
        let nominal = MpcDesign::with_terminal(&nominal_model, opts, terminal)?;
        if (&nominal.k - &k).amax() > 1e-9 * k.amax().max(1.0) {
            return Err(GovernorError::Internal(
                "the nominal design's terminal gain differs from the ancillary gain".into(),
            ));
        }
        Ok(Arc::new(Self {
            nominal,
            model: model.clone(),
            ancillary: k,
            tightening,
            terms,
        }))
    }

    /// Rows of a matrix as plain vectors (what the plant-side actuator is configured with).
    fn rows_of(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
        (0..m.nrows())
            .map(|i| m.row(i).iter().copied().collect())
            .collect()
    }

    /// The ancillary gain K_a as rows.
    pub fn ancillary_rows(&self) -> Vec<Vec<f64>> {
        Self::rows_of(&self.ancillary)
    }
    /// The nominal A as rows (the actuator advances z with it).
    pub fn a_rows(&self) -> Vec<Vec<f64>> {
        Self::rows_of(&self.model.a)
    }
    /// The nominal B as rows.
    pub fn b_rows(&self) -> Vec<Vec<f64>> {
        Self::rows_of(&self.model.b)
    }

    /// The tube actuator's monitor set: the nominal design's set on the tightened model
    /// (its rollout rows carry h - τ, its terminal rows the tightened terminal set) plus the
    /// deviation rows H (C + D K_a) e <= τ, the supports of F∞ the tightening used.
    pub fn monitor_set(&self) -> Result<MonitorSet, GovernorError> {
        let mut set = crate::monitor::mpc_set(&self.nominal)?;
        let rows = &self.model.h * (&self.model.c + &self.model.d * &self.ancillary);
        set.deviation = Some(PairRows {
            rows: Self::rows_of(&rows),
            rhs: self.tightening.iter().copied().collect(),
        });
        Ok(set)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::moas::{Moas, MoasOptions};

    fn double_integrator() -> LinearModel {
        let t = 0.1;
        LinearModel {
            name: "di".into(),
            a: DMatrix::from_row_slice(2, 2, &[1.0, t, 0.0, 1.0]),
            b: DMatrix::from_row_slice(2, 1, &[t * t / 2.0, t]),
            c: DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 0.0]),
            d: DMatrix::from_row_slice(2, 1, &[0.0, 1.0]),
            h: DMatrix::from_row_slice(4, 2, &[1.0, 0.0, -1.0, 0.0, 0.0, 1.0, 0.0, -1.0]),
            h_rhs: DVector::from_row_slice(&[5.0, 5.0, 1.0, 1.0]),
            bw: DMatrix::from_row_slice(2, 2, &[0.01, 0.0, 0.0, 0.02]),
            period: t,
            c_out: DMatrix::from_row_slice(1, 2, &[1.0, 0.0]),
            output_names: vec!["position".into(), "force".into()],
            state_names: vec!["position".into(), "velocity".into()],
        }
    }

    #[test]
    fn tightening_matches_the_moas_support_of_the_closed_loop_error() {
        // The RG's MOAS computes σ(F∞) by another tail bound (powers of A in the Frobenius
        // norm); on the error system x+ = A_K x + w, y = (C + D K) x both must agree.
        let model = double_integrator();
        let d = RobustDesign::new(&model, &MpcOptions::default()).unwrap();
        let k = &d.ancillary;
        let closed = LinearModel {
            a: &model.a + &model.b * k,
            c: &model.c + &model.d * k,
            d: DMatrix::zeros(2, 1),
            ..model.clone()
        };
        let moas = Moas::build(&closed, &MoasOptions::default()).unwrap();
        for j in 0..model.q() {
            let (a, b) = (d.tightening[j], moas.sigma_inf[j]);
            assert!((a - b).abs() <= 1e-9 * a.max(1e-12), "row {j}: {a} vs {b}");
            assert!(a > 0.0);
        }
        // The nominal design carries the tightened bounds (minus its own back-off).
        let nominal = &d.nominal.model.h_rhs;
        for j in 0..model.q() {
            assert!(nominal[j] < model.h_rhs[j] - d.tightening[j] + 1e-12);
            assert!(nominal[j] > model.h_rhs[j] - d.tightening[j] - 1e-5);
        }
    }

    #[test]
    fn support_is_an_outer_value_of_every_finite_sum() {
        // σ(F_k, c) by brute force over the vertices of W^k (k = 8, d = 2: 4^8 sequences)
        // never exceeds the certified σ(F∞, c), and F_k grows toward it.
        let model = double_integrator();
        let d = RobustDesign::new(&model, &MpcOptions::default()).unwrap();
        let a_k = &model.a + &model.b * &d.ancillary;
        let c = DVector::from_row_slice(&[1.0, 0.3]);
        let k = 8u32;
        let mut best = f64::NEG_INFINITY;
        for code in 0..4u32.pow(k) {
            let mut e = DVector::zeros(2);
            for i in 0..k {
                let v = (code >> (2 * i)) & 3;
                let w = DVector::from_row_slice(&[
                    if v & 1 == 0 { 0.01 } else { -0.01 },
                    if v & 2 == 0 { 0.02 } else { -0.02 },
                ]);
                e = &a_k * e + w;
            }
            best = best.max(c.dot(&e));
        }
        let (q, r) = (DMatrix::identity(2, 2), DMatrix::identity(1, 1));
        let (kl, p) = plant::lqr::dare(&model.a, &model.b, &q, &r).unwrap();
        let rho = contraction(&p, &(&q + kl.transpose() * &r * &kl)).unwrap();
        let (inf, _) = reachable_support(&a_k, &model.bw, &c, &p, rho).unwrap();
        let mut g = c.clone();
        let mut finite = 0.0;
        for _ in 0..k {
            finite += (model.bw.transpose() * &g).abs().sum();
            g = a_k.transpose() * g;
        }
        assert!((best - finite).abs() < 1e-12, "{best} vs {finite}");
        assert!(finite < inf);
    }

    #[test]
    fn a_disturbance_larger_than_the_constraints_is_refused() {
        let mut model = double_integrator();
        model.bw *= 1000.0;
        let e = RobustDesign::new(&model, &MpcOptions::default()).unwrap_err();
        assert!(matches!(e, GovernorError::EmptySet { .. }), "{e}");
    }
}
