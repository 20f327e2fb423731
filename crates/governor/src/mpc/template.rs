//! The data of problem 4.15 (and of the Networked MPC problem) in sparse form, built once per
//! design and variant: P, A, the cones' sizes and the parts of q and b that change per step.

use clarabel::algebra::CscMatrix;
use nalgebra::{DMatrix, DVector};

use super::dense::DenseTemplate;
use super::layout::{Layout, stage_row_posed};
use super::{MpcDesign, Terminal};
use crate::GovernorError;

/// Linear slack penalty: large enough to make the soft problem exact whenever the hard one is
/// feasible for the constraint scales of the builtin plants (rad, V).
const SLACK_L1: f64 = 1e5;
/// Linear slack penalty of the MPC for Tracking's recovery problem. Its offset cost weighs
/// ~1e5 per unit of θ, so 1e5 is not an exact penalty there: on the nonlinear Segway the
/// recovery plans then traded tilt for speed (0.28 rad on a 0.1 rad limit, 16 of 16 seeds),
/// while 1e7 to 1e9 give the same, least-excess plans.
const SLACK_L1_TRACKING: f64 = 1e8;
/// Quadratic slack penalty, which keeps the soft problem strictly convex in the slacks.
const SLACK_L2: f64 = 1e3;

/// The problem data, built once per design and variant and shared by every controller.
#[derive(Debug, Clone)]
pub struct QpTemplate {
    /// The variant.
    pub layout: Layout,
    pub(super) p: CscMatrix<f64>,
    pub(super) a: CscMatrix<f64>,
    pub(super) q0: Vec<f64>,
    pub(super) b0: Vec<f64>,
    pub(super) n_eq: usize,
    /// Row of the first θ = θ_r equality (when θ is fixed).
    pub(super) theta_row: usize,
    /// -2 M_x' T: q on the θ columns is this times x̄_r.
    pub(super) q_theta: DMatrix<f64>,
    /// The condensed form for the dual active-set solver ([`Terminal::Moas`] tracking only).
    pub(super) dense: Option<DenseTemplate>,
}

/// The dense problem min 1/2 z'Pz + q'z s.t. A z = b (first `n_eq` rows), A z <= b (the rest),
/// for independent cross-checks.
#[derive(Debug, Clone)]
pub struct QpData {
    /// Full symmetric P.
    pub p: DMatrix<f64>,
    /// Linear cost.
    pub q: DVector<f64>,
    /// Constraint matrix.
    pub a: DMatrix<f64>,
    /// Right-hand side.
    pub b: DVector<f64>,
    /// Number of equality rows (they come first).
    pub n_eq: usize,
}

fn upper_csc(p: &DMatrix<f64>) -> CscMatrix<f64> {
    let mut u = p.clone();
    for j in 0..u.ncols() {
        for i in (j + 1)..u.nrows() {
            u[(i, j)] = 0.0;
        }
    }
    crate::lp::csc(&u)
}

/// A sparse matrix as a dense one (duplicate entries summed).
pub(super) fn dense(c: &CscMatrix<f64>) -> DMatrix<f64> {
    let mut d = DMatrix::zeros(c.m, c.n);
    for j in 0..c.n {
        for idx in c.colptr[j]..c.colptr[j + 1] {
            d[(c.rowval[idx], j)] += c.nzval[idx];
        }
    }
    d
}

impl QpTemplate {
    /// Builds the data of `design` for the given variant.
    pub fn new(
        design: &MpcDesign,
        terminal: Terminal,
        theta_fixed: bool,
        soft: bool,
    ) -> Result<Self, GovernorError> {
        let model = &design.model;
        let lay = Layout {
            n: model.n(),
            m: model.m(),
            nth: design.n_theta(),
            q: model.q(),
            horizon: design.horizon,
            terminal,
            theta_fixed,
            soft,
        };
        let (n, m, nth, nq, nh) = (lay.n, lay.m, lay.nth, lay.q, lay.horizon);
        let nv = lay.vars();
        let th = lay.theta();

        // Cost z'Hz + 2 f'z; Clarabel wants 1/2 z'Pz + q'z, so P = 2H.
        let mut h = DMatrix::<f64>::zeros(nv, nv);
        let add_tracking =
            |h: &mut DMatrix<f64>, col: usize, w: &DMatrix<f64>, mm: &DMatrix<f64>| {
                let d = w.nrows();
                let wm = w * mm;
                let mut blk = h.view_mut((col, col), (d, d));
                blk += w;
                let mut cross = h.view_mut((col, th), (d, nth));
                cross -= &wm;
                let mut cross_t = h.view_mut((th, col), (nth, d));
                cross_t -= wm.transpose();
                let mut tt = h.view_mut((th, th), (nth, nth));
                tt += mm.transpose() * &wm;
            };
        for k in 0..nh {
            add_tracking(&mut h, lay.x(k), &design.q, &design.m_x);
            add_tracking(&mut h, lay.u(k), &design.r, &design.m_u);
        }
        add_tracking(&mut h, lay.x(nh), &design.p, &design.m_x);
        let q_theta = if theta_fixed {
            DMatrix::zeros(nth, n)
        } else {
            let mut tt = h.view_mut((th, th), (nth, nth));
            tt += design.m_x.transpose() * &design.t_off * &design.m_x;
            -(design.m_x.transpose() * &design.t_off) * 2.0
        };
        let mut q0 = vec![0.0; nv];
        if soft {
            for j in lay.slack()..nv {
                h[(j, j)] += SLACK_L2;
                q0[j] = if theta_fixed {
                    SLACK_L1
                } else {
                    SLACK_L1_TRACKING
                };
            }
        }
        let p_full = h * 2.0;
        let p = upper_csc(&p_full);

        // Equality rows first (Clarabel's ZeroCone), then the inequalities.
        let mut rows: Vec<(Vec<(usize, f64)>, f64)> = Vec::new();
        for i in 0..n {
            rows.push((vec![(lay.x(0) + i, 1.0)], 0.0));
        }
        for k in 0..nh {
            for i in 0..n {
                let mut r = vec![(lay.x(k + 1) + i, 1.0)];
                for j in 0..n {
                    r.push((lay.x(k) + j, -model.a[(i, j)]));
                }
                for j in 0..m {
                    r.push((lay.u(k) + j, -model.b[(i, j)]));
                }
                rows.push((r, 0.0));
            }
        }
        if terminal == Terminal::SteadyState {
            for i in 0..n {
                let mut r = vec![(lay.x(nh) + i, 1.0)];
                for j in 0..nth {
                    r.push((th + j, -design.m_x[(i, j)]));
                }
                rows.push((r, 0.0));
            }
        }
        let theta_row = rows.len();
        if theta_fixed {
            for j in 0..nth {
                rows.push((vec![(th + j, 1.0)], 0.0));
            }
        }
        let n_eq = rows.len();
        let hc = &model.h * &model.c;
        let hd = &model.h * &model.d;
        for k in 0..nh {
            for l in 0..nq {
                if !stage_row_posed(k, &hd, l) {
                    continue;
                }
                let mut r = Vec::new();
                for j in 0..n {
                    r.push((lay.x(k) + j, hc[(l, j)]));
                }
                for j in 0..m {
                    r.push((lay.u(k) + j, hd[(l, j)]));
                }
                // The tracking recovery problem keeps the rows on the input alone hard: they are
                // the actuator's physical range, and softening them let the hard terminal
                // condition buy its way in with 18 V on an 11 V motor.
                let input_only = hc.row(l).iter().all(|v| *v == 0.0);
                if soft && (theta_fixed || !input_only) {
                    r.push((lay.slack() + k * nq + l, -1.0));
                }
                rows.push((r, model.h_rhs[l]));
            }
        }
        match terminal {
            Terminal::Moas => {
                let t = design.terminal_rows.as_ref().ok_or_else(|| {
                    GovernorError::Internal("the design has no terminal set".into())
                })?;
                // v = ū - K x̄ = (M_u - K M_x) θ.
                let gth = &t.g_v * (&design.m_u - &design.k * &design.m_x);
                for l in 0..t.b.len() {
                    let mut r = Vec::new();
                    for j in 0..n {
                        r.push((lay.x(nh) + j, t.g_x[(l, j)]));
                    }
                    for j in 0..nth {
                        r.push((th + j, gth[(l, j)]));
                    }
                    rows.push((r, t.b[l]));
                }
            }
            Terminal::SteadyState => {
                let g = &model.h * (&model.c * &design.m_x + &model.d * &design.m_u);
                for l in 0..nq {
                    let r = (0..nth).map(|j| (th + j, g[(l, j)])).collect();
                    rows.push((r, (1.0 - design.epsilon) * model.h_rhs[l]));
                }
            }
            Terminal::None => {}
        }
        if soft {
            for j in lay.slack()..nv {
                rows.push((vec![(j, -1.0)], 0.0));
            }
        }
        let mut a = DMatrix::<f64>::zeros(rows.len(), nv);
        let mut b0 = Vec::with_capacity(rows.len());
        for (i, (r, rhs)) in rows.iter().enumerate() {
            for &(j, v) in r {
                a[(i, j)] += v;
            }
            b0.push(*rhs);
        }
        if a.iter().chain(b0.iter()).any(|v| !v.is_finite()) {
            return Err(GovernorError::Invalid(
                "the MPC problem data are not finite".into(),
            ));
        }
        let dense = (terminal == Terminal::Moas && !theta_fixed && !soft)
            .then(|| DenseTemplate::new(design, lay, &p_full, &a, &b0, n_eq, &q_theta))
            .transpose()?;
        Ok(Self {
            dense,
            layout: lay,
            p,
            a: crate::lp::csc(&a),
            q0,
            b0,
            n_eq,
            theta_row,
            q_theta,
        })
    }

    /// Number of constraint rows.
    pub fn rows(&self) -> usize {
        self.b0.len()
    }
}
