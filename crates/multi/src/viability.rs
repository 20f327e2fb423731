//! Viability of ∂U (Definition 5.2, Assumption 5.1.2, Lemma 5.4), which decides whether
//! convergence to a Pareto-optimal point is guaranteed (Prop. 5.3).
//!
//! U = {u : H D̄ u <= (1-ε) h} with D̄ = C (I-A)^{-1} B + D. At a point of ∂U with active rows S
//! the admissible directions form the cone K = {v : a_k v <= 0, k in S}. For scalar actuator
//! inputs, the single-actuator move s 1_i (s = ±1) is admissible iff a_k,i s <= 0 for all k in
//! S. The point is non-viable iff some v != 0 in K has, on every coordinate it moves, only
//! signs whose single move is not admissible; that is a cone K ∩ R (R fixes the allowed signs)
//! other than {0}, which 2 LPs per coordinate decide (max ±v_i over K ∩ R ∩ [-1, 1]^m).
//!
//! A point in the relative interior of a facet is always viable (a v with a'v <= 0 has some
//! a_i v_i <= 0), so only faces of two or more active rows are checked; they are enumerated
//! depth first (a superset of an empty face is empty) up to [`FACE_BUDGET`] LPs.
//!
//! # The inner approximation U' (ref. 133 of the thesis)
//!
//! When ∂U is not viable, [`inner_approximation`] cuts each non-viable face off with the
//! half-space c u <= d, c the normalized sum of the face's active normals and d a fraction
//! `depth` of the way from the face back to the origin along c, then checks the cut polytope again,
//! up to [`CUT_ROUNDS`] rounds. The cuts are rows on u alone, so Õ∞ ∩ {u ∈ U'} is still
//! positively invariant under a held input and the RG's safety argument is unchanged; what
//! changes is the set of steady states, which is why the design reports viability of U' (and
//! `convergence_guaranteed` from it) once the cuts are in. A cut keeps 0 strictly inside
//! (d > 0) or is not made, and a U' whose check still fails, or cannot be decided, leaves
//! convergence not guaranteed.

use std::collections::BTreeSet;

use governor::lp::{LpOutcome, maximize};
use nalgebra::{DMatrix, DVector};

use crate::{MultiError, MultiSystem};

/// LPs spent enumerating faces before the check gives up (reported as unchecked).
pub const FACE_BUDGET: usize = 4000;

/// The outcome of the viability check.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "status", rename_all = "kebab-case")]
pub enum Viability {
    /// Every point of ∂U is viable: Prop. 5.3 applies, convergence is guaranteed.
    Viable {
        /// Faces of two or more active rows checked.
        faces: usize,
    },
    /// Some faces are not viable: the agents may stop at a non-Pareto-optimal point.
    NotViable {
        /// Active rows of U of each non-viable face found.
        faces: Vec<Vec<usize>>,
        /// A joint direction admissible there that no single actuator can follow.
        witness: Vec<f64>,
    },
    /// Not decided (vector actuator inputs, or too many faces).
    Unchecked {
        /// Why.
        reason: String,
    },
}

impl Viability {
    /// Whether convergence is guaranteed.
    pub fn guaranteed(&self) -> bool {
        matches!(self, Viability::Viable { .. })
    }
}

/// The rows (a, b) of U, zero rows dropped, normalized and deduplicated.
pub fn steady_state_rows(
    sys: &MultiSystem,
    epsilon: f64,
) -> Result<(DMatrix<f64>, DVector<f64>), MultiError> {
    let model = &sys.model;
    let n = model.n();
    let ia = DMatrix::<f64>::identity(n, n) - &model.a;
    let gain = ia
        .lu()
        .solve(&model.b)
        .ok_or_else(|| MultiError::Invalid(format!("{}: I - A is singular", sys.name)))?;
    let dbar = &model.c * gain + &model.d;
    let a_all = &model.h * dbar;
    let mut rows: Vec<(Vec<f64>, f64)> = Vec::new();
    for k in 0..a_all.nrows() {
        let a = a_all.row(k);
        let norm = a.norm();
        if norm < 1e-9 {
            continue;
        }
        let a: Vec<f64> = a.iter().map(|v| v / norm).collect();
        let b = (1.0 - epsilon) * model.h_rhs[k] / norm;
        let dup = rows.iter().any(|(a2, b2)| {
            (b - b2).abs() < 1e-9 && a.iter().zip(a2).all(|(x, y)| (x - y).abs() < 1e-9)
        });
        if !dup {
            rows.push((a, b));
        }
    }
    let m = model.m();
    let a = DMatrix::from_fn(rows.len(), m, |i, j| rows[i].0[j]);
    let b = DVector::from_iterator(rows.len(), rows.iter().map(|r| r.1));
    Ok((a, b))
}

/// Checks Assumption 5.1.2 for `sys` (see the module doc).
pub fn check_viability(sys: &MultiSystem, epsilon: f64) -> Result<Viability, MultiError> {
    if sys.actuators.iter().any(|c| c.len() != 1) {
        return Ok(Viability::Unchecked {
            reason: "actuators with more than one input".into(),
        });
    }
    let (a, b) = steady_state_rows(sys, epsilon)?;
    Ok(check_rows(&a, &b))
}

/// The face check of the module doc on the polytope {u : a u <= b} (rows normalized).
pub fn check_rows(a: &DMatrix<f64>, b: &DVector<f64>) -> Viability {
    let mut search = FaceSearch {
        a,
        b,
        lps: 0,
        seen: BTreeSet::new(),
        bad: Vec::new(),
        witness: None,
        exhausted: false,
    };
    for k in 0..a.nrows() {
        search.extend(vec![k]);
    }
    if search.exhausted {
        return Viability::Unchecked {
            reason: format!("more than {FACE_BUDGET} LPs to enumerate the faces of U"),
        };
    }
    match search.witness {
        Some(w) => Viability::NotViable {
            faces: search.bad,
            witness: w,
        },
        None => Viability::Viable {
            faces: search.seen.len(),
        },
    }
}

/// Rounds of cuts [`inner_approximation`] makes before it gives up.
pub const CUT_ROUNDS: usize = 8;

/// U' = U ∩ {u : c_k u <= d_k} and what the check says about it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct InnerApproximation {
    /// The cuts (c_k over the joint input, d_k).
    pub cuts: Vec<(Vec<f64>, f64)>,
    /// Viability of U' (of U when no cut was needed).
    pub viability: Viability,
    /// Rounds of cutting done.
    pub rounds: usize,
}

/// Cuts the non-viable faces of U until the check passes (module doc); `depth` in (0, 1) is
/// how far back each cut goes, as a fraction of the way from the face to the origin.
pub fn inner_approximation(
    sys: &MultiSystem,
    epsilon: f64,
    depth: f64,
) -> Result<InnerApproximation, MultiError> {
    if !(depth > 0.0 && depth < 1.0) {
        return Err(MultiError::Invalid(format!(
            "cut depth {depth} is not in (0, 1)"
        )));
    }
    if sys.actuators.iter().any(|c| c.len() != 1) {
        let viability = check_viability(sys, epsilon)?;
        return Ok(InnerApproximation {
            cuts: Vec::new(),
            viability,
            rounds: 0,
        });
    }
    let (mut a, mut b) = steady_state_rows(sys, epsilon)?;
    let mut cuts = Vec::new();
    let mut round = 0;
    loop {
        let viability = check_rows(&a, &b);
        let Viability::NotViable { faces, .. } = &viability else {
            return Ok(InnerApproximation {
                cuts,
                viability,
                rounds: round,
            });
        };
        if round == CUT_ROUNDS {
            return Ok(InnerApproximation {
                cuts,
                viability,
                rounds: round,
            });
        }
        let mut added = false;
        for face in faces {
            let mut c = DVector::zeros(a.ncols());
            for k in face {
                c += a.row(*k).transpose();
            }
            let norm = c.norm();
            if norm < 1e-9 {
                continue;
            }
            c /= norm;
            let Some(hi) = support(&a, &b, &c) else {
                continue;
            };
            // hi: c u at the face; the origin (c u = 0) is strictly inside U.
            let d = (1.0 - depth) * hi;
            if d <= 1e-9 {
                continue;
            }
            let mut a2 = a.clone().insert_row(a.nrows(), 0.0);
            a2.set_row(a.nrows(), &c.transpose());
            b = b.clone().insert_row(b.len(), d);
            a = a2;
            cuts.push((c.iter().copied().collect(), d));
            added = true;
        }
        if !added {
            return Ok(InnerApproximation {
                cuts,
                viability,
                rounds: round,
            });
        }
        round += 1;
    }
}

/// max c u over {u : a u <= b}.
fn support(a: &DMatrix<f64>, b: &DVector<f64>, c: &DVector<f64>) -> Option<f64> {
    match maximize(c, a, b) {
        LpOutcome::Optimal(v, _) => Some(v),
        _ => None,
    }
}

struct FaceSearch<'a> {
    a: &'a DMatrix<f64>,
    b: &'a DVector<f64>,
    lps: usize,
    seen: BTreeSet<Vec<usize>>,
    bad: Vec<Vec<usize>>,
    witness: Option<Vec<f64>>,
    exhausted: bool,
}

impl FaceSearch<'_> {
    /// Visits the face where the rows of `s` are active, then its sub-faces.
    fn extend(&mut self, s: Vec<usize>) {
        if self.exhausted {
            return;
        }
        if s.len() >= 2 {
            let Some(active) = self.face_point(&s) else {
                return;
            };
            if self.seen.insert(active.clone())
                && let Some(w) = self.non_viable(&active)
            {
                self.bad.push(active);
                self.witness.get_or_insert(w);
            }
        }
        let last = *s.last().unwrap_or(&0);
        for k in last + 1..self.a.nrows() {
            let mut t = s.clone();
            t.push(k);
            self.extend(t);
        }
    }

    /// The active rows at a point of the face of `s`, or `None` when the face is empty.
    fn face_point(&mut self, s: &[usize]) -> Option<Vec<usize>> {
        self.lps += 1;
        if self.lps > FACE_BUDGET {
            self.exhausted = true;
            return None;
        }
        let (q, m) = self.a.shape();
        let mut a = DMatrix::zeros(q + s.len(), m);
        let mut b = DVector::zeros(q + s.len());
        a.rows_mut(0, q).copy_from(self.a);
        b.rows_mut(0, q).copy_from(self.b);
        for (k, &row) in s.iter().enumerate() {
            a.set_row(q + k, &(-self.a.row(row)));
            b[q + k] = -self.b[row] + 1e-9;
        }
        let LpOutcome::Optimal(_, u) = maximize(&DVector::zeros(m), &a, &b) else {
            return None;
        };
        let act = self.a * &u - self.b;
        Some((0..q).filter(|k| act[*k].abs() <= 1e-6).collect())
    }

    /// A non-zero joint direction admissible at the face that no single actuator can follow.
    fn non_viable(&self, active: &[usize]) -> Option<Vec<f64>> {
        let m = self.a.ncols();
        let admissible = |i: usize, s: f64| active.iter().all(|k| self.a[(*k, i)] * s <= 1e-12);
        let mut rows: Vec<(Vec<f64>, f64)> = active
            .iter()
            .map(|k| (self.a.row(*k).iter().copied().collect(), 0.0))
            .collect();
        let unit = |i: usize, s: f64| {
            let mut r = vec![0.0; m];
            r[i] = s;
            r
        };
        let mut free = Vec::new();
        for i in 0..m {
            let (plus, minus) = (admissible(i, 1.0), admissible(i, -1.0));
            match (plus, minus) {
                (true, true) => {
                    rows.push((unit(i, 1.0), 0.0));
                    rows.push((unit(i, -1.0), 0.0));
                }
                (true, false) => rows.push((unit(i, 1.0), 0.0)),
                (false, true) => rows.push((unit(i, -1.0), 0.0)),
                (false, false) => {}
            }
            if !(plus && minus) {
                free.push(i);
            }
            rows.push((unit(i, 1.0), 1.0));
            rows.push((unit(i, -1.0), 1.0));
        }
        let a = DMatrix::from_fn(rows.len(), m, |r, c| rows[r].0[c]);
        let b = DVector::from_iterator(rows.len(), rows.iter().map(|r| r.1));
        for i in free {
            for s in [1.0, -1.0] {
                let c = DVector::from_vec(unit(i, s));
                if let LpOutcome::Optimal(val, v) = maximize(&c, &a, &b)
                    && val > 1e-7
                {
                    return Some(v.iter().copied().collect());
                }
            }
        }
        None
    }
}
