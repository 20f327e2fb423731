//! Helpers shared by the workspace integration tests in `tests/tests/*.rs`.
//!
//! [`ClosedLoop`] drives the simulator's engine (the daemons' own state machines on a virtual
//! clock) with the arrival flags and disturbances a test imposes step by step, and forks it at
//! a branch point: the exhaustive and property tests run the same loop as `safeloop sim`.

use std::marker::PhantomData;
use std::sync::Arc;

use actuator::SmartActuator;
use governor::Controller;
use governor::reference::{Reference, ReferenceMap};
use governor::rg::RgDesign;
use nalgebra::DVector;
use netem::channel::{ChannelSpec, Link};
use plant::disturbance::{Disturbance, DisturbanceMode};
use plant::{LinearModel, LinearPlant};
use sim::{Engine, Forced, Forkable, Parts};
use wire::Downlink;

/// A linear plant, a controller and an actuator in the simulator's engine, stepped one period
/// at a time with imposed arrivals and disturbances.
pub struct ClosedLoop<C, A> {
    engine: Engine,
    /// The true plant.
    pub model: Arc<LinearModel>,
    /// True state x_{t+1} (after the last step).
    pub x: DVector<f64>,
    /// Last simulated step.
    pub t: u64,
    /// The downlink packet of step t (what the controller may receive next).
    pub last: Downlink,
    /// Reference in input units.
    pub r: Vec<f64>,
    /// Largest constraint excess max(H y - h) seen so far.
    pub worst_excess: f64,
    parts: PhantomData<fn() -> (C, A)>,
}

impl<C, A> Clone for ClosedLoop<C, A> {
    fn clone(&self) -> Self {
        ClosedLoop {
            engine: self
                .engine
                .fork()
                .expect("every part of a ClosedLoop can be forked"),
            model: self.model.clone(),
            x: self.x.clone(),
            t: self.t,
            last: self.last.clone(),
            r: self.r.clone(),
            worst_excess: self.worst_excess,
            parts: PhantomData,
        }
    }
}

impl<C, A> ClosedLoop<C, A>
where
    C: Controller + Clone + 'static,
    A: SmartActuator + Clone + 'static,
{
    /// At rest at the origin with zero input (the known initial condition of step 0); `r` is
    /// handed to the controller as it is (input units).
    pub fn at_rest(model: Arc<LinearModel>, ctrl: C, act: A, r: Vec<f64>) -> Self {
        let (n, m) = (model.n(), model.m());
        let perfect = |link| {
            ChannelSpec::Perfect
                .build(link, 0, model.period)
                .expect("a perfect channel")
        };
        let parts = Parts {
            plant: Box::new(LinearPlant::new((*model).clone(), DVector::zeros(n))),
            controller: Box::new(Forkable(ctrl)),
            actuator: Box::new(Forkable(act)),
            uplink: perfect(Link::Uplink),
            downlink: perfect(Link::Downlink),
            disturbance: Disturbance::new(DisturbanceMode::None, model.bw.clone(), 0),
            reference: Reference::Const { value: r.clone() },
            reference_map: ReferenceMap::Identity,
            x0: vec![0.0; n],
            u0: vec![0.0; m],
            steps: u64::MAX / 2,
            seed: 0,
        };
        let engine = Engine::new(parts).expect("a ClosedLoop starts at rest");
        ClosedLoop {
            last: engine.last_downlink().clone(),
            x: DVector::from_vec(engine.true_state()),
            engine,
            model,
            t: 0,
            r,
            worst_excess: f64::NEG_INFINITY,
            parts: PhantomData,
        }
    }
}

impl<C, A> ClosedLoop<C, A> {
    /// One step: the controller computes step t from the downlink of t-1 if `gamma_prev` (at
    /// step 1 the initial condition has always arrived), the uplink packet arrives if `theta`,
    /// the actuator applies, the true output is checked, and the plant moves with disturbance
    /// `w_bar` in [-1, 1]^d (scaled by Bw).
    pub fn step(&mut self, gamma_prev: bool, theta: bool, w_bar: &DVector<f64>) {
        let w = &self.model.bw * w_bar;
        let rec = self
            .engine
            .step_forced(Forced {
                gamma_prev,
                theta,
                w: Some(&w),
                compute: true,
            })
            .expect("the engine steps")
            .expect("the run is long enough");
        let y = DVector::from_column_slice(&rec.y);
        let excess = (&self.model.h * y - &self.model.h_rhs).max();
        self.worst_excess = self.worst_excess.max(excess);
        self.t = rec.t;
        self.last = self.engine.last_downlink().clone();
        self.x = DVector::from_vec(self.engine.true_state());
    }

    /// Commands the actuator's admissibility monitor refused so far.
    pub fn inadmissible(&self) -> u64 {
        self.engine.actuator().inadmissible()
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

/// A closed loop the exhaustive-pattern driver [`every_pattern_pair`] steps with imposed
/// arrival flags (the MPC harnesses of `mpc_closed_loop.rs` and `mpc_robust.rs`).
pub trait PatternLoop: Clone + Send {
    /// One step: the downlink of the previous step reached the controller if `gamma_prev`,
    /// the uplink packet arrives if `theta`.
    fn step(&mut self, gamma_prev: bool, theta: bool);
    /// Largest constraint excess max(H y - h) seen so far.
    fn worst_excess(&self) -> f64;
}

/// Every pair of downlink x uplink arrival patterns of length `len`, each on its own copy of
/// `start`, followed by `after(loop, pattern)` (the tail and the test's checks), in parallel;
/// returns the worst excess over all of them. Bit j of the pattern is γ at step j (the
/// downlink of the step before reached the controller), bit `len + j` is θ (the uplink).
pub fn every_pattern_pair<L: PatternLoop>(
    start: L,
    len: u32,
    after: impl Fn(&mut L, u32) + Sync,
) -> f64 {
    use rayon::prelude::*;
    assert!(len <= 15, "2^(2 len) patterns: len {len} is too long");
    // A loop is Send but not Sync: each worker forks its own copy under the lock.
    let start = std::sync::Mutex::new(start);
    (0u32..(1 << (2 * len)))
        .into_par_iter()
        .map(|pat| {
            let mut lp = start.lock().unwrap_or_else(|e| e.into_inner()).clone();
            for j in 0..len {
                lp.step(pat & (1 << j) != 0, pat & (1 << (len + j)) != 0);
            }
            after(&mut lp, pat);
            lp.worst_excess()
        })
        .reduce(|| f64::NEG_INFINITY, f64::max)
}
