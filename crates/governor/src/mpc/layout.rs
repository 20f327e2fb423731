//! Where each variable of the sparse problem sits, and which stage rows it poses: shared by the
//! sparse template and the condensed form, which relies on the same row order.

use nalgebra::DMatrix;

use super::Terminal;

/// Which variant of the problem a [`QpTemplate`](super::QpTemplate) encodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// State dimension.
    pub n: usize,
    /// Input dimension.
    pub m: usize,
    /// Steady-state parameter dimension.
    pub nth: usize,
    /// Constraint rows per stage.
    pub q: usize,
    /// Horizon N.
    pub horizon: usize,
    /// Terminal condition.
    pub terminal: Terminal,
    /// θ pinned by equality rows to θ_r (Networked MPC: the set-point is given, not optimized).
    pub theta_fixed: bool,
    /// Stage constraints relaxed with penalized slacks.
    pub soft: bool,
}

impl Layout {
    /// Column of x(k).
    pub fn x(&self, k: usize) -> usize {
        k * (self.n + self.m)
    }
    /// Column of u(k).
    pub fn u(&self, k: usize) -> usize {
        k * (self.n + self.m) + self.n
    }
    /// First column of θ.
    pub fn theta(&self) -> usize {
        self.horizon * (self.n + self.m) + self.n
    }
    /// First slack column.
    pub(super) fn slack(&self) -> usize {
        self.theta() + self.nth
    }
    /// Number of decision variables.
    pub fn vars(&self) -> usize {
        self.slack() + if self.soft { self.horizon * self.q } else { 0 }
    }
}

/// Whether stage row `l` of step `k` is a row of the problem (`hd` = H D). A row on x(0) alone
/// is data, not a decision: the previous plan already kept it, and a solver-tolerance excess
/// (1e-9) would make the QP infeasible. The condensed form relies on the same row order.
pub(super) fn stage_row_posed(k: usize, hd: &DMatrix<f64>, l: usize) -> bool {
    k > 0 || hd.row(l).iter().any(|v| *v != 0.0)
}
