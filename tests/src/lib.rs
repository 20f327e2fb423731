//! Helpers shared by the workspace integration tests in `tests/tests/*.rs`.
//!
//! [`ClosedLoop`] is the timing model of docs/architecture.md written out step by step, so that
//! tests can impose arrival patterns and disturbances exactly and clone the state machines at
//! a branch point (the engine behind `safeloop sim` draws them from channel models instead).

use std::sync::Arc;

use actuator::SmartActuator;
use governor::Controller;
use governor::rg::RgDesign;
use nalgebra::DVector;
use plant::LinearModel;
use wire::{Downlink, Uplink};

/// A linear plant, a controller and an actuator, stepped one period at a time.
#[derive(Clone)]
pub struct ClosedLoop<C: Controller + Clone, A: SmartActuator + Clone> {
    /// The true plant.
    pub model: Arc<LinearModel>,
    /// The remote controller.
    pub ctrl: C,
    /// The smart actuator.
    pub act: A,
    /// True state.
    pub x: DVector<f64>,
    /// Last simulated step.
    pub t: u64,
    /// The downlink packet of step t (what the controller may receive next).
    pub last: Downlink,
    /// Reference in input units.
    pub r: Vec<f64>,
    /// Largest constraint excess max(H y - h) seen so far.
    pub worst_excess: f64,
}

impl<C: Controller + Clone, A: SmartActuator + Clone> ClosedLoop<C, A> {
    /// At rest at the origin with zero input (the known initial condition of step 0).
    pub fn at_rest(model: Arc<LinearModel>, ctrl: C, act: A, r: Vec<f64>) -> Self {
        let (n, m) = (model.n(), model.m());
        Self {
            x: DVector::zeros(n),
            last: Downlink {
                step: 0,
                x: vec![0.0; n],
                u: vec![0.0; m],
                s: vec![],
            },
            model,
            ctrl,
            act,
            t: 0,
            r,
            worst_excess: f64::NEG_INFINITY,
        }
    }

    /// One step: the controller computes step t from the downlink of t-1 if `gamma_prev`, the
    /// uplink packet arrives if `theta`, the actuator applies, the true output is checked, and
    /// the plant moves with disturbance `w_bar` in [-1, 1]^d (scaled by Bw).
    pub fn step(&mut self, gamma_prev: bool, theta: bool, w_bar: &DVector<f64>) {
        self.t += 1;
        let t = self.t;
        let cmd = self
            .ctrl
            .compute(t, gamma_prev.then_some(&self.last), &self.r);
        let up = Uplink {
            step: t,
            command: cmd,
        };
        let u = DVector::from_vec(self.act.apply(t, theta.then_some(&up), self.x.as_slice()));
        let y = self.model.output(&self.x, &u);
        let excess = (&self.model.h * y - &self.model.h_rhs).max();
        self.worst_excess = self.worst_excess.max(excess);
        self.last = Downlink {
            step: t,
            x: self.x.as_slice().to_vec(),
            u: u.as_slice().to_vec(),
            s: vec![],
        };
        self.x = &self.model.a * &self.x + &self.model.b * &u + &self.model.bw * w_bar;
    }

    /// The applied input of the last step.
    pub fn applied(&self) -> &[f64] {
        &self.last.u
    }
}

/// Prop. 3.1's certificate for the report `last`: (A x + B u, u) ∈ Õ∞(0), which covers the whole
/// future under a held input.
pub fn certificate_holds(design: &RgDesign, last: &Downlink) -> bool {
    let m = &design.model;
    let x = DVector::from_column_slice(&last.x);
    let u = DVector::from_column_slice(&last.u);
    let x_hat = &m.a * x + &m.b * &u;
    let z = DVector::from_iterator(m.n() + m.m(), x_hat.iter().chain(u.iter()).copied());
    design.moas.set(0).poly.contains(&z, 1e-9)
}
