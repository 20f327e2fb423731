//! The remote controller of thesis 5.3-5.5 (scheduler, state estimator, RG for the selected
//! actuators), sans-IO: each step it is handed what arrived and returns what to send.
//!
//! # The estimator as hypotheses (5.17-5.28)
//!
//! An actuator is selected only when its applied input is known (β_i = 1), and nothing more is
//! sent to it until it acknowledges, so between a transmission at step s and the next
//! acknowledgment its input is one of two constants: the new v_i (û_i^+) or the previous
//! u_i(s-1) (û_i^-). We keep
//!
//! * x_c, u_c: the estimate of x(t) and u(t) with every pending actuator at û^- (the thesis'
//!   estimate up to the last known input, rolled forward with the known inputs),
//! * per pending actuator, δx_i = Σ_{k=s}^{t-1} A^{t-1-k} B_i (û_i^+ - û_i^-), the forced
//!   response of the difference (ẑ_i^+ - ẑ_i^- of 5.23-5.24, kept recursively).
//!
//! Then x̂(t, Λ) = x_c + Σ_i λ_i δx_i and û(t, Λ) = u_c + Σ_i λ_i 1_i (û_i^+ - û_i^-), which is
//! (5.27)-(5.28). An acknowledgment fixes λ_i and folds δx_i into x_c. Memory and time per
//! step are O(N_A n) for the hypotheses, not O(2^N_A): because x̂ and û are affine in Λ and every
//! row of Õ∞ is linear, the worst case of a row over the 2^N_A combinations is the sum of one
//! maximum per pending actuator (`worst_rows`). That holds for coupled dynamics as well; what
//! needs decoupled dynamics is using a sensor's measurement while some actuator that moves
//! its states is pending: then the measurement is set aside (its block's information ages),
//! which the disturbance generalization accounts for.
//!
//! # Disturbances (ch. 3 generalized, decoupled dynamics)
//!
//! With W on, a measurement resets its own block of x_c; the prediction error of block j is a
//! sum of (t - 1 - k_j) + 1 disturbances, k_j its last usable measurement. F_k grows with the
//! number of terms (0 ∈ W), so the set Õ∞(i) for i = max_j (t - 1 - k_j) bounds every block at
//! once. The controller uses it; a missing measurement only tightens the set.
//!
//! # Safety does not rest on feasibility
//!
//! A command is sent only when it is admissible for every Λ; otherwise nothing is sent and the
//! actuators keep inputs already proved admissible forever. A solver failure therefore costs
//! progress, never safety.

use std::sync::Arc;

use nalgebra::DVector;

use crate::design::MultiDesign;
use crate::scheduler::{SchedContext, Scheduler};

/// Slack kept from each row when choosing v (absorbs rounding in the row evaluation).
pub const ROW_MARGIN: f64 = 1e-9;

/// What reached the controller for step t - 1 (`None` = lost).
#[derive(Debug, Clone, Copy)]
pub struct Feedback<'a> {
    /// ν_i(t-1) u_i(t-1) per actuator: the acknowledged applied input.
    pub acks: &'a [Option<&'a [f64]>],
    /// γ_j(t-1) x_j(t-1) per sensor: the measured block.
    pub measurements: &'a [Option<&'a [f64]>],
}

#[derive(Debug, Clone)]
struct Pending {
    /// û_i^+ - û_i^-.
    du: DVector<f64>,
    /// δx_i at the current step.
    dx: DVector<f64>,
}

/// Counters about the controller's decisions.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct MultiDiagnostics {
    /// Actuator updates computed.
    pub computed: u64,
    /// Selections with no admissible v (nothing sent).
    pub infeasible: u64,
    /// Steps on which no actuator was eligible.
    pub idle: u64,
    /// Measurements set aside because an actuator moving their block was pending.
    pub deferred_measurements: u64,
    /// Acknowledgments that matched neither hypothesis (resolved to the nearer one).
    pub odd_acks: u64,
}

/// The multi-agent Reference Governor g(I^C(t)) of 5.5.
pub struct MultiRg {
    design: Arc<MultiDesign>,
    scheduler: Box<dyn Scheduler>,
    x_c: DVector<f64>,
    u_c: DVector<f64>,
    pending: Vec<Option<Pending>>,
    last_measured: Vec<u64>,
    joint: bool,
    diag: MultiDiagnostics,
}

impl Clone for MultiRg {
    fn clone(&self) -> Self {
        Self {
            design: self.design.clone(),
            scheduler: self.scheduler.boxed_clone(),
            x_c: self.x_c.clone(),
            u_c: self.u_c.clone(),
            pending: self.pending.clone(),
            last_measured: self.last_measured.clone(),
            joint: self.joint,
            diag: self.diag.clone(),
        }
    }
}

/// The output of one step: per actuator, the input sent (if any).
pub type Commands = Vec<Option<DVector<f64>>>;

impl MultiRg {
    /// Starts from the known (x(0), u(0)), which must lie in Õ∞ (Prop. 5.1).
    pub fn new(
        design: Arc<MultiDesign>,
        scheduler: Box<dyn Scheduler>,
        x0: DVector<f64>,
        u0: DVector<f64>,
    ) -> Self {
        let na = design.system.n_actuators();
        let ns = design.system.n_sensors();
        Self {
            design,
            scheduler,
            x_c: x0,
            u_c: u0,
            pending: vec![None; na],
            last_measured: vec![0; ns],
            joint: false,
            diag: MultiDiagnostics::default(),
        }
    }

    /// Solves one QP for all the selected actuators together instead of one after the other
    /// (the centralized standard RG of the slow-communication baseline).
    pub fn with_joint_update(mut self) -> Self {
        self.joint = true;
        self
    }

    /// The design.
    pub fn design(&self) -> &Arc<MultiDesign> {
        &self.design
    }

    /// Counters so far.
    pub fn diagnostics(&self) -> &MultiDiagnostics {
        &self.diag
    }

    /// β_i: whether actuator i's applied input is known.
    pub fn eligible(&self) -> Vec<bool> {
        self.pending.iter().map(Option::is_none).collect()
    }

    /// Every (x̂(t, Λ), û(t, Λ)) the controller holds possible now; 2^(pending) pairs (tests).
    pub fn hypotheses(&self) -> Vec<(DVector<f64>, DVector<f64>)> {
        let sys = &self.design.system;
        let pend: Vec<usize> = (0..self.pending.len())
            .filter(|i| self.pending[*i].is_some())
            .collect();
        (0..1usize << pend.len())
            .map(|mask| {
                let (mut x, mut u) = (self.x_c.clone(), self.u_c.clone());
                for (bit, &i) in pend.iter().enumerate() {
                    if let (1, Some(p)) = (mask >> bit & 1, &self.pending[i]) {
                        x += &p.dx;
                        let mut seg = u.rows_mut(sys.actuators[i].start, sys.actuators[i].len());
                        seg += &p.du;
                    }
                }
                (x, u)
            })
            .collect()
    }

    /// Replaces agent i's block with a state and input known exactly (a restarted actuator's
    /// first downlink, rolled forward to step `t` - 1 under the input it holds), dropping its
    /// hypothesis: nothing sent before reaches the new session. Call before [`MultiRg::step`]
    /// of step `t`. Returns whether every remaining hypothesis lies in Õ∞: when not, nothing
    /// this controller sends is proved safe, and every command it computes is refused anyway
    /// (the rows that fail leave no admissible v).
    pub fn reset_agent(&mut self, i: usize, t: u64, x: &[f64], u: &[f64]) -> bool {
        let sys = &self.design.system;
        let (rows, cols) = (sys.sensors[i].clone(), sys.actuators[i].clone());
        if x.len() != rows.len() || u.len() != cols.len() {
            return false;
        }
        self.x_c.rows_mut(rows.start, rows.len()).copy_from_slice(x);
        self.u_c.rows_mut(cols.start, cols.len()).copy_from_slice(u);
        self.pending[i] = None;
        if let Some(k) = self.last_measured.get_mut(i) {
            *k = (*k).max(t.saturating_sub(1));
        }
        self.admissible_for_every_hypothesis(self.information_age(t))
    }

    /// Whether every (x̂(Λ), û(Λ)) held now lies in the set for `age` (the worst case over Λ,
    /// one maximum per pending actuator).
    pub fn admissible_for_every_hypothesis(&self, age: usize) -> bool {
        let worst = self.worst_rows(age, &[]);
        worst
            .iter()
            .zip(self.design.set(age).poly.b.iter())
            .all(|(w, b)| *w <= *b + 1e-9)
    }

    /// The age of the oldest sensor information for a prediction of step `t`.
    pub fn information_age(&self, t: u64) -> usize {
        self.last_measured
            .iter()
            .map(|k| t.saturating_sub(1).saturating_sub(*k) as usize)
            .max()
            .unwrap_or(0)
    }

    /// Computes the commands of step `t` (t >= 1) from what arrived for step t - 1 and the
    /// joint reference `r` in input units.
    pub fn step(&mut self, t: u64, fb: &Feedback<'_>, r: &DVector<f64>) -> Commands {
        let sys = &self.design.system;
        let (na, ns) = (sys.n_actuators(), sys.n_sensors());
        // 1. Acknowledgments of u(t-1) fix the hypotheses sent up to t-1.
        for i in 0..na {
            let Some(Some(ack)) = fb.acks.get(i) else {
                continue;
            };
            let cols = sys.actuators[i].clone();
            if ack.len() != cols.len() || ack.iter().any(|v| !v.is_finite()) {
                self.diag.odd_acks += 1;
                continue;
            }
            let ack = DVector::from_column_slice(ack);
            let old = self.u_c.rows(cols.start, cols.len()).into_owned();
            if let Some(p) = self.pending[i].take() {
                let new = &old + &p.du;
                let (d_new, d_old) = ((&ack - &new).norm(), (&ack - &old).norm());
                if d_new.min(d_old) > 1e-9 * (1.0 + ack.norm()) {
                    self.diag.odd_acks += 1;
                }
                if d_new <= d_old {
                    self.x_c += &p.dx;
                    self.u_c.rows_mut(cols.start, cols.len()).copy_from(&new);
                }
            } else if (&ack - &old).norm() > 1e-9 * (1.0 + ack.norm()) {
                self.diag.odd_acks += 1;
            }
        }
        // 2. Measurements of x(t-1), for blocks no pending actuator moves.
        for j in 0..ns {
            let Some(Some(meas)) = fb.measurements.get(j) else {
                continue;
            };
            let rows = sys.sensors[j].clone();
            if meas.len() != rows.len() || meas.iter().any(|v| !v.is_finite()) {
                continue;
            }
            let blocked =
                (0..na).any(|i| self.pending[i].is_some() && rows.clone().any(|s| sys.reach[i][s]));
            if blocked {
                self.diag.deferred_measurements += 1;
                continue;
            }
            self.x_c
                .rows_mut(rows.start, rows.len())
                .copy_from_slice(meas);
            self.last_measured[j] = self.last_measured[j].max(t.saturating_sub(1));
        }
        // 3. Roll the hypotheses forward to step t.
        let model = &sys.model;
        self.x_c = &model.a * &self.x_c + &model.b * &self.u_c;
        for (i, p) in self.pending.iter_mut().enumerate() {
            if let Some(p) = p {
                let bi = model
                    .b
                    .columns(sys.actuators[i].start, sys.actuators[i].len());
                p.dx = &model.a * &p.dx + bi * &p.du;
            }
        }
        // 4. Scheduler (5.14-5.16).
        let eligible = self.eligible();
        let dist: Vec<f64> = (0..na)
            .map(|i| {
                let c = sys.actuators[i].clone();
                (r.rows(c.start, c.len()) - self.u_c.rows(c.start, c.len())).norm()
            })
            .collect();
        let selected = self.scheduler.select(&SchedContext {
            t,
            eligible: &eligible,
            distance_to_reference: &dist,
        });
        let mut out: Commands = vec![None; na];
        if selected.is_empty() {
            self.diag.idle += 1;
            return out;
        }
        let age = self.information_age(t);
        if self.joint {
            self.joint_update(&selected, age, r, &mut out);
        } else {
            for &i in &selected {
                self.update_one(i, age, r, &mut out);
            }
        }
        out
    }

    /// Per row: max over Λ of G_x x̂(t, Λ) + G_u û(Λ), minus the columns of `skip` (whose
    /// input is being chosen) at their current value.
    fn worst_rows(&self, age: usize, skip: &[usize]) -> DVector<f64> {
        let sys = &self.design.system;
        let set = self.design.set(age);
        let mut u = self.u_c.clone();
        for &i in skip {
            u.rows_mut(sys.actuators[i].start, sys.actuators[i].len())
                .fill(0.0);
        }
        let mut w = &set.g_x * &self.x_c + &set.g_u * &u;
        for (i, p) in self.pending.iter().enumerate() {
            if let Some(p) = p {
                let gu = set
                    .g_u
                    .columns(sys.actuators[i].start, sys.actuators[i].len());
                // δx_i lives on reach(i): with decoupled dynamics one block, N times cheaper.
                let span = &self.design.support[i];
                let gx = set.g_x.columns(span.start, span.len());
                let extra = gx * p.dx.rows(span.start, span.len()) + gu * &p.du;
                w += extra.map(|v| v.max(0.0));
            }
        }
        w
    }

    fn update_one(&mut self, i: usize, age: usize, r: &DVector<f64>, out: &mut Commands) {
        let design = self.design.clone();
        let cols = design.system.actuators[i].clone();
        let set = design.set(age);
        let worst = self.worst_rows(age, &[i]);
        let g = set.g_u.columns(cols.start, cols.len()).into_owned();
        let rhs = set.poly.b.map(|b| b - ROW_MARGIN) - worst;
        let target = r.rows(cols.start, cols.len()).into_owned();
        let v = if cols.len() == 1 {
            interval_choice(&g, &rhs, target[0]).map(|v| DVector::from_element(1, v))
        } else {
            match governor::lp::project(&target, &g, &rhs) {
                governor::lp::QpOutcome::Optimal(v) => Some(v),
                _ => None,
            }
        };
        self.commit(i, v, out);
    }

    fn joint_update(&mut self, sel: &[usize], age: usize, r: &DVector<f64>, out: &mut Commands) {
        let design = self.design.clone();
        let sys = &design.system;
        let set = design.set(age);
        let worst = self.worst_rows(age, sel);
        let cols: Vec<usize> = sel.iter().flat_map(|i| sys.actuators[*i].clone()).collect();
        let g = set.g_u.select_columns(&cols);
        let rhs = set.poly.b.map(|b| b - ROW_MARGIN) - worst;
        let target = DVector::from_iterator(cols.len(), cols.iter().map(|c| r[*c]));
        let sol = match governor::lp::project(&target, &g, &rhs) {
            governor::lp::QpOutcome::Optimal(v) => {
                // The QP's own tolerance: accept only a point that satisfies the rows.
                let ok = (&g * &v - &rhs).iter().all(|e| *e <= 1e-9);
                ok.then_some(v)
            }
            _ => None,
        };
        let mut k = 0;
        for &i in sel {
            let len = sys.actuators[i].len();
            let v = sol.as_ref().map(|s| s.rows(k, len).into_owned());
            k += len;
            self.commit(i, v, out);
        }
    }

    fn commit(&mut self, i: usize, v: Option<DVector<f64>>, out: &mut Commands) {
        let cols = self.design.system.actuators[i].clone();
        let n = self.x_c.len();
        match v {
            Some(v) => {
                self.diag.computed += 1;
                let du = &v - self.u_c.rows(cols.start, cols.len());
                self.pending[i] = Some(Pending {
                    du,
                    dx: DVector::zeros(n),
                });
                out[i] = Some(v);
            }
            None => self.diag.infeasible += 1,
        }
    }
}

/// The v closest to `target` with g v <= rhs for a single input column; `None` when empty.
fn interval_choice(g: &nalgebra::DMatrix<f64>, rhs: &DVector<f64>, target: f64) -> Option<f64> {
    let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
    for (k, b) in rhs.iter().enumerate() {
        let a = g[(k, 0)];
        if a > 1e-14 {
            hi = hi.min(b / a);
        } else if a < -1e-14 {
            lo = lo.max(b / a);
        }
        // A row v does not enter cannot be changed by v; it held for the previous input by the
        // induction of Prop. 5.1 and holds for every v.
    }
    (lo <= hi).then(|| target.clamp(lo, hi))
}
