//! The actuator-side admissibility monitor (beyond the thesis): the actuator has the measured
//! state x_t, so it checks every command before applying it, and safety no longer depends on the
//! controller.
//!
//! * Zero-order hold: v is applied only if (x_t, v) lies in the set of pairs for which holding v
//!   keeps every future output in Y for every future disturbance, i.e. the MOAS tightened by
//!   F_{k-1} at prediction step k (nothing at k = 0). The rows are computed at design time
//!   (`governor::monitor`) and checked here as one matrix-vector product.
//! * Integrator: the same set, for the input u_{t-1} + Δ the increment would produce.
//! * MPC actuator: a received sequence is applied only if its nominal rollout from x_t meets the
//!   stage constraints and ends, with its wrap v, in the terminal set (rows over (x, v)).
//!
//! A rejected command leaves the current input in place; that input is still admissible because
//! the set is invariant under holding it (robustly so for the RG sets).
//!
//! Plain `Vec<f64>` arithmetic only: this runs on the plant-side board, without a solver.

use serde::{Deserialize, Serialize};

use crate::ActuatorError;

/// Linear rows `rows z <= rhs` over z = (x, v): n state entries, then m input entries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairRows {
    /// One row per constraint, n + m entries each.
    pub rows: Vec<Vec<f64>>,
    /// Right-hand sides, one per row.
    pub rhs: Vec<f64>,
}

/// The nominal model an MPC sequence is rolled out on, with its stage constraints over (x, u).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rollout {
    /// A, n rows of n.
    pub a: Vec<Vec<f64>>,
    /// B, n rows of m.
    pub b: Vec<Vec<f64>>,
    /// Stage constraints H (C x + D u) <= h as rows over (x, u).
    pub stage: PairRows,
}

/// What the monitor checks, as a design hands it to the actuator (plain matrices).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MonitorSet {
    /// State dimension n.
    pub n: usize,
    /// Input dimension m.
    pub m: usize,
    /// The admissible pairs (x, v): for the RG actuators the input held, for the MPC actuator
    /// the terminal set over (x(N), wrap v).
    pub pairs: PairRows,
    /// For the MPC actuator: the model and stage constraints of the rollout.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rollout: Option<Rollout>,
    /// Slack added to every right-hand side: the rounding a correct design's commands carry.
    pub tolerance: f64,
    /// For the tube actuator: rows over the deviation e = x - z (n entries each) that every
    /// e in the tube's F∞ meets, `H (C + D K_a) e <= τ` (the directions the tightening used).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deviation: Option<PairRows>,
}

/// The `monitor` entry of an actuator spec: `false` turns the monitor off (experiments), a
/// table gives its set (written by `safeloop setup`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum MonitorSpec {
    /// `monitor = false`: off. `true` without a set is refused when the actuator is built.
    Switch(bool),
    /// On, with this set.
    Set(Box<MonitorSet>),
}

/// How step 0 of a session was decided (see [`Monitor::start_input`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum StartStatus {
    /// No monitor: the configured initial input was applied unchecked.
    Unchecked,
    /// The configured initial input is admissible for x_0 and was applied.
    Admissible,
    /// The configured initial input is not admissible for x_0; an admissible one found by the
    /// 1-D search along each input coordinate was applied instead.
    Adjusted,
    /// No admissible input was found for x_0: the configured initial input is held and every
    /// command is still checked (the daemon raises an error event).
    NoAdmissibleInput,
}

/// Dense row-major rows with the tolerance folded into the right-hand side.
#[derive(Debug, Clone)]
struct Rows {
    width: usize,
    a: Vec<f64>,
    b: Vec<f64>,
    /// The rows of the full blocks of `LANES` again, per block column by column (one lane per
    /// row), for the membership check over a block of rows at once.
    blocks: Vec<[f64; LANES]>,
}

/// Rows checked at once by [`Rows::holds`].
const LANES: usize = 8;

impl Rows {
    fn new(what: &str, p: &PairRows, width: usize, tol: f64) -> Result<Self, ActuatorError> {
        if p.rows.len() != p.rhs.len() {
            return Err(bad(format!(
                "{what}: {} rows, {} right-hand sides",
                p.rows.len(),
                p.rhs.len()
            )));
        }
        let mut a = Vec::with_capacity(p.rows.len() * width);
        for (i, r) in p.rows.iter().enumerate() {
            if r.len() != width || r.iter().any(|v| !v.is_finite()) {
                return Err(bad(format!(
                    "{what}: row {i} is not {width} finite numbers"
                )));
            }
            a.extend_from_slice(r);
        }
        if p.rhs.iter().any(|v| !v.is_finite()) {
            return Err(bad(format!("{what}: a right-hand side is not finite")));
        }
        let b = p.rhs.iter().map(|h| h + tol * h.abs().max(1.0)).collect();
        let blocks = a
            .chunks_exact((width * LANES).max(1))
            .flat_map(|blk| (0..width).map(move |j| std::array::from_fn(|q| blk[q * width + j])))
            .collect();
        Ok(Rows {
            width,
            a,
            b,
            blocks,
        })
    }

    /// Every row holds for z = (x, v) (false on NaN). Each row's left-hand side is the sum of
    /// the x part and the v part, each summed in column order, as [`dot`] sums them.
    fn holds(&self, x: &[f64], v: &[f64]) -> bool {
        let n = x.len();
        let mut ok = true;
        let mut full = 0;
        if n + v.len() == self.width {
            let blocks = self.blocks.chunks_exact(self.width.max(1));
            for (blk, b) in blocks.zip(self.b.chunks_exact(LANES)) {
                let (cx, cv) = blk.split_at(n);
                let (sx, sv) = (block_dot(cx, x), block_dot(cv, v));
                for ((sx, sv), b) in sx.iter().zip(&sv).zip(b) {
                    ok &= sx + sv <= *b;
                }
                full += 1;
            }
        }
        let rest = self
            .a
            .chunks_exact(self.width)
            .zip(&self.b)
            .skip(full * LANES);
        ok && rest.into_iter().all(|(row, b)| {
            let lhs = dot(&row[..n], x) + dot(&row[n..], v);
            lhs <= *b
        })
    }

    /// The interval of v_i with x and the other entries of v fixed, or `None` when empty.
    fn interval(&self, x: &[f64], v: &[f64], i: usize) -> Option<(f64, f64)> {
        let n = x.len();
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for (row, b) in self.a.chunks_exact(self.width).zip(&self.b) {
            let c = row[n + i];
            let rest = b - dot(&row[..n], x) - dot(&row[n..], v) + c * v[i];
            if c.abs() < 1e-14 {
                // NaN refuses too.
                if rest.is_nan() || rest < 0.0 {
                    return None;
                }
            } else if c > 0.0 {
                hi = hi.min(rest / c);
            } else {
                lo = lo.max(rest / c);
            }
        }
        (lo <= hi).then_some((lo, hi))
    }
}

/// The dot products of `LANES` rows stored column by column in `cols` with `z`.
fn block_dot(cols: &[[f64; LANES]], z: &[f64]) -> [f64; LANES] {
    let mut s = [-0.0f64; LANES];
    for (col, zj) in cols.iter().zip(z) {
        for q in 0..LANES {
            s[q] += col[q] * zj;
        }
    }
    s
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(a, b)| a * b).sum()
}

fn bad(msg: String) -> ActuatorError {
    ActuatorError::Monitor(msg)
}

fn flat(what: &str, m: &[Vec<f64>], rows: usize, cols: usize) -> Result<Vec<f64>, ActuatorError> {
    if m.len() != rows
        || m.iter()
            .any(|r| r.len() != cols || r.iter().any(|v| !v.is_finite()))
    {
        return Err(bad(format!("{what} must be {rows} finite rows of {cols}")));
    }
    Ok(m.concat())
}

/// The monitor as the actuator runs it: the set's rows flattened once, checked every step.
#[derive(Debug, Clone)]
pub struct Monitor {
    n: usize,
    m: usize,
    pairs: Rows,
    /// (A, B, stage rows) for sequences.
    rollout: Option<(Vec<f64>, Vec<f64>, Rows)>,
    /// Rows over e = x - z (tube actuator).
    deviation: Option<Rows>,
}

impl Monitor {
    /// Checks the set's dimensions and finiteness and flattens it.
    pub fn new(set: &MonitorSet) -> Result<Self, ActuatorError> {
        let (n, m) = (set.n, set.m);
        if n == 0 || m == 0 {
            return Err(bad(format!("dimensions n = {n}, m = {m}")));
        }
        if !(set.tolerance.is_finite() && (0.0..1e-3).contains(&set.tolerance)) {
            return Err(bad(format!("tolerance {} not in [0, 1e-3)", set.tolerance)));
        }
        let pairs = Rows::new("monitor.pairs", &set.pairs, n + m, set.tolerance)?;
        let rollout = match &set.rollout {
            None => None,
            Some(r) => Some((
                flat("monitor.rollout.a", &r.a, n, n)?,
                flat("monitor.rollout.b", &r.b, n, m)?,
                Rows::new("monitor.rollout.stage", &r.stage, n + m, set.tolerance)?,
            )),
        };
        let deviation = match &set.deviation {
            None => None,
            Some(d) => Some(Rows::new("monitor.deviation", d, n, set.tolerance)?),
        };
        Ok(Monitor {
            n,
            m,
            pairs,
            rollout,
            deviation,
        })
    }

    /// State dimension n.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Input dimension m.
    pub fn m(&self) -> usize {
        self.m
    }

    /// Whether the set has deviation rows (a tube actuator's set).
    pub fn has_deviation(&self) -> bool {
        self.deviation.is_some()
    }

    /// Whether the deviation e = x - z meets every deviation row (true when the set has none;
    /// false on NaN or a wrong dimension).
    pub fn admits_deviation(&self, e: &[f64]) -> bool {
        let Some(rows) = &self.deviation else {
            return true;
        };
        e.len() == self.n && e.iter().all(|v| v.is_finite()) && rows.holds(e, &[])
    }

    /// Whether (x, v) is an admissible pair: right dimensions, finite, every row holds.
    pub fn admits(&self, x: &[f64], v: &[f64]) -> bool {
        x.len() == self.n
            && v.len() == self.m
            && x.iter().chain(v).all(|e| e.is_finite())
            && self.pairs.holds(x, v)
    }

    /// Whether the sequence `inputs` (inputs for steps t, t+1, ..., then the wrap v) applied
    /// from x_t keeps every stage constraint and ends with (x(N), v) in the terminal set.
    /// Without a rollout model only the pair (x_t, wrap) is checked.
    pub fn admits_sequence(&self, x: &[f64], inputs: &[Vec<f64>]) -> bool {
        let Some((wrap, stage_inputs)) = inputs.split_last() else {
            return false;
        };
        if x.len() != self.n || x.iter().any(|v| !v.is_finite()) {
            return false;
        }
        let Some((a, b, stage)) = &self.rollout else {
            return stage_inputs.is_empty() && self.admits(x, wrap);
        };
        let n = self.n;
        let mut xk = x.to_vec();
        let mut next = vec![0.0; n];
        for u in stage_inputs {
            if u.len() != self.m || u.iter().any(|v| !v.is_finite()) || !stage.holds(&xk, u) {
                return false;
            }
            for (i, out) in next.iter_mut().enumerate() {
                *out = dot(&a[i * n..(i + 1) * n], &xk) + dot(&b[i * self.m..(i + 1) * self.m], u);
            }
            std::mem::swap(&mut xk, &mut next);
            // A huge but finite sequence can overflow the rollout: refuse, never propagate inf.
            if xk.iter().any(|v| !v.is_finite()) {
                return false;
            }
        }
        self.admits(&xk, wrap)
    }

    /// An input admissible for x_0 without a solver: `preferred` if it is admissible, else the
    /// result of clamping each coordinate in turn into its admissible interval (the others
    /// fixed), first from `preferred`, then from 0. `None` when neither lands in the set.
    pub fn start_input(&self, x0: &[f64], preferred: &[f64]) -> Option<Vec<f64>> {
        if x0.len() != self.n || x0.iter().any(|v| !v.is_finite()) {
            return None;
        }
        if self.admits(x0, preferred) {
            return Some(preferred.to_vec());
        }
        let finite_pref = preferred.len() == self.m && preferred.iter().all(|v| v.is_finite());
        let seeds: Vec<Vec<f64>> = if finite_pref {
            vec![preferred.to_vec(), vec![0.0; self.m]]
        } else {
            vec![vec![0.0; self.m]]
        };
        for mut v in seeds {
            for i in 0..self.m {
                let Some((lo, hi)) = self.pairs.interval(x0, &v, i) else {
                    break;
                };
                // Halfway to the middle of the interval when it is bounded: the boundary is
                // admissible but has no room for rounding.
                let clamped = v[i].clamp(lo, hi);
                v[i] = if lo.is_finite() && hi.is_finite() {
                    0.5 * (clamped + 0.5 * (lo + hi))
                } else {
                    clamped
                };
            }
            if self.admits(x0, &v) {
                return Some(v);
            }
        }
        None
    }
}

/// The monitor an actuator spec asks for: `None` when off or absent.
pub fn from_spec(spec: Option<&MonitorSpec>) -> Result<Option<Monitor>, ActuatorError> {
    match spec {
        None | Some(MonitorSpec::Switch(false)) => Ok(None),
        Some(MonitorSpec::Switch(true)) => Err(bad(
            "monitor = true needs its set (`safeloop setup` writes it); monitor = false turns it off"
                .into(),
        )),
        Some(MonitorSpec::Set(set)) => Monitor::new(set).map(Some),
    }
}

/// Test fixture: the scalar box |x| <= a, |v| <= b as pair rows on (x, v).
#[cfg(test)]
pub(crate) fn scalar_box(a: f64, b: f64) -> PairRows {
    PairRows {
        rows: vec![
            vec![1.0, 0.0],
            vec![-1.0, 0.0],
            vec![0.0, 1.0],
            vec![0.0, -1.0],
        ],
        rhs: vec![a, a, b, b],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// x in [-1, 1], v in [-1, 1], x + v <= 1.5.
    fn set() -> MonitorSet {
        MonitorSet {
            n: 1,
            m: 1,
            pairs: PairRows {
                rows: vec![
                    vec![1.0, 0.0],
                    vec![-1.0, 0.0],
                    vec![0.0, 1.0],
                    vec![0.0, -1.0],
                    vec![1.0, 1.0],
                ],
                rhs: vec![1.0, 1.0, 1.0, 1.0, 1.5],
            },
            rollout: None,
            tolerance: 0.0,
            deviation: None,
        }
    }

    #[test]
    fn pairs_are_checked_row_by_row_and_nan_is_refused() {
        let mon = Monitor::new(&set()).unwrap();
        assert!(mon.admits(&[0.5], &[1.0]));
        assert!(!mon.admits(&[0.6], &[1.0]));
        assert!(!mon.admits(&[0.0], &[f64::NAN]));
        assert!(!mon.admits(&[0.0], &[0.0, 0.0]));
        assert!(!mon.admits(&[f64::INFINITY], &[0.0]));
    }

    #[test]
    fn start_input_keeps_an_admissible_one_and_searches_otherwise() {
        let mon = Monitor::new(&set()).unwrap();
        assert_eq!(mon.start_input(&[0.2], &[0.3]), Some(vec![0.3]));
        // v = 2 is outside: interval for x = 0.9 is [-1, 0.6]; halfway from 0.6 to the middle.
        let v = mon.start_input(&[0.9], &[2.0]).unwrap();
        assert!(
            (v[0] - 0.5 * (0.6 + 0.5 * (-1.0 + 0.6))).abs() < 1e-12,
            "{v:?}"
        );
        assert!(mon.admits(&[0.9], &v));
        // x outside [-1, 1]: no input helps.
        assert_eq!(mon.start_input(&[1.2], &[0.0]), None);
    }

    #[test]
    fn sequences_are_rolled_out_and_end_in_the_terminal_set() {
        let mut s = set();
        // x+ = x + u; stage |x| <= 1, |u| <= 1.
        s.rollout = Some(Rollout {
            a: vec![vec![1.0]],
            b: vec![vec![1.0]],
            stage: PairRows {
                rows: vec![
                    vec![1.0, 0.0],
                    vec![-1.0, 0.0],
                    vec![0.0, 1.0],
                    vec![0.0, -1.0],
                ],
                rhs: vec![1.0; 4],
            },
        });
        let mon = Monitor::new(&s).unwrap();
        let seq = |v: &[f64]| v.iter().map(|v| vec![*v]).collect::<Vec<_>>();
        assert!(mon.admits_sequence(&[0.0], &seq(&[0.5, 0.4, 0.0])));
        // x(1) = 0.9, x(2) = 1.3 breaks the stage constraint at step 2.
        assert!(!mon.admits_sequence(&[0.0], &seq(&[0.9, 0.4, 0.3, 0.0])));
        // ends at x = 0.9 with wrap 1.0: x + v = 1.9 > 1.5.
        assert!(!mon.admits_sequence(&[0.0], &seq(&[0.9, 1.0])));
        assert!(!mon.admits_sequence(&[0.0], &[]));
        assert!(!mon.admits_sequence(&[0.0], &seq(&[1e308, 0.0])));
    }

    #[test]
    fn deviation_rows_bound_x_minus_z_and_refuse_nan() {
        let mut s = set();
        assert!(Monitor::new(&s).unwrap().admits_deviation(&[5.0]));
        s.deviation = Some(PairRows {
            rows: vec![vec![1.0], vec![-1.0]],
            rhs: vec![0.1, 0.2],
        });
        let mon = Monitor::new(&s).unwrap();
        assert!(mon.has_deviation());
        assert!(mon.admits_deviation(&[0.1]) && mon.admits_deviation(&[-0.2]));
        assert!(!mon.admits_deviation(&[0.11]) && !mon.admits_deviation(&[-0.21]));
        assert!(!mon.admits_deviation(&[f64::NAN]) && !mon.admits_deviation(&[0.0, 0.0]));
        s.deviation.as_mut().unwrap().rows[1] = vec![1.0, 2.0];
        assert!(
            Monitor::new(&s)
                .unwrap_err()
                .to_string()
                .contains("deviation")
        );
    }

    #[test]
    fn specs_parse_as_false_or_a_table_and_bad_sets_are_refused() {
        #[derive(Deserialize)]
        struct W {
            monitor: MonitorSpec,
        }
        let w: W = toml::from_str("monitor = false").unwrap();
        assert_eq!(w.monitor, MonitorSpec::Switch(false));
        assert!(from_spec(Some(&w.monitor)).unwrap().is_none());
        assert!(from_spec(Some(&MonitorSpec::Switch(true))).is_err());
        let text = toml::to_string(&std::collections::BTreeMap::from([(
            "monitor",
            MonitorSpec::Set(Box::new(set())),
        )]))
        .unwrap();
        let w: W = toml::from_str(&text).unwrap();
        assert_eq!(w.monitor, MonitorSpec::Set(Box::new(set())));
        let mut broken = set();
        broken.pairs.rows[2] = vec![0.0];
        let e = Monitor::new(&broken).unwrap_err();
        assert!(e.to_string().contains("row 2"), "{e}");
        assert_eq!(e.exit_code(), 2);
    }
}
