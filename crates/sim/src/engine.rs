//! The one loop: the daemons' three state machines — [`ControllerNode`], [`ActuatorNode`] and
//! [`PlantProcess`] — stepped on a virtual clock, with in-process links whose arrivals are drawn
//! from channel models instead of sockets and the loss proxy ("WiFi-in-the-loop", thesis 3.8).
//!
//! The actuator is the clock master: step t is ticked at t T on the virtual clock. Per step
//! t = 1..=steps:
//!
//! (a) the controller node: the downlink packet of step t-1 is delivered at (t-1) T if
//!     gamma_{t-1}; the node computes step t at once when it arrived, else at its wait deadline
//!     (t-1) T + wait T, from whatever arrived. Computing takes no virtual time, so the command
//!     is always ready before the node's send deadline;
//! (b) theta_t is drawn; the uplink packet reaches the actuator node before tick t if theta_t;
//! (c) the actuator node ticks t with the measured x_t: its step filter admits the packet for
//!     t, its smart actuator returns u_t and the downlink (t, x_t, u_t, s_t);
//! (d) the plant process takes u_t: the record of step t from the TRUE state (the violation
//!     rule of [`plant::violation`]), w_t drawn, the plant advanced, x_{t+1} measured;
//! (e) gamma_t is drawn for the downlink of t.
//!
//! Step 0 is the known initial condition: the plant process answers the actuator's HELLO
//! with x_0, the actuator node starts the session at u_0 ([`ActuatorNode::start`]) and its
//! downlink (0, x_0, u_0, s_0) reaches the controller node, which builds the controller from it
//! (theta_0 = gamma_0 = 1). The channels are still asked for a flag at step 0 so that row k of a
//! trace is step k.
//!
//! The in-process links hand [`Packet`]s, not datagrams: nothing leaves memory, so nothing is
//! encoded or authenticated (the daemons' sockets add exactly that, [`wire::Receiver`]).

use nalgebra::DVector;
use netem::channel::ArrivalProcess;
use plant::violation::ViolationRule;
use plant::{LinearModel, Plant, PlantProcess};
use wire::{Body, Command, Downlink, Key, Packet, Uplink};

use actuator::SmartActuator;
use actuator::node::ActuatorNode;
use governor::Controller;
use governor::node::{Accepted, ControllerNode, NodeTiming, StepOutput};
use governor::reference::{Reference, ReferenceMap};
use plant::disturbance::Disturbance;

use crate::SimError;
pub use crate::record::{Sent, StepRecord};
use crate::summary::{RunStats, StatsAccumulator};

/// The session id of a simulated run (there is one session, from step 0).
pub const SIM_SESSION: u64 = 1;

/// Everything of one step a log needs beyond the [`StepRecord`].
pub struct StepDetail<'a> {
    /// The record of the step.
    pub record: &'a StepRecord,
    /// The downlink handed to the controller, if gamma_{t-1}.
    pub handed: Option<&'a Downlink>,
    /// The reference handed to the controller (controller units).
    pub r: &'a [f64],
    /// The command it returned.
    pub command: &'a Command,
    /// Its computation time, µs (wall clock, measured only when a sink is attached).
    pub solve_us: f64,
    /// The uplink the actuator admitted, if theta_t.
    pub uplink: Option<&'a Uplink>,
    /// s_t.
    pub s: &'a [f64],
    /// max_i (H y - h)_i, signed (negative inside Y), as the plant daemon logs it.
    pub max_excess: f64,
}

/// Where a run's steps go besides the statistics (a run log); the engine calls it in order.
pub trait StepSink: Send {
    /// The session starts from `initial` (step 0).
    fn start(&mut self, initial: &Downlink);
    /// One step after step 0.
    fn step(&mut self, detail: &StepDetail<'_>);
    /// The run is over; an error names what could not be written.
    fn finish(self: Box<Self>) -> Result<(), String>;
}

/// The parts of one closed loop; [`crate::SimConfig::parts`] builds them from names, tests by
/// hand.
pub struct Parts {
    /// The simulated plant; its `model()` is the design model used for checks and reports.
    pub plant: Box<dyn Plant>,
    /// The remote controller (the controller node starts its session with it).
    pub controller: Box<dyn Controller>,
    /// The smart actuator, at u_0.
    pub actuator: Box<dyn SmartActuator>,
    /// Arrival process theta.
    pub uplink: Box<dyn ArrivalProcess>,
    /// Arrival process gamma.
    pub downlink: Box<dyn ArrivalProcess>,
    /// Disturbance source.
    pub disturbance: Disturbance,
    /// Desired reference, tracked-output units.
    pub reference: Reference,
    /// How r_t is handed to the controller.
    pub reference_map: ReferenceMap,
    /// Initial state x_0 (the plant is reset to it).
    pub x0: Vec<f64>,
    /// Initial input u_0 (the actuator must already hold it).
    pub u0: Vec<f64>,
    /// Steps after the initial condition.
    pub steps: u64,
    /// The run's seed (reported only).
    pub seed: u64,
}

/// A step whose channel flags and disturbance are imposed rather than drawn (tests that try
/// every pattern, or put w at the vertices of W).
#[derive(Debug, Clone, Copy)]
pub struct Forced<'a> {
    /// The downlink of the previous step reaches the controller (gamma_{t-1}). At step 1 the
    /// initial condition has always arrived.
    pub gamma_prev: bool,
    /// The uplink of this step reaches the actuator (theta_t).
    pub theta: bool,
    /// The disturbance w_t in state coordinates (Bw w̄); `None` draws it.
    pub w: Option<&'a DVector<f64>>,
    /// The controller computes this step; `false` is a controller that misses the step
    /// entirely (it sends nothing, and its state does not advance).
    pub compute: bool,
}

fn reference_fn(
    reference: Reference,
    map: ReferenceMap,
    period: f64,
) -> Box<dyn FnMut(u64) -> Vec<f64> + Send> {
    // r_t is piecewise constant: map it only when it changes.
    let mut mapped: Option<(Vec<f64>, Vec<f64>)> = None;
    Box::new(move |t| {
        let r = reference.at_step(t, period);
        match &mapped {
            Some((raw, m)) if *raw == r => m.clone(),
            _ => {
                let m = map.apply(&r);
                mapped = Some((r, m.clone()));
                m
            }
        }
    })
}

/// One closed loop in progress.
pub struct Engine {
    model: LinearModel,
    rule: ViolationRule,
    plant: PlantProcess,
    actuator: ActuatorNode,
    controller: ControllerNode,
    uplink: Box<dyn ArrivalProcess>,
    downlink: Box<dyn ArrivalProcess>,
    reference: Reference,
    reference_map: ReferenceMap,
    steps: u64,
    t: u64,
    period: f64,
    period_ns: u64,
    wait_ns: u64,
    /// The measured state of step t + 1 (the plant's answer to the input of step t).
    x_next: Vec<f64>,
    /// The downlink packet of step t, on its way to the controller if gamma_t.
    in_flight: Option<Packet>,
    gamma_prev: bool,
    bo_up: u64,
    bo_down: u64,
    stats: StatsAccumulator,
    initial: Option<StepRecord>,
    initial_downlink: Downlink,
    last_downlink: Downlink,
    sink: Option<Box<dyn StepSink>>,
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Θ_t of the record (see [`StepRecord::consistent`]).
fn applied(t: u64, tick: &actuator::node::TickOutput) -> bool {
    match tick.downlink.s.first() {
        Some(s) => *s == t as f64,
        None => tick
            .uplink
            .as_ref()
            .is_some_and(|u| !matches!(u.command, Command::Empty)),
    }
}

fn internal(what: impl std::fmt::Display) -> SimError {
    SimError::Internal(what.to_string())
}

impl Engine {
    /// Starts a loop at its initial condition (step 0).
    pub fn new(parts: Parts) -> Result<Self, SimError> {
        let model = parts.plant.model().clone();
        let (n, m) = (model.n(), model.m());
        if parts.x0.len() != n || !finite(&parts.x0) {
            return Err(SimError::Param {
                field: "x0",
                reason: format!("expected {n} finite numbers, got {:?}", parts.x0),
            });
        }
        if parts.u0.len() != m || !finite(&parts.u0) {
            return Err(SimError::Param {
                field: "u0",
                reason: format!("expected {m} finite numbers, got {:?}", parts.u0),
            });
        }
        if parts.reference.dim() != model.c_out.nrows() {
            return Err(SimError::Reference {
                spec: parts.reference.to_string(),
                reason: format!(
                    "{} value(s) given, plant `{}` tracks {} output(s)",
                    parts.reference.dim(),
                    model.name,
                    model.c_out.nrows()
                ),
            });
        }
        if parts.actuator.current() != parts.u0.as_slice() {
            return Err(internal(format!(
                "actuator starts at {:?}, the initial condition says u0 = {:?}",
                parts.actuator.current(),
                parts.u0
            )));
        }
        let period = model.period;
        let period_ns = (period * 1e9).round() as u64;
        if period_ns == 0 {
            return Err(SimError::Param {
                field: "period",
                reason: format!("{period} s is below a nanosecond"),
            });
        }
        let Parts {
            plant,
            controller,
            actuator,
            mut uplink,
            mut downlink,
            disturbance,
            reference,
            reference_map,
            x0,
            u0: _,
            steps,
            seed,
        } = parts;

        // Nothing leaves memory, so the key only satisfies the nodes' receivers.
        let key = Key::from_bytes([0; 32]);
        let mut plant = PlantProcess::new(plant, disturbance, &x0).map_err(internal)?;
        let hello = plant.on_hello(SIM_SESSION);
        let mut actuator = ActuatorNode::new(actuator, key.clone(), SIM_SESSION);
        let mut slot = Some(controller);
        let timing = NodeTiming::new(period_ns);
        let wait_ns = (timing.wait * period_ns as f64) as u64;
        let mut controller = ControllerNode::new(
            key,
            timing,
            Box::new(move |_initial| {
                slot.take()
                    .ok_or_else(|| "the simulated loop has one session".to_string())
            }),
            reference_fn(reference.clone(), reference_map.clone(), period),
        );

        // Row 0 of a trace belongs to step 0; the flags are overridden by the known x_0, u_0.
        let _ = uplink.next();
        let _ = downlink.next();

        let initial_downlink = actuator.start(&hello.x);
        let stepped = plant
            .on_input(SIM_SESSION, 0, &initial_downlink.u)
            .map_err(|e| internal(format!("plant refused u_0: {e}")))?;
        let rec = &stepped.record;
        let r_final = reference.at_step(steps, period);
        let settle_from = reference.settles_from_step(period);
        let mut stats = StatsAccumulator::new(
            seed,
            model.h_rhs.as_slice(),
            model.p(),
            r_final,
            settle_from,
            period,
        );
        let rule = ViolationRule::new(&model);
        let x_true = DVector::from_column_slice(&rec.x);
        let mut record = StepRecord {
            t: 0,
            time: 0.0,
            r: reference.at_step(0, period),
            x: rec.x.clone(),
            x_meas: rec.x_meas.clone(),
            u: rec.u.clone(),
            y: rec.y.clone(),
            tracked: (&model.c_out * &x_true).as_slice().to_vec(),
            sent: Sent::Nothing,
            theta: true,
            gamma: true,
            blackout_up: 0,
            blackout_down: 0,
            consistent: true,
            s: initial_downlink.s.clone(),
            violation: rec.violation,
            fallen: rec.fallen,
        };
        let check = rule.check(&model, &DVector::from_column_slice(&rec.y));
        stats.observe(&record, check.excess.as_slice());
        record.violation = check.violated;
        let x_next = stepped.state.x;

        match controller.on_packet(
            0,
            Packet::new(SIM_SESSION, Body::Downlink(initial_downlink.clone())),
        ) {
            Ok(Ok(Accepted::NewSession { .. })) => {}
            Ok(other) => return Err(internal(format!("step 0 downlink: {other:?}"))),
            Err(e) => return Err(internal(e)),
        }
        Ok(Engine {
            model,
            rule,
            plant,
            actuator,
            controller,
            uplink,
            downlink,
            reference,
            reference_map,
            steps,
            t: 0,
            period,
            period_ns,
            wait_ns,
            x_next,
            in_flight: None,
            gamma_prev: true,
            bo_up: 0,
            bo_down: 0,
            stats,
            initial: Some(record),
            last_downlink: initial_downlink.clone(),
            initial_downlink,
            sink: None,
        })
    }

    /// Measures settling against `target` instead of the reference's final value (call
    /// before the first step): the admissible target when the reference is not admissible.
    pub fn settle_toward(&mut self, target: Vec<f64>) {
        self.stats.retarget(target);
    }

    /// Sends every step from now on to `sink` as well (call before the first step).
    pub fn attach_sink(&mut self, mut sink: Box<dyn StepSink>) {
        sink.start(&self.initial_downlink);
        self.sink = Some(sink);
    }

    /// The design model of the plant.
    pub fn model(&self) -> &LinearModel {
        &self.model
    }

    /// The record of step 0; `None` once taken.
    pub fn take_initial(&mut self) -> Option<StepRecord> {
        self.initial.take()
    }

    /// The step most recently simulated (0 before the first call to [`Engine::step`]).
    pub fn t(&self) -> u64 {
        self.t
    }

    /// A copy of the loop in its current state, to branch from (`None` when a part cannot be
    /// copied: wrap controller and actuator in [`Forkable`]). The copy has no sink.
    pub fn fork(&self) -> Option<Engine> {
        Some(Engine {
            model: self.model.clone(),
            rule: self.rule.clone(),
            plant: self.plant.fork()?,
            actuator: self.actuator.fork()?,
            controller: self.controller.fork(reference_fn(
                self.reference.clone(),
                self.reference_map.clone(),
                self.period,
            ))?,
            uplink: self.uplink.fork()?,
            downlink: self.downlink.fork()?,
            reference: self.reference.clone(),
            reference_map: self.reference_map.clone(),
            steps: self.steps,
            t: self.t,
            period: self.period,
            period_ns: self.period_ns,
            wait_ns: self.wait_ns,
            x_next: self.x_next.clone(),
            in_flight: self.in_flight.clone(),
            gamma_prev: self.gamma_prev,
            bo_up: self.bo_up,
            bo_down: self.bo_down,
            stats: self.stats.clone(),
            initial: self.initial.clone(),
            initial_downlink: self.initial_downlink.clone(),
            last_downlink: self.last_downlink.clone(),
            sink: None,
        })
    }

    /// The plant's true state now (x_{t+1} after step t).
    pub fn true_state(&self) -> Vec<f64> {
        self.plant.true_state()
    }

    /// The downlink message the actuator sent at the last step (t, x_t, u_t, s_t).
    pub fn last_downlink(&self) -> &Downlink {
        &self.last_downlink
    }

    /// The controller of the session (for tests that inspect it through
    /// [`Controller::as_any`]).
    pub fn controller(&self) -> Option<&dyn Controller> {
        self.controller.controller()
    }

    /// The smart actuator (for tests that inspect it through [`SmartActuator::as_any`]).
    pub fn actuator(&self) -> &dyn SmartActuator {
        self.actuator.actuator()
    }

    /// The controller node's step for `t`: the downlink of t-1 delivered at its tick if it
    /// arrived, the computation at once or at the wait deadline.
    fn controller_step(&mut self, t: u64, deliver: bool) -> Result<StepOutput, SimError> {
        let tick_prev = (t - 1) * self.period_ns;
        let mut now = tick_prev;
        let packet = self.in_flight.take().filter(|_| deliver);
        match packet {
            Some(p) => match self.controller.on_packet(now, p) {
                Ok(Ok(_)) => {}
                // A state past the receive limits (a plant that diverged, as under the naive
                // design) is dropped and counted by the node, as in the daemon: a lost downlink.
                Ok(Err(wire::Reject::Invalid(_))) => {
                    if t > 1 {
                        now += self.wait_ns;
                    }
                }
                Ok(Err(reject)) => {
                    return Err(internal(format!("step {t}: downlink refused: {reject}")));
                }
                Err(e) => return Err(internal(e)),
            },
            None if t > 1 => now += self.wait_ns,
            None => {}
        }
        let out = self
            .controller
            .poll(now)
            .ok_or_else(|| internal(format!("step {t}: the controller node computed nothing")))?;
        if out.step != t {
            return Err(internal(format!(
                "step {t}: the controller node computed step {}",
                out.step
            )));
        }
        Ok(out)
    }

    /// Simulates the next step; `Ok(None)` when the run is over.
    pub fn step(&mut self) -> Result<Option<StepRecord>, SimError> {
        self.step_inner(None)
    }

    /// Simulates the next step with its channel flags and disturbance imposed (the channel
    /// processes are not drawn); `Ok(None)` when the run is over.
    pub fn step_forced(&mut self, forced: Forced<'_>) -> Result<Option<StepRecord>, SimError> {
        self.step_inner(Some(forced))
    }

    fn step_inner(&mut self, forced: Option<Forced<'_>>) -> Result<Option<StepRecord>, SimError> {
        if self.t >= self.steps {
            return Ok(None);
        }
        let t = self.t + 1;
        let period = self.period;

        // (a) the controller node, from the downlink of t-1 if it arrived.
        let gamma_prev = forced.map_or(self.gamma_prev, |f| f.gamma_prev || t == 1);
        let bo_down = if gamma_prev { 0 } else { self.bo_down + 1 };
        let solve_start = self.sink.as_ref().map(|_| std::time::Instant::now());
        let out = if forced.is_none_or(|f| f.compute) {
            Some(self.controller_step(t, gamma_prev)?)
        } else {
            self.in_flight = None;
            None
        };
        let solve_us = solve_start.map_or(0.0, |s| s.elapsed().as_secs_f64() * 1e6);
        let sent = out
            .as_ref()
            .map_or(Sent::Nothing, |o| Sent::from(&o.command));

        // (b) the uplink; (c) the actuator node with the state measured before it applies.
        let theta = match forced {
            Some(f) => f.theta,
            None => self.uplink.next(),
        };
        let bo_up = if theta { 0 } else { self.bo_up + 1 };
        let (handed, r_controller, command) = match out {
            Some(StepOutput {
                downlink,
                r,
                command,
                ..
            }) => (downlink, r, Some(command)),
            None => (None, Vec::new(), None),
        };
        let arrived = if let (true, Some(command)) = (theta, &command) {
            vec![Packet::new(
                SIM_SESSION,
                Body::Uplink(Uplink {
                    step: t,
                    command: command.clone(),
                }),
            )]
        } else {
            Vec::new()
        };
        let x_meas = std::mem::take(&mut self.x_next);
        let tick = self.actuator.tick(t, arrived, &x_meas);
        let m = self.model.m();
        if tick.u.len() != m || !finite(&tick.u) {
            return Err(internal(format!(
                "actuator returned {:?} at step {t}, expected {m} finite numbers",
                tick.u
            )));
        }

        // (d) the plant process: the record from the true state, then it advances.
        let stepped = self
            .plant
            .on_input_with(SIM_SESSION, t, &tick.u, forced.and_then(|f| f.w))
            .map_err(|e| internal(format!("plant refused the input of step {t}: {e}")))?;
        let rec = stepped.record;
        self.x_next = stepped.state.x;
        let y = DVector::from_column_slice(&rec.y);
        let check = self.rule.check(&self.model, &y);
        let x_true = DVector::from_column_slice(&rec.x);
        let tracked = (&self.model.c_out * &x_true).as_slice().to_vec();

        // (e) the downlink of t (imposed steps decide its arrival at the next step).
        let gamma = match forced {
            Some(_) => true,
            None => self.downlink.next(),
        };
        let consistent = applied(t, &tick);
        let actuator::node::TickOutput {
            uplink, downlink, ..
        } = tick;
        if gamma {
            self.in_flight = Some(Packet::new(SIM_SESSION, Body::Downlink(downlink.clone())));
        }
        // Moved, not copied: the step's s and the sink read it from here.
        self.last_downlink = downlink;

        let record = StepRecord {
            t,
            time: t as f64 * period,
            r: self.reference.at_step(t, period),
            x: rec.x,
            x_meas: rec.x_meas,
            u: rec.u,
            y: rec.y,
            tracked,
            sent,
            theta,
            gamma,
            blackout_up: bo_up,
            blackout_down: bo_down,
            consistent,
            s: self.last_downlink.s.clone(),
            violation: check.violated,
            fallen: rec.fallen,
        };
        self.stats.observe(&record, check.excess.as_slice());
        if let (Some(sink), Some(command)) = (&mut self.sink, &command) {
            sink.step(&StepDetail {
                record: &record,
                handed: handed.as_ref(),
                r: &r_controller,
                command,
                solve_us,
                uplink: uplink.as_ref(),
                s: &self.last_downlink.s,
                max_excess: check.max_signed,
            });
        }
        self.t = t;
        self.gamma_prev = gamma;
        self.bo_up = bo_up;
        self.bo_down = bo_down;
        Ok(Some(record))
    }

    /// Runs to the end; with `keep`, returns every record (step 0 first).
    pub fn run(mut self, keep: bool) -> Result<(RunStats, Vec<StepRecord>), SimError> {
        let mut records = Vec::new();
        if keep {
            records.reserve(self.steps as usize + 1);
            records.extend(self.take_initial());
        }
        while let Some(rec) = self.step()? {
            if keep {
                records.push(rec);
            }
        }
        if let Some(sink) = self.sink.take() {
            sink.finish().map_err(SimError::Log)?;
        }
        Ok((self.finish(), records))
    }

    /// The statistics of the steps simulated so far.
    pub fn finish(self) -> RunStats {
        let rejected = self.actuator.actuator_rejected();
        let inadmissible = self.actuator.inadmissible();
        RunStats {
            inadmissible,
            ..self.stats.finish(rejected)
        }
    }
}

/// A controller or actuator that can be copied, for loops forked at a branch point
/// ([`Engine::fork`]) and for tests that inspect the concrete type ([`Controller::as_any`]).
#[derive(Debug, Clone)]
pub struct Forkable<T>(pub T);

impl<T: Controller + Clone + 'static> Controller for Forkable<T> {
    fn name(&self) -> &'static str {
        self.0.name()
    }
    fn compute(&mut self, t: u64, downlink: Option<&Downlink>, r: &[f64]) -> Command {
        self.0.compute(t, downlink, r)
    }
    fn diagnostics(&self) -> governor::Diagnostics {
        self.0.diagnostics()
    }
    fn fork(&self) -> Option<Box<dyn Controller>> {
        Some(Box::new(self.clone()))
    }
    fn as_any(&self) -> Option<&dyn std::any::Any> {
        Some(&self.0)
    }
}

impl<T: SmartActuator + Clone + 'static> SmartActuator for Forkable<T> {
    fn apply(&mut self, t: u64, uplink: Option<&Uplink>, x: &[f64]) -> Vec<f64> {
        self.0.apply(t, uplink, x)
    }
    fn current(&self) -> &[f64] {
        self.0.current()
    }
    fn status(&self) -> Vec<f64> {
        self.0.status()
    }
    fn rejected(&self) -> u64 {
        self.0.rejected()
    }
    fn inadmissible(&self) -> u64 {
        self.0.inadmissible()
    }
    fn start(&mut self, x0: &[f64]) -> actuator::StartStatus {
        self.0.start(x0)
    }
    fn fork(&self) -> Option<Box<dyn SmartActuator>> {
        Some(Box::new(self.clone()))
    }
    fn as_any(&self) -> Option<&dyn std::any::Any> {
        Some(&self.0)
    }
}
