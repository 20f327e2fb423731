//! What settling is measured against: the reference's final value, or, when that value is not
//! an admissible steady state of a controller that enforces the constraints, the closest one.

use std::fmt;

use governor::lp::{self, LpOutcome};
use nalgebra::{DMatrix, DVector};
use plant::LinearModel;
use serde::Serialize;

/// What settling is measured against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum SettlingAgainst {
    /// The reference's final value (it is admissible, or the controller does not enforce
    /// the constraints).
    Reference,
    /// The reference's final value is not an admissible steady state: the closest admissible
    /// steady-state output, per tracked output (exact for one tracked output), with the
    /// steady-state margin epsilon of the design.
    AdmissibleTarget,
}

impl fmt::Display for SettlingAgainst {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            SettlingAgainst::Reference => "the reference",
            SettlingAgainst::AdmissibleTarget => "the admissible target",
        })
    }
}

/// The interval [lo, hi] of tracked output `i` over the admissible steady states of `model`:
/// (x, u) with x = A x + B u and H (C x + D u) <= (1 - epsilon) h. `None` when no LP answer.
fn steady_interval(model: &LinearModel, i: usize, epsilon: f64) -> Option<(f64, f64)> {
    let (n, m) = (model.n(), model.m());
    let q = model.q();
    let mut a = DMatrix::<f64>::zeros(2 * n + q, n + m);
    let mut b = DVector::<f64>::zeros(2 * n + q);
    let eq_x = DMatrix::<f64>::identity(n, n) - &model.a;
    for r in 0..n {
        for c in 0..n {
            a[(r, c)] = eq_x[(r, c)];
            a[(n + r, c)] = -eq_x[(r, c)];
        }
        for c in 0..m {
            a[(r, n + c)] = -model.b[(r, c)];
            a[(n + r, n + c)] = model.b[(r, c)];
        }
    }
    let hc = &model.h * &model.c;
    let hd = &model.h * &model.d;
    for r in 0..q {
        for c in 0..n {
            a[(2 * n + r, c)] = hc[(r, c)];
        }
        for c in 0..m {
            a[(2 * n + r, n + c)] = hd[(r, c)];
        }
        b[2 * n + r] = (1.0 - epsilon) * model.h_rhs[r];
    }
    let mut c = DVector::<f64>::zeros(n + m);
    for j in 0..n {
        c[j] = model.c_out[(i, j)];
    }
    let bound = |c: &DVector<f64>| match lp::maximize(c, &a, &b) {
        LpOutcome::Optimal(v, _) => Some(v),
        LpOutcome::Unbounded => Some(f64::INFINITY),
        _ => None,
    };
    let hi = bound(&c)?;
    let lo = -bound(&(-c))?;
    Some((lo, hi))
}

/// What settling to `r_final` is measured against on `model` for a controller that enforces
/// the constraints: `r_final` itself when each tracked output lies in its admissible
/// steady-state interval (to 1e-9), else `r_final` clamped into those intervals.
pub fn settling_target(
    model: &LinearModel,
    r_final: &[f64],
    epsilon: f64,
) -> (Vec<f64>, SettlingAgainst) {
    let mut target = r_final.to_vec();
    let mut against = SettlingAgainst::Reference;
    for (i, r) in target.iter_mut().enumerate().take(model.c_out.nrows()) {
        if let Some((lo, hi)) = steady_interval(model, i, epsilon)
            && lo <= hi
            && !(lo - 1e-9..=hi + 1e-9).contains(r)
        {
            *r = r.clamp(lo, hi);
            against = SettlingAgainst::AdmissibleTarget;
        }
    }
    (target, against)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_admissible_target_is_the_edge_of_the_steady_states() {
        // x+ = x + u, y = (x, u), |x| <= 8, |u| <= 1: every x in [-8, 8] is a steady state.
        let mut m =
            plant::builtin::model("double-integrator", plant::Loop::OpenLoop, None).unwrap();
        m.a = DMatrix::from_row_slice(1, 1, &[1.0]);
        m.b = DMatrix::from_row_slice(1, 1, &[1.0]);
        m.c = DMatrix::from_row_slice(2, 1, &[1.0, 0.0]);
        m.d = DMatrix::from_row_slice(2, 1, &[0.0, 1.0]);
        m.h = DMatrix::from_row_slice(4, 2, &[1.0, 0.0, -1.0, 0.0, 0.0, 1.0, 0.0, -1.0]);
        m.h_rhs = DVector::from_vec(vec![8.0, 8.0, 1.0, 1.0]);
        m.bw = DMatrix::zeros(1, 1);
        m.c_out = DMatrix::from_row_slice(1, 1, &[1.0]);
        let (t, a) = settling_target(&m, &[5.0], 0.01);
        assert_eq!((t, a), (vec![5.0], SettlingAgainst::Reference));
        let (t, a) = settling_target(&m, &[-9.0], 0.01);
        assert_eq!(a, SettlingAgainst::AdmissibleTarget);
        assert!((t[0] + 8.0 * 0.99).abs() < 1e-6, "{t:?}");
    }
}
