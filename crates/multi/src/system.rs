//! A multi-agent plant (thesis 5.1): one joint LTI model with its state split among the sensors
//! and its input among the actuators, plus the structure the controller exploits (which states
//! each actuator can move, whether the dynamics are decoupled).

use std::ops::Range;

use nalgebra::{DMatrix, DVector};
use plant::{LinearModel, Loop};

use crate::MultiError;

/// A coupled constraint `lo <= c x + d u <= hi` on the joint system (e.g. a distance).
#[derive(Debug, Clone)]
pub struct Coupling {
    /// Output name, as reports print it.
    pub name: String,
    /// Row over the joint state (n).
    pub c: DVector<f64>,
    /// Row over the joint input (m).
    pub d: DVector<f64>,
    /// Lower bound, negative (the origin is strictly inside).
    pub lo: f64,
    /// Upper bound, positive.
    pub hi: f64,
    /// Value of the physical quantity at the origin (a distance's rest value), for display.
    pub offset: f64,
}

/// The joint system of N_S sensors and N_A actuators.
#[derive(Debug, Clone)]
pub struct MultiSystem {
    /// Name as given on the command line (`segway-pair`, `segway-line:4`).
    pub name: String,
    /// The joint model x+ = A x + B u + w, y = C x + D u, H y <= h.
    pub model: LinearModel,
    /// State block of each sensor (sensor j measures `x[sensors[j]]`).
    pub sensors: Vec<Range<usize>>,
    /// Input block of each actuator (actuator i applies `u[actuators[i]]`).
    pub actuators: Vec<Range<usize>>,
    /// Per constrained output, the value of the physical quantity at y = 0 (plots add it).
    pub output_offset: Vec<f64>,
    /// Per actuator, the states it can move (structural reachability through A and B).
    pub reach: Vec<Vec<bool>>,
}

impl MultiSystem {
    /// Joins independent blocks (one sensor and one actuator each) and adds coupled constraints.
    pub fn from_blocks(
        name: &str,
        blocks: &[LinearModel],
        agent_names: &[String],
        couplings: &[Coupling],
    ) -> Result<Self, MultiError> {
        if blocks.is_empty() {
            return Err(MultiError::Invalid(format!("{name}: no agent")));
        }
        let period = blocks[0].period;
        let n: usize = blocks.iter().map(|b| b.n()).sum();
        let m: usize = blocks.iter().map(|b| b.m()).sum();
        let p: usize = blocks.iter().map(|b| b.p()).sum::<usize>() + couplings.len();
        let q: usize = blocks.iter().map(|b| b.q()).sum::<usize>() + 2 * couplings.len();
        let dw: usize = blocks.iter().map(|b| b.bw.ncols()).sum();
        let r: usize = blocks.iter().map(|b| b.c_out.nrows()).sum();
        let mut a = DMatrix::zeros(n, n);
        let mut b = DMatrix::zeros(n, m);
        let mut c = DMatrix::zeros(p, n);
        let mut d = DMatrix::zeros(p, m);
        let mut h = DMatrix::zeros(q, p);
        let mut h_rhs = DVector::zeros(q);
        let mut bw = DMatrix::zeros(n, dw);
        let mut c_out = DMatrix::zeros(r, n);
        let (mut sensors, mut actuators) = (Vec::new(), Vec::new());
        let (mut output_names, mut state_names) = (Vec::new(), Vec::new());
        let (mut i0, mut j0, mut p0, mut q0, mut w0, mut r0) = (0, 0, 0, 0, 0, 0);
        for (k, blk) in blocks.iter().enumerate() {
            if (blk.period - period).abs() > 1e-12 {
                return Err(MultiError::Invalid(format!(
                    "{name}: agent {k} has period {} s, agent 0 {period} s",
                    blk.period
                )));
            }
            let (bn, bm, bp, bq) = (blk.n(), blk.m(), blk.p(), blk.q());
            a.view_mut((i0, i0), (bn, bn)).copy_from(&blk.a);
            b.view_mut((i0, j0), (bn, bm)).copy_from(&blk.b);
            c.view_mut((p0, i0), (bp, bn)).copy_from(&blk.c);
            d.view_mut((p0, j0), (bp, bm)).copy_from(&blk.d);
            h.view_mut((q0, p0), (bq, bp)).copy_from(&blk.h);
            h_rhs.rows_mut(q0, bq).copy_from(&blk.h_rhs);
            let bd = blk.bw.ncols();
            bw.view_mut((i0, w0), (bn, bd)).copy_from(&blk.bw);
            let br = blk.c_out.nrows();
            c_out.view_mut((r0, i0), (br, bn)).copy_from(&blk.c_out);
            let agent = agent_names
                .get(k)
                .cloned()
                .unwrap_or_else(|| format!("agent {k}"));
            output_names.extend(blk.output_names.iter().map(|o| format!("{agent} {o}")));
            state_names.extend(blk.state_names.iter().map(|s| format!("{agent} {s}")));
            sensors.push(i0..i0 + bn);
            actuators.push(j0..j0 + bm);
            (i0, j0, p0, q0, w0, r0) = (i0 + bn, j0 + bm, p0 + bp, q0 + bq, w0 + bd, r0 + br);
        }
        let mut output_offset = vec![0.0; p0];
        for cp in couplings {
            if cp.c.len() != n || cp.d.len() != m {
                return Err(MultiError::Invalid(format!(
                    "{name}: coupling `{}` has {} state and {} input entries, expected {n} and {m}",
                    cp.name,
                    cp.c.len(),
                    cp.d.len()
                )));
            }
            if !(cp.lo < 0.0 && cp.hi > 0.0) {
                return Err(MultiError::Invalid(format!(
                    "{name}: coupling `{}`: [{}, {}] must contain 0 strictly",
                    cp.name, cp.lo, cp.hi
                )));
            }
            c.set_row(p0, &cp.c.transpose());
            d.set_row(p0, &cp.d.transpose());
            h[(q0, p0)] = 1.0;
            h_rhs[q0] = cp.hi;
            h[(q0 + 1, p0)] = -1.0;
            h_rhs[q0 + 1] = -cp.lo;
            output_names.push(cp.name.clone());
            output_offset.push(cp.offset);
            p0 += 1;
            q0 += 2;
        }
        let model = LinearModel {
            name: name.to_string(),
            a,
            b,
            c,
            d,
            h,
            h_rhs,
            bw,
            period,
            c_out,
            output_names,
            state_names,
        };
        model.validate().map_err(MultiError::Plant)?;
        let reach = reachability(&model, &actuators);
        Ok(Self {
            name: name.to_string(),
            model,
            sensors,
            actuators,
            output_offset,
            reach,
        })
    }

    /// Number of actuators N_A.
    pub fn n_actuators(&self) -> usize {
        self.actuators.len()
    }

    /// Number of sensors N_S.
    pub fn n_sensors(&self) -> usize {
        self.sensors.len()
    }

    /// Whether actuator i moves only the states of sensor i and A has no entry across blocks
    /// (the structure the disturbance generalization and the colouring rely on).
    pub fn decoupled(&self) -> bool {
        let a = &self.model.a;
        let block_of = |s: usize| self.sensors.iter().position(|r| r.contains(&s));
        for i in 0..a.nrows() {
            for j in 0..a.ncols() {
                if a[(i, j)] != 0.0 && block_of(i) != block_of(j) {
                    return false;
                }
            }
        }
        self.n_actuators() == self.n_sensors()
            && self.reach.iter().enumerate().all(|(i, r)| {
                r.iter()
                    .enumerate()
                    .all(|(s, moved)| !moved || self.sensors[i].contains(&s))
            })
    }

    /// The joint input whose equilibrium puts every tracked output at `r` (one value per
    /// tracked output, or one value for all).
    pub fn reference_to_input(&self, r: &[f64]) -> Result<DVector<f64>, MultiError> {
        let k = self.model.c_out.nrows();
        let full: Vec<f64> = match r.len() {
            1 => vec![r[0]; k],
            len if len == k => r.to_vec(),
            len => {
                return Err(MultiError::Invalid(format!(
                    "{}: the reference has {len} values, expected 1 or {k}",
                    self.name
                )));
            }
        };
        self.model
            .reference_to_input(&DVector::from_vec(full))
            .ok_or_else(|| MultiError::Invalid(format!("{}: I - A is singular", self.name)))
    }
}

/// `reach[i][s]`: some input of actuator i reaches state s through B and powers of A.
fn reachability(model: &LinearModel, actuators: &[Range<usize>]) -> Vec<Vec<bool>> {
    let n = model.n();
    actuators
        .iter()
        .map(|cols| {
            let mut seen: Vec<bool> = (0..n)
                .map(|s| cols.clone().any(|j| model.b[(s, j)] != 0.0))
                .collect();
            let mut frontier: Vec<usize> = (0..n).filter(|s| seen[*s]).collect();
            while let Some(s) = frontier.pop() {
                for (t, seen_t) in seen.iter_mut().enumerate() {
                    if !*seen_t && model.a[(t, s)] != 0.0 {
                        *seen_t = true;
                        frontier.push(t);
                    }
                }
            }
            seen
        })
        .collect()
}

/// Rest distance between neighbouring Segways (m): the middle of [0.40, 0.60].
pub const REST_DISTANCE: f64 = 0.5;
/// Half-width of the distance band (m).
pub const DISTANCE_HALF_BAND: f64 = 0.1;

/// `segway-line:N`: N pre-stabilized A.2 Segways (10 ms) in a line, a rope between neighbours,
/// tilts in [-0.1, 0.1] rad, voltages in [-11, 11] V, each distance in [0.40, 0.60] m.
/// `segway-pair` is N = 2. Agent k rests at -0.5 k m; the distance k-(k+1) is
/// 0.5 + R (θ_k - θ_{k+1}).
pub fn segway_line(n_agents: usize, period: Option<f64>) -> Result<MultiSystem, MultiError> {
    if n_agents < 2 {
        return Err(MultiError::Invalid(format!(
            "segway-line:{n_agents}: needs N >= 2 agents"
        )));
    }
    let one =
        plant::builtin::model("segway", Loop::PreStabilized, period).map_err(MultiError::Plant)?;
    let blocks = vec![one.clone(); n_agents];
    let names: Vec<String> = (1..=n_agents).map(|k| format!("agent {k}")).collect();
    let n = one.n() * n_agents;
    let radius = one.c_out[(0, 0)];
    let couplings = (0..n_agents - 1)
        .map(|k| {
            let mut c = DVector::zeros(n);
            c[4 * k] = radius;
            c[4 * (k + 1)] = -radius;
            Coupling {
                name: format!("distance {}-{} - 0.5 [m]", k + 1, k + 2),
                c,
                d: DVector::zeros(n_agents),
                lo: -DISTANCE_HALF_BAND,
                hi: DISTANCE_HALF_BAND,
                offset: REST_DISTANCE,
            }
        })
        .collect::<Vec<_>>();
    let name = if n_agents == 2 {
        "segway-pair".to_string()
    } else {
        format!("segway-line:{n_agents}")
    };
    MultiSystem::from_blocks(&name, &blocks, &names, &couplings)
}

/// Whether `name` names a multi-agent builtin (`segway-pair`, `segway-line:N`).
pub fn is_multi_agent(name: &str) -> bool {
    name == "segway-pair" || name.starts_with("segway-line")
}

/// Names of the multi-agent builtins.
pub const NAMES: &[&str] = &["segway-pair", "segway-line:N"];

/// The multi-agent builtin `name` at `period` (default 10 ms).
pub fn builtin(name: &str, period: Option<f64>) -> Result<MultiSystem, MultiError> {
    if name == "segway-pair" {
        return segway_line(2, period);
    }
    if let Some(rest) = name.strip_prefix("segway-line:") {
        let n: usize = rest
            .trim()
            .parse()
            .map_err(|_| MultiError::Invalid(format!("`{name}`: N must be an integer >= 2")))?;
        let mut sys = segway_line(n, period)?;
        sys.name = name.to_string();
        sys.model.name = name.to_string();
        return Ok(sys);
    }
    Err(MultiError::Invalid(format!(
        "unknown multi-agent plant `{name}`: expected one of {}",
        NAMES.join(", ")
    )))
}
