//! Worst case of one linear constraint row over every uplink arrival pattern of a blackout.
//!
//! During a downlink blackout of i steps, the controller knows u_s (applied at the last
//! reported step s) and the commands it sent for steps s+1..s+i, not which arrived. A row of
//! Õ∞(i) evaluated at x̂(t, Θ) is `const + Σ_j c_j · u_{s+j}` with known coefficients c_j
//! (j = 0..i). What u_{s+j} is depends on the pattern Θ and the actuator:
//!
//! * zero-order hold (Reference Reset): u_{s+j} is the most recently arrived input; the worst
//!   case over the 2^i patterns is a dynamic program over "which input is held now",
//! * integrator (Additive Update): u_{s+j} = u_s + Σ_{arrived j' <= j} δ_{j'}; the worst case
//!   separates per packet.
//!
//! Brute-force enumeration is kept as the oracle ([`rr_brute_force`], [`au_brute_force`]).

/// Coefficients c_j and held candidates for one row: `coef[j]` multiplies the input applied at
/// relative step j (m entries each); `inputs[0]` is u_s (always "arrived"), `inputs[j]` for
/// j >= 1 is the command sent for step s+j (`None` = empty packet, which never changes the hold).
pub struct Row<'a> {
    /// Per-step coefficients, `coef[j]` of length m.
    pub coef: &'a [&'a [f64]],
    /// Per-step candidates as described above.
    pub inputs: &'a [Option<&'a [f64]>],
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Suffix sums S_j = Σ_{j' >= j} c_{j'} (each of length m).
fn suffix_sums(coef: &[&[f64]]) -> Vec<Vec<f64>> {
    let m = coef.first().map_or(0, |c| c.len());
    let mut out = vec![vec![0.0; m]; coef.len() + 1];
    for j in (0..coef.len()).rev() {
        for d in 0..m {
            out[j][d] = out[j + 1][d] + coef[j][d];
        }
    }
    out
}

/// Worst case under a zero-order hold, by dynamic programming over arrival times.
///
/// If the input arrived at step j holds until the next arrival at j', it contributes
/// (S_j - S_{j'}) · v_j. So g(j) = S_j·v_j + max(0, max_{j' > j} (g(j') - S_{j'}·v_j)) and the
/// answer is g(0). For scalar inputs the inner max is an upper envelope of lines in v_j,
/// queried with a Li Chao tree: O(i log i); otherwise the direct O(i^2) recursion.
pub fn rr_worst_case(row: &Row) -> f64 {
    let n = row.coef.len();
    debug_assert_eq!(row.inputs.len(), n);
    if n == 0 {
        return 0.0;
    }
    let s = suffix_sums(row.coef);
    let scalar = row.coef[0].len() == 1;
    if scalar {
        rr_scalar(row, &s)
    } else {
        rr_quadratic(row, &s)
    }
}

fn rr_quadratic(row: &Row, s: &[Vec<f64>]) -> f64 {
    let n = row.coef.len();
    let mut g = vec![f64::NEG_INFINITY; n];
    for j in (0..n).rev() {
        let Some(v) = row.inputs[j] else { continue };
        let mut best = 0.0f64;
        for (jp, gjp) in g.iter().enumerate().skip(j + 1) {
            if gjp.is_finite() {
                best = best.max(gjp - dot(&s[jp], v));
            }
        }
        g[j] = dot(&s[j], v) + best;
    }
    g[0]
}

fn rr_scalar(row: &Row, s: &[Vec<f64>]) -> f64 {
    let n = row.coef.len();
    let mut xs: Vec<f64> = row.inputs.iter().filter_map(|v| v.map(|v| v[0])).collect();
    xs.sort_by(f64::total_cmp);
    xs.dedup();
    let mut tree = LiChao::new(xs);
    let mut g0 = 0.0;
    for j in (0..n).rev() {
        let Some(v) = row.inputs[j] else { continue };
        let x = v[0];
        let best = tree.query(x).max(0.0);
        let g = s[j][0] * x + best;
        if j == 0 {
            g0 = g;
        } else {
            tree.insert(Line {
                slope: -s[j][0],
                intercept: g,
            });
        }
    }
    g0
}

#[derive(Clone, Copy)]
struct Line {
    slope: f64,
    intercept: f64,
}

impl Line {
    fn at(&self, x: f64) -> f64 {
        self.slope * x + self.intercept
    }
}

/// Upper envelope of lines over a fixed sorted set of query points.
#[derive(Clone)]
struct LiChao {
    xs: Vec<f64>,
    nodes: Vec<Option<Line>>,
}

impl LiChao {
    fn new(xs: Vec<f64>) -> Self {
        let size = 4 * xs.len().max(1);
        Self {
            xs,
            nodes: vec![None; size],
        }
    }

    fn clear(&mut self) {
        self.nodes.iter_mut().for_each(|n| *n = None);
    }

    fn insert(&mut self, line: Line) {
        if !self.xs.is_empty() {
            self.insert_at(1, 0, self.xs.len() - 1, line);
        }
    }

    fn insert_at(&mut self, node: usize, lo: usize, hi: usize, mut line: Line) {
        let Some(mut cur) = self.nodes[node] else {
            self.nodes[node] = Some(line);
            return;
        };
        let mid = (lo + hi) / 2;
        let (xl, xm, xr) = (self.xs[lo], self.xs[mid], self.xs[hi]);
        if line.at(xm) > cur.at(xm) {
            std::mem::swap(&mut cur, &mut line);
            self.nodes[node] = Some(cur);
        }
        // `cur` (stored) wins at mid; in exact arithmetic the loser can win on one side only.
        // Query points a few ulps apart can make rounding claim both: then it goes to both,
        // which is still exact (every stored line is a real candidate) and never drops the
        // line that wins somewhere.
        if lo == hi {
            return;
        }
        if line.at(xl) > cur.at(xl) {
            self.insert_at(2 * node, lo, mid, line);
        }
        if line.at(xr) > cur.at(xr) {
            self.insert_at(2 * node + 1, mid + 1, hi, line);
        }
    }

    fn query(&self, x: f64) -> f64 {
        match self.xs.binary_search_by(|p| p.total_cmp(&x)) {
            Ok(idx) => self.query_slot(idx, x),
            Err(_) => f64::NEG_INFINITY,
        }
    }

    /// Query at `x`, which is `self.xs[idx]`.
    fn query_slot(&self, idx: usize, x: f64) -> f64 {
        let (mut node, mut lo, mut hi) = (1usize, 0usize, self.xs.len() - 1);
        let mut best = f64::NEG_INFINITY;
        loop {
            match self.nodes[node] {
                Some(l) => best = best.max(l.at(x)),
                None => return best,
            }
            if lo == hi {
                return best;
            }
            let mid = (lo + hi) / 2;
            if idx <= mid {
                node *= 2;
                hi = mid;
            } else {
                node = 2 * node + 1;
                lo = mid + 1;
            }
        }
    }
}

/// Scalar-input zero-order-hold worst case, reusable across the rows of one step: the sort of
/// the candidate inputs and the tree storage are shared, so a step with R rows costs one sort
/// and R passes of O(i log i) without allocation.
#[derive(Clone)]
pub struct RrScalar {
    /// Candidate value of each relative step (NaN = empty packet).
    values: Vec<f64>,
    /// Position of each step's value among the sorted distinct values.
    slot: Vec<usize>,
    tree: LiChao,
}

impl RrScalar {
    /// Prepares for the candidates `inputs` (`inputs[0]` = u_s, `None` = empty packet).
    pub fn new(inputs: &[Option<f64>]) -> Self {
        let mut xs: Vec<f64> = inputs.iter().flatten().copied().collect();
        xs.sort_by(f64::total_cmp);
        xs.dedup();
        let slot = inputs
            .iter()
            .map(|v| {
                v.map_or(usize::MAX, |v| {
                    xs.binary_search_by(|p| p.total_cmp(&v))
                        .unwrap_or(usize::MAX)
                })
            })
            .collect();
        let values = inputs.iter().map(|v| v.unwrap_or(f64::NAN)).collect();
        Self {
            values,
            slot,
            tree: LiChao::new(xs),
        }
    }

    /// An empty workspace, to be [`RrScalar::reset`] before use.
    pub fn empty() -> Self {
        Self {
            values: Vec::new(),
            slot: Vec::new(),
            tree: LiChao::new(Vec::new()),
        }
    }

    /// Prepares for new candidates like [`RrScalar::new`], reusing the buffers (no allocation
    /// once they have grown to the longest blackout seen).
    pub fn reset(&mut self, inputs: &[Option<f64>]) {
        let xs = &mut self.tree.xs;
        xs.clear();
        xs.extend(inputs.iter().flatten().copied());
        xs.sort_by(f64::total_cmp);
        xs.dedup();
        self.slot.clear();
        self.slot.extend(inputs.iter().map(|v| {
            v.map_or(usize::MAX, |v| {
                xs.binary_search_by(|p| p.total_cmp(&v))
                    .unwrap_or(usize::MAX)
            })
        }));
        self.values.clear();
        self.values
            .extend(inputs.iter().map(|v| v.unwrap_or(f64::NAN)));
        let size = 4 * xs.len().max(1);
        self.tree.nodes.resize(size, None);
    }

    /// The worst case for one row whose coefficient of relative step j is `coef_rev[i - j]`
    /// (the natural order of the prediction powers A^l B, l = i - j).
    pub fn worst_rev(&mut self, coef_rev: &[f64]) -> f64 {
        let n = self.values.len();
        debug_assert_eq!(coef_rev.len(), n);
        self.tree.clear();
        let mut suffix = 0.0;
        let mut g0 = 0.0;
        for j in (0..n).rev() {
            suffix += coef_rev[n - 1 - j];
            if self.slot[j] == usize::MAX {
                continue;
            }
            let x = self.values[j];
            let best = self.tree.query_slot(self.slot[j], x).max(0.0);
            let g = suffix * x + best;
            if j == 0 {
                g0 = g;
            } else {
                self.tree.insert(Line {
                    slope: -suffix,
                    intercept: g,
                });
            }
        }
        g0
    }
}

/// Worst case under a zero-order hold by enumerating all 2^i arrival patterns (the oracle).
pub fn rr_brute_force(row: &Row) -> f64 {
    let n = row.coef.len();
    if n == 0 {
        return 0.0;
    }
    let i = n - 1;
    assert!(i < 31, "brute force is for short blackouts");
    let mut worst = f64::NEG_INFINITY;
    for pattern in 0u32..(1u32 << i) {
        let mut held = row.inputs[0].expect("u_s is always known");
        let mut total = dot(row.coef[0], held);
        for j in 1..n {
            if pattern & (1 << (j - 1)) != 0
                && let Some(v) = row.inputs[j]
            {
                held = v;
            }
            total += dot(row.coef[j], held);
        }
        worst = worst.max(total);
    }
    worst
}

/// Worst case under an integrator: `coef` as in [`Row`], `extra` the coefficient that multiplies
/// the applied input û(t-1) itself in the row (the u-part g of the MOAS row, since the new input
/// is û + v). Each arrived increment δ_j adds (S_j + extra) · δ_j, independently of the others.
pub fn au_worst_case(row: &Row, extra: &[f64]) -> f64 {
    let n = row.coef.len();
    if n == 0 {
        return 0.0;
    }
    let s = suffix_sums(row.coef);
    let u_s = row.inputs[0].expect("u_s is always known");
    let plus = |j: usize, v: &[f64]| -> f64 {
        s[j].iter()
            .zip(extra)
            .zip(v)
            .map(|((a, e), x)| (a + e) * x)
            .sum()
    };
    let mut total = plus(0, u_s);
    for j in 1..n {
        if let Some(d) = row.inputs[j] {
            total += plus(j, d).max(0.0);
        }
    }
    total
}

/// Scalar-input [`au_worst_case`] without allocation; `coef_rev[i - j]` is the coefficient of
/// relative step j and `inputs[0]` is u_s (`None` = empty packet).
pub fn au_scalar_rev(coef_rev: &[f64], inputs: &[Option<f64>], extra: f64) -> f64 {
    let n = inputs.len();
    let mut suffix = 0.0;
    let mut total = 0.0;
    for j in (0..n).rev() {
        suffix += coef_rev[n - 1 - j];
        match (j, inputs[j]) {
            (0, Some(u_s)) => total += (suffix + extra) * u_s,
            (_, Some(d)) => total += ((suffix + extra) * d).max(0.0),
            _ => {}
        }
    }
    total
}

/// Integrator worst case by enumeration (the oracle for [`au_worst_case`]).
pub fn au_brute_force(row: &Row, extra: &[f64]) -> f64 {
    let n = row.coef.len();
    if n == 0 {
        return 0.0;
    }
    let i = n - 1;
    assert!(i < 31, "brute force is for short blackouts");
    let mut worst = f64::NEG_INFINITY;
    for pattern in 0u32..(1u32 << i) {
        let mut u: Vec<f64> = row.inputs[0].expect("u_s is always known").to_vec();
        let mut total = dot(row.coef[0], &u);
        for j in 1..n {
            if pattern & (1 << (j - 1)) != 0
                && let Some(d) = row.inputs[j]
            {
                for (uk, dk) in u.iter_mut().zip(d) {
                    *uk += dk;
                }
            }
            total += dot(row.coef[j], &u);
        }
        total += dot(extra, &u);
        worst = worst.max(total);
    }
    worst
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_instance(
        rng: &mut ChaCha8Rng,
        i: usize,
        m: usize,
    ) -> (Vec<Vec<f64>>, Vec<Option<Vec<f64>>>) {
        let coef: Vec<Vec<f64>> = (0..=i)
            .map(|_| (0..m).map(|_| rng.random_range(-1.0..1.0)).collect())
            .collect();
        let inputs: Vec<Option<Vec<f64>>> = (0..=i)
            .map(|j| {
                // Some empty packets and some repeated values, as in real runs.
                if j > 0 && rng.random_bool(0.2) {
                    None
                } else if rng.random_bool(0.2) {
                    Some(vec![0.5; m])
                } else if rng.random_bool(0.2) {
                    // A few ulps from another candidate: Li Chao ties must not lose a line.
                    Some(vec![
                        0.5 + rng.random_range(-4i32..=4) as f64 * f64::EPSILON;
                        m
                    ])
                } else {
                    Some((0..m).map(|_| rng.random_range(-3.0..3.0)).collect())
                }
            })
            .collect();
        (coef, inputs)
    }

    fn with_row<R>(coef: &[Vec<f64>], inputs: &[Option<Vec<f64>>], f: impl FnOnce(&Row) -> R) -> R {
        let c: Vec<&[f64]> = coef.iter().map(|c| c.as_slice()).collect();
        let v: Vec<Option<&[f64]>> = inputs.iter().map(|v| v.as_deref()).collect();
        f(&Row {
            coef: &c,
            inputs: &v,
        })
    }

    #[test]
    fn rr_dynamic_program_equals_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut count = 0;
        for i in 0..=14 {
            for m in [1usize, 2] {
                for _ in 0..40 {
                    let (coef, inputs) = random_instance(&mut rng, i, m);
                    let (dp, bf) =
                        with_row(&coef, &inputs, |r| (rr_worst_case(r), rr_brute_force(r)));
                    assert!(
                        (dp - bf).abs() <= 1e-12 * (1.0 + bf.abs()),
                        "i={i} m={m}: dp {dp} brute {bf}"
                    );
                    count += 1;
                }
            }
        }
        assert!(count >= 1000);
    }

    #[test]
    fn au_separation_equals_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut count = 0;
        for i in 0..=14 {
            for m in [1usize, 2] {
                for _ in 0..40 {
                    let (coef, inputs) = random_instance(&mut rng, i, m);
                    let extra: Vec<f64> = (0..m).map(|_| rng.random_range(-1.0..1.0)).collect();
                    let (dp, bf) = with_row(&coef, &inputs, |r| {
                        (au_worst_case(r, &extra), au_brute_force(r, &extra))
                    });
                    assert!(
                        (dp - bf).abs() <= 1e-12 * (1.0 + bf.abs()),
                        "i={i} m={m}: {dp} vs {bf}"
                    );
                    if m == 1 {
                        let rev: Vec<f64> = coef.iter().rev().map(|c| c[0]).collect();
                        let sc: Vec<Option<f64>> =
                            inputs.iter().map(|v| v.as_ref().map(|v| v[0])).collect();
                        let fast = au_scalar_rev(&rev, &sc, extra[0]);
                        assert!(
                            (fast - bf).abs() <= 1e-12 * (1.0 + bf.abs()),
                            "i={i}: {fast} vs {bf}"
                        );
                    }
                    count += 1;
                }
            }
        }
        assert!(count >= 1000);
    }

    #[test]
    fn candidates_a_few_ulps_apart_keep_the_winning_line() {
        // Found by the 10,000-run sweep (segway, rg-rr): two consecutive inputs 2e-15 apart made
        // the Li Chao insertion send a line to the wrong half and under-estimate the worst case.
        let rev = [
            -0.003645547725725773,
            -0.003549119404992607,
            -0.0033685017372478004,
        ];
        let inputs = [
            Some(-9.90128134659977),
            Some(-10.304121600250092),
            Some(-10.30412160025009),
        ];
        let coef: Vec<Vec<f64>> = rev.iter().rev().map(|c| vec![*c]).collect();
        let vals: Vec<Vec<f64>> = inputs.iter().map(|v| vec![v.unwrap()]).collect();
        let bf = with_row(
            &coef,
            &vals.into_iter().map(Some).collect::<Vec<_>>(),
            rr_brute_force,
        );
        let fast = RrScalar::new(&inputs).worst_rev(&rev);
        assert!((fast - bf).abs() <= 1e-15, "{fast} vs {bf}");
    }

    #[test]
    fn reusable_scalar_workspace_equals_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        for i in 0..=14 {
            for _ in 0..20 {
                let (coef, inputs) = random_instance(&mut rng, i, 1);
                let bf = with_row(&coef, &inputs, rr_brute_force);
                let scalars: Vec<Option<f64>> =
                    inputs.iter().map(|v| v.as_ref().map(|v| v[0])).collect();
                let mut ws = RrScalar::new(&scalars);
                let rev: Vec<f64> = coef.iter().rev().map(|c| c[0]).collect();
                // Twice: the workspace must reset between rows.
                for _ in 0..2 {
                    let fast = ws.worst_rev(&rev);
                    assert!(
                        (fast - bf).abs() <= 1e-12 * (1.0 + bf.abs()),
                        "i={i}: {fast} vs {bf}"
                    );
                }
            }
        }
    }

    #[test]
    fn li_chao_matches_the_quadratic_recursion_on_long_blackouts() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for i in [50usize, 200, 600] {
            let (coef, inputs) = random_instance(&mut rng, i, 1);
            let c: Vec<&[f64]> = coef.iter().map(|c| c.as_slice()).collect();
            let v: Vec<Option<&[f64]>> = inputs.iter().map(|v| v.as_deref()).collect();
            let row = Row {
                coef: &c,
                inputs: &v,
            };
            let s = suffix_sums(&c);
            let (fast, slow) = (rr_scalar(&row, &s), rr_quadratic(&row, &s));
            assert!(
                (fast - slow).abs() <= 1e-10 * (1.0 + slow.abs()),
                "i={i}: {fast} vs {slow}"
            );
        }
    }
}
