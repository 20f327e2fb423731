//! The remote MPC for Tracking controller of thesis sec. 4.3.

use std::collections::VecDeque;
use std::sync::Arc;

use nalgebra::DVector;
use wire::{Command, Downlink};

use super::qp::{QpStatus, TrackingQp};
use super::{MpcDesign, Variant};
use crate::{Controller, Diagnostics, GovernorError};

/// Sequences kept to recognise the one the actuator reports (s_t); older ones are dropped.
const HISTORY_CAP: usize = 4096;

/// An input sequence U_k as the actuator would play it: N inputs from `start`, then the
/// auxiliary law u = wrap + K x (eq. 4.22).
#[derive(Debug, Clone)]
struct Plan {
    start: u64,
    inputs: Vec<DVector<f64>>,
    wrap: DVector<f64>,
}

impl Plan {
    fn input(&self, t: u64, x: &DVector<f64>, design: &MpcDesign) -> DVector<f64> {
        let age = t.saturating_sub(self.start);
        match usize::try_from(age).ok().and_then(|a| self.inputs.get(a)) {
            Some(u) => u.clone(),
            None => &self.wrap + &design.k * x,
        }
    }
}

/// Solve counters and timings of an [`MpcTracking`] or [`super::NetworkedMpc`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MpcStats {
    /// Solves attempted.
    pub solves: u64,
    /// Solutions computed in time but sent as no packet because they missed the deadline.
    pub deadline_misses: u64,
    /// Wall time of every solve, in seconds (timed around the whole solve, fallback included).
    pub solve_times: Vec<f64>,
    /// Steps where the soft problem had to be used: always for the Networked MPC when the hard
    /// one is infeasible; for the MPC for Tracking only when the plant left the model's
    /// feasible region (never on the linear model: recursive feasibility).
    pub softened: u64,
    /// Solves the dense active-set solver handed to Clarabel (MPC for Tracking with Õ∞ only).
    pub fallbacks: u64,
}

/// MPC for Tracking over lossy links (thesis sec. 4.3): estimator 4.16-4.18, problem 4.15 from
/// x̂_{t|t-1}, and the sequence U_t = (u(0), ..., u(N-1), ū - K x̄) with time stamp q_t (4.19).
///
/// The estimate assumes that every sequence it computed was applied; the actuator discards a
/// sequence whenever that assumption may be false (Θ_t = 0), which is what makes the estimate
/// exact whenever it matters (Lemma 4.1). A solve that misses the deadline is treated as a lost
/// packet: the estimate still assumes it applied, exactly as for a packet lost on the uplink.
pub struct MpcTracking {
    design: Arc<MpcDesign>,
    qp: TrackingQp,
    /// The recovery problem (soft stage constraints): its data are built with the controller,
    /// its solver on the first infeasible step.
    soft_qp: Option<TrackingQp>,
    /// Step of the latest `compute` (0 = the initial condition).
    last_step: u64,
    /// x̂_{t|t-1} for t = `last_step`.
    x_hat: DVector<f64>,
    /// û_{t|t}: what the estimate assumes was applied at `last_step`.
    u_hat: DVector<f64>,
    /// q_t: step of the newest downlink packet used.
    q_stamp: u64,
    /// The sequence the estimate assumes is in use (for steps without a new solution).
    plan: Plan,
    /// Sequences computed, by start step, to follow the actuator's s_t.
    history: VecDeque<Plan>,
    theta_cache: crate::mpc::ThetaCache,
    diag: Diagnostics,
    stats: MpcStats,
}

impl std::fmt::Debug for MpcTracking {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MpcTracking")
            .field("last_step", &self.last_step)
            .field("x_hat", &self.x_hat)
            .field("q_stamp", &self.q_stamp)
            .finish_non_exhaustive()
    }
}

impl Clone for MpcTracking {
    fn clone(&self) -> Self {
        Self {
            design: self.design.clone(),
            qp: self.qp.clone(),
            soft_qp: self.soft_qp.clone(),
            last_step: self.last_step,
            x_hat: self.x_hat.clone(),
            u_hat: self.u_hat.clone(),
            q_stamp: self.q_stamp,
            plan: self.plan.clone(),
            history: self.history.clone(),
            theta_cache: self.theta_cache.clone(),
            diag: self.diag.clone(),
            stats: self.stats.clone(),
        }
    }
}

fn finite_vec(v: &[f64], len: usize) -> bool {
    v.len() == len && v.iter().all(|x| x.is_finite())
}

impl MpcTracking {
    /// A controller started from the known initial condition (x_0, u_0) of `initial`.
    ///
    /// Errors when the initial condition has the wrong size or when problem 4.15 is infeasible
    /// from the first prediction x̂_{1|0} = A x_0 + B u_0: Proposition 4.1 needs a feasible
    /// start, and without one no guarantee holds.
    pub fn new(design: Arc<MpcDesign>, initial: &Downlink) -> Result<Self, GovernorError> {
        let (n, m) = (design.n(), design.m());
        if !finite_vec(&initial.x, n) || !finite_vec(&initial.u, m) {
            return Err(GovernorError::Dimension {
                what: "MPC initial condition (x0, u0)".into(),
                expected: format!("{n} and {m} finite numbers"),
                found: format!("{:?}, {:?}", initial.x, initial.u),
            });
        }
        let mut qp = design.qp(Variant::Tracking)?;
        let x0 = DVector::from_column_slice(&initial.x);
        let u0 = DVector::from_column_slice(&initial.u);
        let x1 = &design.model.a * &x0 + &design.model.b * &u0;
        let theta0 = DVector::zeros(design.n_theta());
        let xr0 = DVector::zeros(n);
        let sol = qp.solve(&x1, &theta0, &xr0, &design)?;
        if sol.status != QpStatus::Optimal {
            let excess = design.model.excess(&design.model.output(&x0, &u0));
            return Err(GovernorError::InfeasibleInitialState {
                reason: format!(
                    "problem 4.15 is {:?} from x̂(1|0) = A x0 + B u0 = {:?} (x0 = {:?}, u0 = {:?}; largest constraint excess at step 0: {:.3e}); no input sequence keeps the plant admissible with the {:?} terminal condition and N = {}",
                    sol.status,
                    x1.as_slice(),
                    initial.x,
                    initial.u,
                    excess.max(),
                    design.terminal,
                    design.horizon
                ),
            });
        }
        // The recovery problem's data, built now (once per design) rather than on the control
        // path at the first infeasible step; its solver is set up only when first needed.
        design.template(Variant::TrackingSoft)?;
        let plan = Plan {
            start: initial.step,
            inputs: Vec::new(),
            wrap: &u0 - &design.k * &x0,
        };
        Ok(Self {
            qp,
            soft_qp: None,
            last_step: initial.step,
            x_hat: x0,
            u_hat: u0,
            q_stamp: initial.step,
            history: VecDeque::from([plan.clone()]),
            plan,
            theta_cache: crate::mpc::ThetaCache::default(),
            diag: Diagnostics::default(),
            stats: MpcStats::default(),
            design,
        })
    }

    /// The design.
    pub fn design(&self) -> &Arc<MpcDesign> {
        &self.design
    }
    /// x̂_{t|t-1} used at the latest step t (Lemma 4.1 compares it with x_t).
    pub fn estimate(&self) -> &DVector<f64> {
        &self.x_hat
    }
    /// The time stamp q_t of the latest step.
    pub fn q_stamp(&self) -> u64 {
        self.q_stamp
    }
    /// Solve counters and timings.
    pub fn stats(&self) -> &MpcStats {
        &self.stats
    }

    fn theta_for(&mut self, r: &[f64]) -> Option<(DVector<f64>, DVector<f64>)> {
        self.theta_cache.get(&self.design, r)
    }

    /// Advances x̂ to step `t` (eq. 4.16-4.18) from the downlink of t-1 if it is usable.
    fn estimate_to(&mut self, t: u64, downlink: Option<&Downlink>) {
        let design = self.design.clone();
        let (n, m) = (design.n(), design.m());
        let (a, b) = (&design.model.a, &design.model.b);
        let fresh = downlink.filter(|d| {
            let ok = d.step + 1 == t
                && d.step >= self.q_stamp
                && finite_vec(&d.x, n)
                && finite_vec(&d.u, m);
            if !ok {
                self.diag.ignored_downlinks += 1;
            }
            ok
        });
        if let Some(d) = fresh {
            let x = DVector::from_column_slice(&d.x);
            let u = DVector::from_column_slice(&d.u);
            self.x_hat = a * x + b * u;
            self.q_stamp = d.step;
            // s_{t-1} names the sequence the actuator plays at t unless U_t is accepted.
            if let Some(s) = d.s.first().filter(|s| s.is_finite() && **s >= 0.0) {
                let s = *s as u64;
                while self.history.front().is_some_and(|p| p.start < s) {
                    self.history.pop_front();
                }
                if let Some(p) = self.history.front().filter(|p| p.start == s) {
                    self.plan = p.clone();
                }
            }
        } else {
            // γ = 0: the input assumed applied is the one the estimate chose (4.16).
            self.x_hat = a * &self.x_hat + b * &self.u_hat;
            for k in self.last_step + 1..t {
                // Steps that were never computed sent nothing: the plan played on.
                let u = self.plan.input(k, &self.x_hat, &design);
                self.x_hat = a * &self.x_hat + b * u;
            }
        }
        self.last_step = t;
    }

    /// Problem 4.15 with soft stage constraints from x̂, for a step where the hard problem is
    /// infeasible. On the linear model that never happens (recursive feasibility, Prop. 4.1); on
    /// a plant the model only approximates (the nonlinear Segway) the state can leave the
    /// tightened constraint set, and sending nothing then lets the last open-loop plan run out
    /// and drift (seen: tilt past its limit, or the auxiliary law far from its invariant set
    /// asking for 15 V on an 11 V motor). The soft plan steers back with the smallest
    /// excess (exact L1 penalty) and still ends in the hard terminal set. Its time counts with
    /// the failed solve's against the deadline.
    fn recover(
        &mut self,
        theta_r: &DVector<f64>,
        x_ref: &DVector<f64>,
        spent: std::time::Duration,
    ) -> Option<super::QpSolution> {
        let design = self.design.clone();
        if self.soft_qp.is_none() {
            self.soft_qp = design.qp(Variant::TrackingSoft).ok();
        }
        let mut sol = self
            .soft_qp
            .as_mut()?
            .solve(&self.x_hat, theta_r, x_ref, &design)
            .ok()?;
        let finite = sol.z.iter().all(|v| v.is_finite());
        if sol.status != QpStatus::Optimal || !finite {
            return None;
        }
        self.stats.softened += 1;
        self.stats.solve_times.push(sol.time.as_secs_f64());
        sol.time += spent;
        Some(sol)
    }

    fn fallback(&mut self, t: u64) -> Command {
        self.u_hat = self.plan.input(t, &self.x_hat, &self.design);
        Command::Empty
    }
}

impl Controller for MpcTracking {
    fn name(&self) -> &'static str {
        "mpc-tracking"
    }

    fn compute(&mut self, t: u64, downlink: Option<&Downlink>, r: &[f64]) -> Command {
        if t <= self.last_step {
            // A repeated or out-of-order step: the estimate is already past it.
            self.diag.ignored_downlinks += u64::from(downlink.is_some());
            return Command::Empty;
        }
        self.diag.computed += 1;
        self.estimate_to(t, downlink);
        let Some((theta_r, x_ref)) = self.theta_for(r) else {
            self.diag.solver_failures += 1;
            return self.fallback(t);
        };
        let design = self.design.clone();
        self.stats.solves += 1;
        let sol = match self.qp.solve(&self.x_hat, &theta_r, &x_ref, &design) {
            Ok(s) => s,
            Err(_) => {
                self.diag.solver_failures += 1;
                return self.fallback(t);
            }
        };
        self.stats.solve_times.push(sol.time.as_secs_f64());
        self.stats.fallbacks = self.qp.dense_stats().fallbacks;
        let finite = sol.z.iter().all(|v| v.is_finite());
        let sol = match sol.status {
            QpStatus::Optimal if finite => sol,
            QpStatus::Infeasible => {
                self.diag.infeasible += 1;
                match self.recover(&theta_r, &x_ref, sol.time) {
                    Some(s) => s,
                    None => return self.fallback(t),
                }
            }
            _ => {
                self.diag.solver_failures += 1;
                return self.fallback(t);
            }
        };
        let wrap = design.wrap(&sol.x_bar, &sol.u_bar);
        let plan = Plan {
            start: t,
            inputs: sol.u,
            wrap,
        };
        self.u_hat = plan.inputs[0].clone();
        let mut inputs: Vec<Vec<f64>> = plan.inputs.iter().map(|u| u.as_slice().to_vec()).collect();
        inputs.push(plan.wrap.as_slice().to_vec());
        self.plan = plan.clone();
        self.history.push_back(plan);
        if self.history.len() > HISTORY_CAP {
            self.history.pop_front();
        }
        if design.deadline.is_some_and(|d| sol.time > d) {
            self.stats.deadline_misses += 1;
            return Command::Empty;
        }
        Command::Sequence {
            q: self.q_stamp,
            inputs,
        }
    }

    fn diagnostics(&self) -> Diagnostics {
        self.diag.clone()
    }
}
