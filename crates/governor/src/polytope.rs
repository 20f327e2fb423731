//! Polytopes in H-representation and the set operations the MOAS needs.
//!
//! Rows are kept normalized to unit Euclidean norm so that one absolute tolerance
//! ([`REDUNDANCY_TOL`]) means the same distance for every row.

use nalgebra::{DMatrix, DVector};

use crate::GovernorError;
use crate::lp::{self, LpOutcome};

/// A row is declared redundant only when the other rows keep `a'z` at least this far below its
/// bound. Borderline rows are kept: a redundant row costs time, a wrongly dropped one safety.
pub const REDUNDANCY_TOL: f64 = 1e-9;

/// Rows with a normal shorter than this are read as 0'z <= b.
const ZERO_ROW_TOL: f64 = 1e-10;

/// A vertex of an LP and the rows tight at it (a warm start for the next LP over those rows).
type Vertex = (Vec<f64>, Vec<usize>);

/// LP vertices kept for warm starts by [`Polytope::irredundant`].
const WARM_POOL: usize = 8;

/// Two normalized rows closer than this (and their bounds) are the same half-space.
const DUPLICATE_TOL: f64 = 1e-12;

/// The polytope {z : A z <= b}.
#[derive(Debug, Clone, PartialEq)]
pub struct Polytope {
    /// Row normals (one half-space per row).
    pub a: DMatrix<f64>,
    /// Right-hand sides.
    pub b: DVector<f64>,
}

impl Polytope {
    /// Builds {z : A z <= b}, checking shapes and finiteness.
    pub fn new(a: DMatrix<f64>, b: DVector<f64>) -> Result<Self, GovernorError> {
        if a.nrows() != b.len() {
            return Err(GovernorError::Dimension {
                what: "polytope right-hand side".into(),
                expected: a.nrows().to_string(),
                found: b.len().to_string(),
            });
        }
        if a.iter().chain(b.iter()).any(|v| !v.is_finite()) {
            return Err(GovernorError::Invalid(
                "polytope has a non-finite entry".into(),
            ));
        }
        Ok(Self { a, b })
    }

    /// The empty description of R^dim (no rows).
    pub fn whole_space(dim: usize) -> Self {
        Self {
            a: DMatrix::zeros(0, dim),
            b: DVector::zeros(0),
        }
    }

    /// Dimension of the ambient space.
    pub fn dim(&self) -> usize {
        self.a.ncols()
    }

    /// Number of half-spaces.
    pub fn rows(&self) -> usize {
        self.a.nrows()
    }

    /// Whether `z` satisfies every row within `tol`.
    pub fn contains(&self, z: &DVector<f64>, tol: f64) -> bool {
        (&self.a * z - &self.b).iter().all(|e| *e <= tol)
    }

    /// Largest row violation max_j (a_j z - b_j) (negative inside).
    pub fn max_violation(&self, z: &DVector<f64>) -> f64 {
        (&self.a * z - &self.b)
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// The same set with unit-norm rows; all-zero rows are dropped when satisfied (0 <= b) and
    /// reported as an empty set otherwise.
    pub fn normalized(&self) -> Result<Self, GovernorError> {
        let mut rows = Vec::new();
        let mut rhs = Vec::new();
        for (j, row) in self.a.row_iter().enumerate() {
            let norm = row.norm();
            // A numerically zero normal (e.g. the steady-state tilt gain, 1e-17 instead of 0)
            // would become a unit row with an astronomically large bound: treat it as 0 <= b.
            if norm < ZERO_ROW_TOL {
                if self.b[j] < 0.0 {
                    return Err(GovernorError::Invalid(format!(
                        "row {j} reads 0 <= {} : the set is empty",
                        self.b[j]
                    )));
                }
                continue;
            }
            rows.push(row / norm);
            rhs.push(self.b[j] / norm);
        }
        Ok(Self::from_rows(&rows, &rhs, self.dim()))
    }

    fn from_rows(rows: &[nalgebra::RowDVector<f64>], rhs: &[f64], dim: usize) -> Self {
        if rows.is_empty() {
            return Self::whole_space(dim);
        }
        Self {
            a: DMatrix::from_rows(rows),
            b: DVector::from_column_slice(rhs),
        }
    }

    /// Appends rows (not normalized: call [`Polytope::normalized`] if needed).
    pub fn stacked(&self, a: &DMatrix<f64>, b: &DVector<f64>) -> Self {
        let mut out_a = DMatrix::zeros(self.rows() + a.nrows(), self.dim());
        out_a.rows_mut(0, self.rows()).copy_from(&self.a);
        out_a.rows_mut(self.rows(), a.nrows()).copy_from(a);
        let mut out_b = DVector::zeros(self.rows() + b.len());
        out_b.rows_mut(0, self.rows()).copy_from(&self.b);
        out_b.rows_mut(self.rows(), b.len()).copy_from(b);
        Self { a: out_a, b: out_b }
    }

    /// Support function max_{z in P} c'z.
    pub fn support(&self, c: &DVector<f64>) -> LpOutcome {
        lp::maximize(c, &self.a, &self.b)
    }

    /// Whether the half-space `a'z <= b` is implied by this polytope (max a'z over P is below
    /// `b - REDUNDANCY_TOL`, or P is empty).
    pub fn implies(&self, a: &DVector<f64>, b: f64) -> Result<bool, GovernorError> {
        let rows = RowMajor::new(self);
        Ok(implied_by(&[rows.view(0, rows.len())], a.as_slice(), b))
    }

    /// The same set without redundant rows (normalized, duplicates merged, each remaining row
    /// checked by an LP against all the others).
    pub fn remove_redundant(&self) -> Result<Self, GovernorError> {
        let p = self.normalized()?;
        let order: Vec<usize> = (0..p.rows()).collect();
        Ok(p.select_indices(&p.irredundant(&order)))
    }

    /// Indices of a redundancy-free subset of the (normalized) rows that describes the same set.
    ///
    /// Incremental: the rows are visited in `order` (rows left out of `order` are treated as
    /// implied, so pass every index), each kept unless the rows kept so far imply it; a final
    /// pass drops every kept row that the other kept rows imply. Each row dropped at any point
    /// is implied by rows that are still there, so the set never changes. Listing the likely
    /// facets first (e.g. those of a neighbouring set) keeps the LPs small.
    pub fn irredundant(&self, order: &[usize]) -> Vec<usize> {
        let rows = RowMajor::new(self);
        let dim = self.dim();
        let mut kept = RowMajor {
            a: Vec::with_capacity(order.len().min(4096) * dim),
            b: Vec::new(),
            dim,
        };
        let mut index: Vec<usize> = Vec::new();
        // Recent LP vertices of the kept rows' set. The next candidate starts from the one
        // highest along its normal (often the vertex of the same constraint one prediction step
        // earlier, nearly parallel), a pivot or two from its optimum; and a vertex above the
        // candidate's bound proves, without an LP, that the candidate is needed.
        let mut pool: Vec<Vertex> = Vec::new();
        let mut next_slot = 0usize;
        // Per kept row, a point of the kept rows' set beyond it when it was admitted: the final
        // pass keeps the row without an LP if that point still satisfies the other rows.
        let mut witness: Vec<Option<Vec<f64>>> = Vec::new();
        for &j in order {
            let (a, b) = (rows.row(j), rows.b[j]);
            // Near-duplicates are settled without an LP (an exact copy would keep both: the LP
            // only drops rows strictly inside).
            let mut dup = false;
            let mut k = 0;
            while k < index.len() {
                let same = kept
                    .row(k)
                    .iter()
                    .zip(a)
                    .all(|(x, y)| (x - y).abs() < DUPLICATE_TOL);
                if same && kept.b[k] <= b {
                    dup = true;
                    break;
                }
                if same {
                    kept.remove(k);
                    index.remove(k);
                    witness.remove(k);
                    pool.clear();
                } else {
                    k += 1;
                }
            }
            if dup {
                continue;
            }
            let best = pool
                .iter()
                .enumerate()
                .map(|(p, (z, _))| (p, lp::dot(a, z)))
                .max_by(|x, y| x.1.total_cmp(&y.1));
            let seen = match best {
                Some((p, v)) if v > b - REDUNDANCY_TOL => Some(pool[p].0.clone()),
                _ => {
                    let start = best.map(|(p, _)| pool[p].clone());
                    let (implied, vertex) = implied_warm(kept.view(0, kept.len()), a, b, start);
                    // The witness is where the segment from the origin (inside every row) to
                    // the maximizer crosses the candidate's plane: further rows cut it less.
                    let seen = vertex.as_ref().map(|(z, _)| {
                        let t = (b / lp::dot(a, z)).clamp(0.0, 1.0);
                        z.iter().map(|v| v * t).collect()
                    });
                    if let Some(v) = vertex {
                        if pool.len() < WARM_POOL {
                            pool.push(v);
                        } else {
                            pool[next_slot % WARM_POOL] = v;
                            next_slot += 1;
                        }
                    }
                    if implied {
                        continue;
                    }
                    seen
                }
            };
            kept.push(a, b);
            index.push(j);
            witness.push(seen);
            pool.retain(|(z, _)| lp::dot(a, z) <= b + 1e-12);
        }
        // Final pass, newest first: early rows were admitted against few others.
        let mut k = kept.len();
        while k > 0 {
            k -= 1;
            let (a, b) = (kept.row(k).to_vec(), kept.b[k]);
            let still_needed = witness[k].as_ref().is_some_and(|z| {
                lp::dot(&a, z) >= b - 0.5 * REDUNDANCY_TOL
                    && (0..kept.len())
                        .filter(|&r| r != k)
                        .all(|r| lp::dot(kept.row(r), z) <= kept.b[r] + 1e-12)
            });
            if still_needed {
                continue;
            }
            let others = [kept.view(0, k), kept.view(k + 1, kept.len())];
            if implied_by(&others, &a, b) {
                kept.remove(k);
                index.remove(k);
                witness.remove(k);
            }
        }
        index.sort_unstable();
        index
    }

    /// The rows with the given indices, in that order.
    pub fn select_indices(&self, idx: &[usize]) -> Self {
        let rows: Vec<_> = idx.iter().map(|&j| self.a.row(j).into_owned()).collect();
        let rhs: Vec<f64> = idx.iter().map(|&j| self.b[j]).collect();
        Self::from_rows(&rows, &rhs, self.dim())
    }

    /// Merges rows with the same normal, keeping the tightest bound.
    pub fn deduplicated(&self) -> Self {
        let mut rows: Vec<nalgebra::RowDVector<f64>> = Vec::new();
        let mut rhs: Vec<f64> = Vec::new();
        'outer: for (j, row) in self.a.row_iter().enumerate() {
            for (k, kept) in rows.iter().enumerate() {
                if (kept - row).amax() < DUPLICATE_TOL {
                    rhs[k] = rhs[k].min(self.b[j]);
                    continue 'outer;
                }
            }
            rows.push(row.into_owned());
            rhs.push(self.b[j]);
        }
        Self::from_rows(&rows, &rhs, self.dim())
    }

    /// The rows whose flag is set.
    pub fn select(&self, keep: &[bool]) -> Self {
        let rows: Vec<_> = self
            .a
            .row_iter()
            .zip(keep)
            .filter(|(_, k)| **k)
            .map(|(r, _)| r.into_owned())
            .collect();
        let rhs: Vec<f64> = self
            .b
            .iter()
            .zip(keep)
            .filter(|(_, k)| **k)
            .map(|(b, _)| *b)
            .collect();
        Self::from_rows(&rows, &rhs, self.dim())
    }

    /// Pontryagin difference P ~ Bw[-1,1]^d = {z : z + Bw e in P for all e in [-1,1]^d}, exact.
    pub fn pontryagin_box(&self, bw: &DMatrix<f64>) -> Result<Self, GovernorError> {
        if bw.nrows() != self.dim() {
            return Err(GovernorError::Dimension {
                what: "disturbance generator Bw rows".into(),
                expected: self.dim().to_string(),
                found: bw.nrows().to_string(),
            });
        }
        let b = DVector::from_iterator(
            self.rows(),
            (0..self.rows()).map(|j| self.b[j] - support_box(bw, &self.a.row(j).transpose())),
        );
        Ok(Self {
            a: self.a.clone(),
            b,
        })
    }
}

/// Rows stored row-major, the layout the active-set LP scans.
struct RowMajor {
    a: Vec<f64>,
    b: Vec<f64>,
    dim: usize,
}

impl RowMajor {
    fn new(p: &Polytope) -> Self {
        let dim = p.dim();
        let mut a = Vec::with_capacity(p.rows() * dim);
        for r in p.a.row_iter() {
            a.extend(r.iter());
        }
        Self {
            a,
            b: p.b.iter().copied().collect(),
            dim,
        }
    }

    fn len(&self) -> usize {
        self.b.len()
    }

    fn row(&self, j: usize) -> &[f64] {
        &self.a[j * self.dim..(j + 1) * self.dim]
    }

    fn push(&mut self, a: &[f64], b: f64) {
        self.a.extend_from_slice(a);
        self.b.push(b);
    }

    fn remove(&mut self, j: usize) {
        self.a.drain(j * self.dim..(j + 1) * self.dim);
        self.b.remove(j);
    }

    fn view(&self, from: usize, to: usize) -> lp::DenseRows<'_> {
        lp::DenseRows {
            a: &self.a[from * self.dim..to * self.dim],
            b: &self.b[from..to],
            dim: self.dim,
        }
    }
}

/// [`implied_by`] over one block of rows, warm-started from a vertex of them; also returns the
/// vertex the LP ended at (without the probe row) for the next call.
fn implied_warm(
    rows: lp::DenseRows,
    a: &[f64],
    b: f64,
    warm: Option<Vertex>,
) -> (bool, Option<Vertex>) {
    let cap_b = [b + 1.0];
    let cap = lp::DenseRows {
        a,
        b: &cap_b,
        dim: a.len(),
    };
    let n = rows.b.len();
    match lp::active_set(a, &[rows, cap], warm) {
        lp::ActiveSet::Optimal { value, z, active } => {
            let active: Vec<usize> = active.into_iter().filter(|j| *j < n).collect();
            (value <= b - REDUNDANCY_TOL, Some((z, active)))
        }
        lp::ActiveSet::Unbounded => (false, None),
        lp::ActiveSet::Failed(_) => (implied_by(&[rows], a, b), None),
    }
}

/// Whether the rows of `sets` imply `a'z <= b` (max a'z below `b - REDUNDANCY_TOL`): the
/// active-set LP first, Clarabel when it cannot settle; an unsettled LP keeps the row.
fn implied_by(sets: &[lp::DenseRows], a: &[f64], b: f64) -> bool {
    // Capping the objective with the candidate row itself keeps the LP bounded.
    let cap_b = [b + 1.0];
    let cap = lp::DenseRows {
        a,
        b: &cap_b,
        dim: a.len(),
    };
    let mut all: Vec<lp::DenseRows> = sets.to_vec();
    all.push(cap);
    let outcome = match lp::maximize_active_set(a, &all) {
        LpOutcome::Failed(_) => {
            let dim = a.len();
            let rows: usize = all.iter().map(|s| s.b.len()).sum();
            let mut m = DMatrix::zeros(rows, dim);
            let mut rhs = DVector::zeros(rows);
            let mut r = 0;
            for s in &all {
                for j in 0..s.b.len() {
                    for d in 0..dim {
                        m[(r, d)] = s.a[j * dim + d];
                    }
                    rhs[r] = s.b[j];
                    r += 1;
                }
            }
            lp::maximize(&DVector::from_column_slice(a), &m, &rhs)
        }
        done => done,
    };
    match outcome {
        LpOutcome::Optimal(v, _) => v <= b - REDUNDANCY_TOL,
        LpOutcome::Infeasible => true,
        // An LP the solver cannot settle keeps the row: a redundant row costs time only.
        LpOutcome::Unbounded | LpOutcome::Failed(_) => false,
    }
}

/// Support function of the box W = Bw[-1,1]^d: max_{w in W} c'w = ||Bw' c||_1 (exact; covers
/// segments, d = 1).
pub fn support_box(bw: &DMatrix<f64>, c: &DVector<f64>) -> f64 {
    (bw.transpose() * c).iter().map(|v| v.abs()).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> Polytope {
        Polytope::new(
            DMatrix::from_row_slice(4, 2, &[1.0, 0.0, -1.0, 0.0, 0.0, 1.0, 0.0, -1.0]),
            DVector::from_vec(vec![1.0, 1.0, 1.0, 1.0]),
        )
        .unwrap()
    }

    #[test]
    fn redundant_rows_are_removed_and_the_rest_kept() {
        // The square plus a far diagonal cut (redundant), a duplicate, and a scaled copy.
        let extra = DMatrix::from_row_slice(3, 2, &[1.0, 1.0, 1.0, 0.0, 2.0, 0.0]);
        let p = square().stacked(&extra, &DVector::from_vec(vec![5.0, 1.0, 2.0]));
        let r = p.remove_redundant().unwrap();
        assert_eq!(r.rows(), 4, "{r:?}");
        // A binding diagonal cut must stay.
        let cut = square().stacked(
            &DMatrix::from_row_slice(1, 2, &[1.0, 1.0]),
            &DVector::from_vec(vec![1.5]),
        );
        assert_eq!(cut.remove_redundant().unwrap().rows(), 5);
    }

    #[test]
    fn pontryagin_box_matches_vertex_check() {
        // Independent check: z is in P ~ W iff z + every vertex of W is in P (P and W convex).
        let bw = DMatrix::from_row_slice(2, 2, &[0.2, 0.1, 0.0, 0.3]);
        let diff = square().pontryagin_box(&bw).unwrap();
        let verts: Vec<DVector<f64>> = [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)]
            .iter()
            .map(|(a, b)| &bw * DVector::from_vec(vec![*a, *b]))
            .collect();
        let mut inside = 0;
        for ix in -20..=20 {
            for iy in -20..=20 {
                let z = DVector::from_vec(vec![ix as f64 / 20.0, iy as f64 / 20.0]);
                let by_vertices = verts.iter().all(|w| square().contains(&(&z + w), 1e-12));
                assert_eq!(diff.contains(&z, 1e-12), by_vertices, "{z}");
                inside += by_vertices as usize;
            }
        }
        assert!(inside > 100 && inside < 41 * 41);
    }

    #[test]
    fn bad_shapes_and_values_are_errors() {
        assert!(Polytope::new(DMatrix::zeros(2, 2), DVector::zeros(3)).is_err());
        assert!(Polytope::new(DMatrix::from_element(1, 1, f64::NAN), DVector::zeros(1)).is_err());
        let zero_row = Polytope::new(DMatrix::zeros(1, 2), DVector::from_vec(vec![-1.0])).unwrap();
        assert!(zero_row.normalized().is_err());
    }
}
