//! The Networked MPC baseline adapted from \[59\] (thesis sec. 3.8 and 4.7).
//!
//! The controller keeps, for every future step k, the input v_k^{k-τ} it committed τ steps
//! earlier; each packet U_t repeats the committed inputs of steps t..t+τ and then the new plan,
//! so up to τ consecutive uplink losses change nothing. The problem starts from the prediction
//! x̂_{t+τ} obtained from the last measurement and the committed inputs, has no terminal
//! constraint (the set-point changes) and is relaxed to soft constraints when infeasible.
//! Nothing checks that the prediction is consistent with what the actuator really applied:
//! past τ losses the guarantees of \[59\] are gone, which is the point of the comparison (4.7).
//! The plant is assumed disturbance free (the constraint tightening of \[59\] is not applied).

use std::collections::BTreeMap;
use std::sync::Arc;

use nalgebra::DVector;
use wire::{Command, Downlink};

use super::qp::{QpStatus, TrackingQp};
use super::tracking::MpcStats;
use super::{MpcDesign, Variant};
use crate::{Controller, Diagnostics, GovernorError};

/// Tuning of [`NetworkedMpc`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NetworkedOptions {
    /// Fictitious delay τ: the number of uplink losses in a row the scheme is built for.
    pub tau: usize,
}

impl Default for NetworkedOptions {
    fn default() -> Self {
        // Thesis sec. 4.7.
        Self { tau: 30 }
    }
}

/// Networked MPC \[59\] with fictitious delay τ and merged sequences.
pub struct NetworkedMpc {
    design: Arc<MpcDesign>,
    hard: TrackingQp,
    soft: TrackingQp,
    tau: u64,
    /// The newest measurement (j, x_j, u_j).
    meas: (u64, DVector<f64>, DVector<f64>),
    /// v_k^{k-τ} by step k (steps after the newest measurement only).
    committed: BTreeMap<u64, DVector<f64>>,
    last_step: u64,
    theta_cache: crate::mpc::ThetaCache,
    diag: Diagnostics,
    stats: MpcStats,
}

fn finite_vec(v: &[f64], len: usize) -> bool {
    v.len() == len && v.iter().all(|x| x.is_finite())
}

impl NetworkedMpc {
    /// A controller started from the known initial condition; the actuator holds u_0 until its
    /// first packet, so that is what the steps 1..=τ are committed to.
    pub fn new(
        design: Arc<MpcDesign>,
        initial: &Downlink,
        opts: NetworkedOptions,
    ) -> Result<Self, GovernorError> {
        let (n, m) = (design.n(), design.m());
        if !finite_vec(&initial.x, n) || !finite_vec(&initial.u, m) {
            return Err(GovernorError::Dimension {
                what: "Networked MPC initial condition (x0, u0)".into(),
                expected: format!("{n} and {m} finite numbers"),
                found: format!("{:?}, {:?}", initial.x, initial.u),
            });
        }
        if opts.tau > 100_000 {
            return Err(GovernorError::Invalid(format!(
                "fictitious delay tau = {} is unreasonably long",
                opts.tau
            )));
        }
        let u0 = DVector::from_column_slice(&initial.u);
        let tau = opts.tau as u64;
        let committed = (initial.step + 1..=initial.step + tau)
            .map(|k| (k, u0.clone()))
            .collect();
        Ok(Self {
            hard: design.qp(Variant::NetworkedHard)?,
            soft: design.qp(Variant::NetworkedSoft)?,
            tau,
            meas: (initial.step, DVector::from_column_slice(&initial.x), u0),
            committed,
            last_step: initial.step,
            theta_cache: crate::mpc::ThetaCache::default(),
            diag: Diagnostics::default(),
            stats: MpcStats::default(),
            design,
        })
    }

    /// Solve counters and timings.
    pub fn stats(&self) -> &MpcStats {
        &self.stats
    }

    /// The committed input for step k (the latest earlier one if k was never committed).
    fn committed_at(&self, k: u64) -> DVector<f64> {
        self.committed
            .range(..=k)
            .next_back()
            .map(|(_, u)| u.clone())
            .unwrap_or_else(|| self.meas.2.clone())
    }

    fn theta_for(&mut self, r: &[f64]) -> Option<(DVector<f64>, DVector<f64>)> {
        self.theta_cache.get(&self.design, r)
    }
}

impl Controller for NetworkedMpc {
    fn name(&self) -> &'static str {
        "networked-mpc"
    }

    fn compute(&mut self, t: u64, downlink: Option<&Downlink>, r: &[f64]) -> Command {
        if t <= self.last_step {
            self.diag.ignored_downlinks += u64::from(downlink.is_some());
            return Command::Empty;
        }
        self.last_step = t;
        self.diag.computed += 1;
        let design = self.design.clone();
        let (n, m) = (design.n(), design.m());
        if let Some(d) = downlink {
            if d.step < t && d.step > self.meas.0 && finite_vec(&d.x, n) && finite_vec(&d.u, m) {
                self.meas = (
                    d.step,
                    DVector::from_column_slice(&d.x),
                    DVector::from_column_slice(&d.u),
                );
                // Inputs at or before the measurement are known; keep the last as a hold value.
                let keep = self.committed.split_off(&(d.step + 1));
                self.committed = keep;
            } else {
                self.diag.ignored_downlinks += 1;
            }
        }
        let (a, b) = (&design.model.a, &design.model.b);
        let (j, xj, uj) = &self.meas;
        let mut x = a * xj + b * uj;
        for k in j + 1..t + self.tau {
            x = a * x + b * self.committed_at(k);
        }
        let Some((theta_r, x_ref)) = self.theta_for(r) else {
            self.diag.solver_failures += 1;
            return Command::Empty;
        };
        self.stats.solves += 1;
        let mut sol = match self.hard.solve(&x, &theta_r, &x_ref, &design) {
            Ok(s) => s,
            Err(_) => {
                self.diag.solver_failures += 1;
                return Command::Empty;
            }
        };
        let mut time = sol.time;
        if sol.status == QpStatus::Infeasible {
            self.stats.softened += 1;
            match self.soft.solve(&x, &theta_r, &x_ref, &design) {
                Ok(s) => {
                    time += s.time;
                    sol = s;
                }
                Err(_) => {
                    self.diag.solver_failures += 1;
                    return Command::Empty;
                }
            }
        }
        self.stats.solve_times.push(time.as_secs_f64());
        if sol.status != QpStatus::Optimal || sol.z.iter().any(|v| !v.is_finite()) {
            if sol.status == QpStatus::Infeasible {
                self.diag.infeasible += 1;
            } else {
                self.diag.solver_failures += 1;
            }
            // Nothing new is committed: later packets repeat the hold of the last commitment.
            return Command::Empty;
        }
        self.committed.insert(t + self.tau, sol.u[0].clone());
        let mut inputs: Vec<Vec<f64>> = (t..=t + self.tau)
            .map(|k| self.committed_at(k).as_slice().to_vec())
            .collect();
        inputs.extend(sol.u[1..].iter().map(|u| u.as_slice().to_vec()));
        if design.deadline.is_some_and(|d| time > d) {
            self.stats.deadline_misses += 1;
            return Command::Empty;
        }
        Command::Sequence {
            q: self.meas.0,
            inputs,
        }
    }

    fn diagnostics(&self) -> Diagnostics {
        self.diag.clone()
    }
}
