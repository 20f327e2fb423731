//! The in-process closed loop ("WiFi-in-the-loop", thesis 3.8): plant, channels, smart actuator
//! and remote controller stepped exactly as the timing model of docs/architecture.md says.
//!
//! This is a sans-IO shell: no clocks, threads or files besides what the channel spec itself
//! reads (a trace). [`Engine`] runs one loop from injected parts, so tests can script every
//! piece; [`SimConfig`] builds those parts from names and specs; [`run_batch`] runs seeds
//! `seed..seed+N` in parallel. The same seed gives the same run, bit for bit.
//!
//! Per step t = 1..=steps:
//! (a) the controller computes the command for t from the downlink packet of t-1 if gamma_{t-1};
//! (b) theta_t is drawn; the actuator gets the packet if theta_t, plus the measured x_t, and
//!     returns u_t;
//! (c) the TRUE constrained output y_t is checked against H y <= h;
//! (d) the downlink packet (t, x_meas_t, u_t, s_t) is sent and gamma_t drawn;
//! (e) w_t is drawn and the plant advances (unless it has fallen).
//!
//! Step 0 is the known initial condition: both sides know (x_0, u_0), so theta_0 = gamma_0 = 1;
//! u_0 is applied during step 0 (the plant advances to x_1 before step 1), as on the daemons'
//! lock-step plant.
//! The channels are still asked for a flag at step 0 so that row k of a trace is step k.

pub mod log;
pub mod summary;

pub use governor::reference;

use nalgebra::DVector;
use netem::NetemError;
use netem::channel::{ArrivalProcess, ChannelSpec, Link};
use plant::{LinearModel, Loop, Plant, PlantError};
use rayon::prelude::*;
use serde::Serialize;
use wire::{Command, Downlink, Uplink};

use actuator::SmartActuator;
use governor::Controller;

use crate::controllers::{self, ControllerError, ControllerOptions, Family};

pub use reference::{ParseError, Reference, ReferenceMap, parse_seconds};
pub use summary::{LoopInfo, PerLink, RunStats, Summary};

/// Everything that can stop a simulation from being set up or run; each names the input at fault.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// `--plant` could not be built.
    #[error("--plant `{name}`: {error}")]
    Plant {
        /// The plant name as given.
        name: String,
        /// Why (kept out of the error chain: the message already carries it).
        error: PlantError,
    },
    /// `--controller` is unknown or cannot be designed for this plant.
    #[error("--controller: {0}")]
    Controller(ControllerError),
    /// A channel spec could not be turned into an arrival process (bad trace file, period).
    #[error("{link} channel `{spec}`: {error}")]
    Channel {
        /// The link.
        link: Link,
        /// The spec as given.
        spec: String,
        /// Why.
        error: NetemError,
    },
    /// The reference does not fit the plant.
    #[error("--reference `{spec}`: {reason}")]
    Reference {
        /// The reference spec.
        spec: String,
        /// Why.
        reason: String,
    },
    /// A numeric parameter is out of its domain.
    #[error("--{field}: {reason}")]
    Param {
        /// The option.
        field: &'static str,
        /// Why.
        reason: String,
    },
    /// The run log could not be written.
    #[error("--log `{path}`: {reason}")]
    Log {
        /// The file.
        path: String,
        /// Why.
        reason: String,
    },
    /// A part of the loop broke the interface contract (a bug, not a user error).
    #[error("internal: {0}")]
    Internal(String),
}

impl From<ControllerError> for SimError {
    fn from(e: ControllerError) -> Self {
        SimError::Controller(e)
    }
}

impl SimError {
    /// Whether the error comes from the user's input (exit code 2) rather than a bug.
    pub fn is_user_error(&self) -> bool {
        !matches!(self, SimError::Internal(_) | SimError::Log { .. })
    }
}

pub use plant::disturbance::{Disturbance, DisturbanceMode};

/// What the controller handed to the uplink at a step.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Sent {
    /// Nothing (step 0: the initial condition needs no command).
    Nothing,
    /// An empty packet.
    Empty,
    /// An input update.
    Input(Vec<f64>),
    /// An input sequence with its time stamp (MPC family).
    Sequence {
        /// Time stamp q_t.
        q: u64,
        /// The inputs, one per step from the target step on.
        inputs: Vec<Vec<f64>>,
    },
}

/// One step of a run, as the plant side saw it (true state) and as the channels decided.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepRecord {
    /// Step index.
    pub t: u64,
    /// t * T in seconds.
    pub time: f64,
    /// Desired reference r_t, in tracked-output units.
    pub r: Vec<f64>,
    /// True state x_t.
    pub x: Vec<f64>,
    /// Measured state (what the actuator and the downlink got).
    pub x_meas: Vec<f64>,
    /// Applied input u_t.
    pub u: Vec<f64>,
    /// True constrained output y_t = C x_t + D u_t.
    pub y: Vec<f64>,
    /// True tracked output C_out x_t.
    pub tracked: Vec<f64>,
    /// The command computed for this step.
    pub sent: Sent,
    /// theta_t: the uplink packet of step t reached the actuator in time.
    pub theta: bool,
    /// gamma_t: the downlink packet of step t reaches the controller in time for step t+1.
    pub gamma: bool,
    /// Steps since the actuator last received a packet (0 iff theta_t).
    pub blackout_up: u64,
    /// Downlink blackout the controller was in when computing step t (thesis A.3:
    /// bo_t = 0 iff gamma_{t-1}, else bo_{t-1} + 1).
    pub blackout_down: u64,
    /// Some row of H y_t <= h is violated (beyond [`summary::VIOLATION_TOLERANCE`]).
    pub violation: bool,
    /// The plant has fallen and no longer moves.
    pub fallen: bool,
}

/// The parts of one closed loop; [`SimConfig::parts`] builds them from names, tests by hand.
pub struct Parts {
    /// The simulated plant; its `model()` is the design model used for checks and reports.
    pub plant: Box<dyn Plant>,
    /// The remote controller.
    pub controller: Box<dyn Controller>,
    /// The smart actuator.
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

/// One closed loop in progress.
pub struct Engine {
    parts: Parts,
    t: u64,
    period: f64,
    last_downlink: Downlink,
    gamma_prev: bool,
    bo_up: u64,
    bo_down: u64,
    r_cache: Option<(Vec<f64>, Vec<f64>)>,
    stats: summary::StatsAccumulator,
    initial: Option<StepRecord>,
    log: Option<log::SimLog>,
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl Engine {
    /// Starts a loop at its initial condition (step 0).
    pub fn new(mut parts: Parts) -> Result<Self, SimError> {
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
            return Err(SimError::Internal(format!(
                "actuator starts at {:?}, the initial condition says u0 = {:?}",
                parts.actuator.current(),
                parts.u0
            )));
        }
        let period = model.period;
        let x0 = DVector::from_column_slice(&parts.x0);
        parts.plant.reset(&x0);
        // Row 0 of a trace belongs to step 0; the flags are overridden by the known x_0, u_0.
        let _ = parts.uplink.next();
        let _ = parts.downlink.next();

        let r_final = parts.reference.at_step(parts.steps, period);
        let settle_from = parts.reference.settles_from_step(period);
        let mut stats = summary::StatsAccumulator::new(
            parts.seed,
            model.h_rhs.as_slice(),
            model.p(),
            r_final,
            settle_from,
            period,
        );
        let u0 = DVector::from_column_slice(&parts.u0);
        let y0 = parts.plant.constrained_output(&u0);
        let excess = model.excess(&y0);
        let mut rec = StepRecord {
            t: 0,
            time: 0.0,
            r: parts.reference.at_step(0, period),
            x: parts.x0.clone(),
            x_meas: parts.x0.clone(),
            u: parts.u0.clone(),
            y: y0.as_slice().to_vec(),
            tracked: (&model.c_out * &x0).as_slice().to_vec(),
            sent: Sent::Nothing,
            theta: true,
            gamma: true,
            blackout_up: 0,
            blackout_down: 0,
            violation: false,
            fallen: parts.plant.fallen(),
        };
        rec.violation = stats.observe(&rec, excess.as_slice());
        // u_0 is applied during step 0 like any input: x_1 = f(x_0, u_0, w_0), as on the
        // daemons' lock-step plant (and as the controllers' predictions from step 0 assume).
        let w0 = parts.disturbance.draw();
        if !parts.plant.fallen() {
            parts.plant.step(&u0, &w0);
        }
        let last_downlink = Downlink {
            step: 0,
            x: parts.x0.clone(),
            u: parts.u0.clone(),
            s: Vec::new(),
        };
        Ok(Engine {
            parts,
            t: 0,
            period,
            last_downlink,
            gamma_prev: true,
            bo_up: 0,
            bo_down: 0,
            r_cache: None,
            stats,
            initial: Some(rec),
            log: None,
        })
    }

    /// Logs every step from now on (call before the first step).
    pub fn attach_log(&mut self, log: log::SimLog) {
        log.start(&self.last_downlink);
        self.log = Some(log);
    }

    /// The design model of the plant.
    pub fn model(&self) -> &LinearModel {
        self.parts.plant.model()
    }

    /// The record of step 0; `None` once taken.
    pub fn take_initial(&mut self) -> Option<StepRecord> {
        self.initial.take()
    }

    /// The step most recently simulated (0 before the first call to [`Engine::step`]).
    pub fn t(&self) -> u64 {
        self.t
    }

    fn controller_reference(&mut self, r: &[f64]) -> Vec<f64> {
        // r_t is piecewise constant: map it only when it changes.
        if let Some((raw, mapped)) = &self.r_cache
            && raw.as_slice() == r
        {
            return mapped.clone();
        }
        let mapped = self.parts.reference_map.apply(r);
        self.r_cache = Some((r.to_vec(), mapped.clone()));
        mapped
    }

    /// Simulates the next step; `Ok(None)` when the run is over.
    pub fn step(&mut self) -> Result<Option<StepRecord>, SimError> {
        if self.t >= self.parts.steps {
            return Ok(None);
        }
        let t = self.t + 1;
        let period = self.period;
        let r = self.parts.reference.at_step(t, period);
        let rc = self.controller_reference(&r);

        // (a) controller, from the downlink packet of t-1 if it arrived.
        let bo_down = if self.gamma_prev { 0 } else { self.bo_down + 1 };
        let packet = self.gamma_prev.then_some(&self.last_downlink);
        let solve_start = self.log.as_ref().map(|_| std::time::Instant::now());
        let command = self.parts.controller.compute(t, packet, &rc);
        let solve_us = solve_start.map_or(0.0, |s| s.elapsed().as_secs_f64() * 1e6);
        let handed = self.log.as_ref().and(packet.cloned());
        let sent = match &command {
            Command::Empty => Sent::Empty,
            Command::Input(v) => Sent::Input(v.clone()),
            Command::Sequence { q, inputs } => Sent::Sequence {
                q: *q,
                inputs: inputs.clone(),
            },
        };

        // (b) uplink, then the actuator with the state measured before it applies.
        let theta = self.parts.uplink.next();
        let bo_up = if theta { 0 } else { self.bo_up + 1 };
        let x_true = self.parts.plant.state();
        let x_meas = self.parts.plant.measure();
        let uplink = Uplink { step: t, command };
        let u = self
            .parts
            .actuator
            .apply(t, theta.then_some(&uplink), x_meas.as_slice());
        let m = self.parts.plant.model().m();
        if u.len() != m || !finite(&u) {
            return Err(SimError::Internal(format!(
                "actuator returned {u:?} at step {t}, expected {m} finite numbers"
            )));
        }
        let u_vec = DVector::from_column_slice(&u);

        // (c) constraints from the true state.
        let y = self.parts.plant.constrained_output(&u_vec);
        let model = self.parts.plant.model();
        let excess = model.excess(&y);
        let tracked = (&model.c_out * &x_true).as_slice().to_vec();
        let bw_rows = model.bw.nrows();

        // (d) downlink.
        self.last_downlink = Downlink {
            step: t,
            x: x_meas.as_slice().to_vec(),
            u: u.clone(),
            s: self.parts.actuator.status(),
        };
        let gamma = self.parts.downlink.next();

        // (e) disturbance and plant; the draw happens even when fallen to keep streams aligned.
        let w = self.parts.disturbance.draw();
        debug_assert_eq!(w.len(), bw_rows);
        let fallen = self.parts.plant.fallen();
        if !fallen {
            self.parts.plant.step(&u_vec, &w);
        }

        let mut rec = StepRecord {
            t,
            time: t as f64 * period,
            r,
            x: x_true.as_slice().to_vec(),
            x_meas: x_meas.as_slice().to_vec(),
            u,
            y: y.as_slice().to_vec(),
            tracked,
            sent,
            theta,
            gamma,
            blackout_up: bo_up,
            blackout_down: bo_down,
            violation: false,
            fallen,
        };
        rec.violation = self.stats.observe(&rec, excess.as_slice());
        if let Some(l) = &self.log {
            l.step(log::StepLog {
                t,
                handed: handed.as_ref(),
                r: &rc,
                command: &uplink.command,
                solve_us,
                uplink: theta.then_some(&uplink),
                x: &rec.x,
                x_meas: &rec.x_meas,
                u: &rec.u,
                s: &self.last_downlink.s,
                y: &rec.y,
                max_excess: excess.max(),
                violation: rec.violation,
                gamma,
                fallen,
            });
        }
        self.t = t;
        self.gamma_prev = gamma;
        self.bo_up = bo_up;
        self.bo_down = bo_down;
        Ok(Some(rec))
    }

    /// Runs to the end; with `keep`, returns every record (step 0 first).
    pub fn run(mut self, keep: bool) -> Result<(RunStats, Vec<StepRecord>), SimError> {
        let mut records = Vec::new();
        if keep {
            records.reserve(self.parts.steps as usize + 1);
            records.extend(self.take_initial());
        }
        while let Some(rec) = self.step()? {
            if keep {
                records.push(rec);
            }
        }
        if let Some(log) = self.log.take() {
            let path = log.path().display().to_string();
            log.finish().map_err(|e| SimError::Log {
                path,
                reason: e.to_string(),
            })?;
        }
        Ok((self.finish(), records))
    }

    /// The statistics of the steps simulated so far.
    pub fn finish(self) -> RunStats {
        let rejected = self.parts.actuator.rejected();
        self.stats.finish(rejected)
    }
}

/// A closed-loop experiment described by names and specs, as on the command line.
#[derive(Debug, Clone)]
pub struct SimConfig {
    /// Builtin plant name.
    pub plant: String,
    /// Controller name (see [`controllers::NAMES`]).
    pub controller: String,
    /// Desired reference in tracked-output units.
    pub reference: Reference,
    /// Uplink channel.
    pub uplink: ChannelSpec,
    /// Downlink channel.
    pub downlink: ChannelSpec,
    /// Simulated time in seconds (rounded to whole steps).
    pub duration: f64,
    /// Sampling period in seconds; `None` = the plant's own.
    pub period: Option<f64>,
    /// Seed of run 0.
    pub seed: u64,
    /// Disturbance mode.
    pub disturbance: DisturbanceMode,
    /// Controller tuning.
    pub options: ControllerOptions,
    /// Initial state; `None` = at rest.
    pub x0: Option<Vec<f64>>,
    /// Initial input; `None` = zero.
    pub u0: Option<Vec<f64>>,
    /// Write the first run as an MCAP log here (`safeloop replay` checks it).
    pub log: Option<std::path::PathBuf>,
}

impl SimConfig {
    /// A configuration with the defaults of `safeloop sim`.
    pub fn new(plant: &str, controller: &str, reference: Reference, channel: ChannelSpec) -> Self {
        SimConfig {
            plant: plant.to_string(),
            controller: controller.to_string(),
            reference,
            uplink: channel.clone(),
            downlink: channel,
            duration: 6.0,
            period: None,
            seed: 1,
            disturbance: DisturbanceMode::None,
            options: ControllerOptions::default(),
            x0: None,
            u0: None,
            log: None,
        }
    }

    /// The controller as a daemon's `[controller]` section would name it (what a replay of a
    /// simulated run rebuilds it from).
    pub fn controller_section(&self) -> daemon::controller::ControllerSection {
        let o = &self.options;
        let plant = if plant::file::is_model_file(&self.plant) {
            let p = std::path::Path::new(&self.plant);
            std::path::absolute(p)
                .unwrap_or_else(|_| p.to_path_buf())
                .display()
                .to_string()
        } else {
            self.plant.clone()
        };
        daemon::controller::ControllerSection {
            name: self.controller.clone(),
            plant,
            reference: self.reference.to_string(),
            max_blackout: Some(o.max_blackout),
            epsilon: Some(o.epsilon),
            exact_blackouts: Some(o.exact_blackouts),
            horizon: Some(o.horizon),
            terminal: Some(
                match o.terminal {
                    governor::mpc::Terminal::Moas => "moas",
                    governor::mpc::Terminal::SteadyState | governor::mpc::Terminal::None => {
                        "steady-state"
                    }
                }
                .to_string(),
            ),
            tau: Some(o.tau),
            margin: Some(o.margin),
        }
    }
}

/// The seeds of one run. The channels use the run seed itself (netem separates the links by
/// stream), so `safeloop sim --seed S` sees the same arrivals as any other tool seeded with S.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunSeeds {
    /// Both arrival processes.
    pub channel: u64,
    /// The disturbance source.
    pub disturbance: u64,
    /// The plant (sensor noise).
    pub plant: u64,
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl RunSeeds {
    /// Derives the seeds of a run from its seed.
    pub fn from_seed(seed: u64) -> Self {
        RunSeeds {
            channel: seed,
            disturbance: splitmix(seed ^ 0x6469_7374_7572_6221), // "disturb!"
            plant: splitmix(seed ^ 0x706c_616e_7473_6e73),       // "plantsns"
        }
    }
}

fn row_description(model: &LinearModel, row: usize) -> String {
    let h = model.h.row(row);
    let nz: Vec<usize> = (0..h.len()).filter(|&j| h[j] != 0.0).collect();
    let rhs = model.h_rhs[row];
    match nz.as_slice() {
        [j] => {
            let name = &model.output_names[*j];
            let bound = rhs / h[*j];
            if h[*j] > 0.0 {
                format!("{name} <= {bound}")
            } else {
                format!("{name} >= {bound}")
            }
        }
        _ => format!("row {row} of H y <= h"),
    }
}

/// Per constrained output, the interval implied by the axis-aligned rows of H y <= h.
pub fn output_limits(model: &LinearModel) -> Vec<(Option<f64>, Option<f64>)> {
    let mut limits = vec![(None, None); model.p()];
    for row in 0..model.q() {
        let h = model.h.row(row);
        let nz: Vec<usize> = (0..h.len()).filter(|&j| h[j] != 0.0).collect();
        if let [j] = nz.as_slice() {
            let bound = model.h_rhs[row] / h[*j];
            let (lo, hi): &mut (Option<f64>, Option<f64>) = &mut limits[*j];
            if h[*j] > 0.0 {
                *hi = Some(hi.map_or(bound, |b: f64| b.min(bound)));
            } else {
                *lo = Some(lo.map_or(bound, |b: f64| b.max(bound)));
            }
        }
    }
    limits
}

/// The plant loop a controller family runs on.
pub fn plant_loop(family: Family) -> Loop {
    match family {
        Family::ReferenceGovernor => Loop::PreStabilized,
        Family::Mpc => Loop::OpenLoop,
    }
}

impl SimConfig {
    fn check(&self) -> Result<(), SimError> {
        if !(self.duration.is_finite() && self.duration > 0.0) {
            return Err(SimError::Param {
                field: "duration",
                reason: format!(
                    "{} is not a positive finite number of seconds",
                    self.duration
                ),
            });
        }
        if let Some(p) = self.period
            && !(p.is_finite() && p > 0.0)
        {
            return Err(SimError::Param {
                field: "period",
                reason: format!("{p} is not a positive finite number of seconds"),
            });
        }
        if !(self.options.epsilon.is_finite() && self.options.epsilon >= 0.0) {
            return Err(SimError::Param {
                field: "epsilon",
                reason: format!("{} is not a finite number >= 0", self.options.epsilon),
            });
        }
        Ok(())
    }

    /// Builds the parts of the run with seed `seed`, and the loop's description.
    pub fn parts(&self, seed: u64) -> Result<(Parts, LoopInfo), SimError> {
        self.check()?;
        let seeds = RunSeeds::from_seed(seed);
        let family = controllers::family(&self.controller)?;
        let plant =
            plant::builtin::plant(&self.plant, plant_loop(family), self.period, seeds.plant)
                .map_err(|error| SimError::Plant {
                    name: self.plant.clone(),
                    error,
                })?;
        let model = plant.model().clone();
        let period = model.period;
        let steps_f = (self.duration / period).round();
        if !(1.0..=1e9).contains(&steps_f) {
            return Err(SimError::Param {
                field: "duration",
                reason: format!(
                    "{} s is {steps_f} steps of {period} s; expected 1 to 1e9 steps",
                    self.duration
                ),
            });
        }
        let steps = steps_f as u64;
        let x0 = self.x0.clone().unwrap_or_else(|| vec![0.0; model.n()]);
        let u0 = self.u0.clone().unwrap_or_else(|| vec![0.0; model.m()]);
        let initial = Downlink {
            step: 0,
            x: x0.clone(),
            u: u0.clone(),
            s: Vec::new(),
        };

        let channel = |link: Link, spec: &ChannelSpec| {
            spec.build(link, seeds.channel, period)
                .map_err(|error| SimError::Channel {
                    link,
                    spec: spec.to_string(),
                    error,
                })
        };
        let uplink = channel(Link::Uplink, &self.uplink)?;
        let downlink = channel(Link::Downlink, &self.downlink)?;
        // Designed last: a governor design can take a while, bad input should fail first.
        let (controller, actuator) =
            controllers::build(&self.controller, &model, &initial, &self.options)?;

        let reference_map =
            ReferenceMap::for_family(family, &model).map_err(|reason| SimError::Reference {
                spec: self.reference.to_string(),
                reason,
            })?;
        let info = LoopInfo {
            plant: self.plant.clone(),
            controller: self.controller.clone(),
            uplink: self.uplink.to_string(),
            downlink: self.downlink.to_string(),
            reference: self.reference.to_string(),
            disturbance: self.disturbance.to_string(),
            period_s: period,
            steps,
            output_names: model.output_names.clone(),
            output_limits: output_limits(&model),
            constraints: (0..model.q()).map(|i| row_description(&model, i)).collect(),
            tracked_dim: model.c_out.nrows(),
        };
        let parts = Parts {
            disturbance: Disturbance::new(self.disturbance, model.bw.clone(), seeds.disturbance),
            plant,
            controller,
            actuator,
            uplink,
            downlink,
            reference: self.reference.clone(),
            reference_map,
            x0,
            u0,
            steps,
            seed,
        };
        Ok((parts, info))
    }

    /// Runs the loop once with seed `seed`; with `keep`, returns every record.
    pub fn run_one(
        &self,
        seed: u64,
        keep: bool,
    ) -> Result<(LoopInfo, RunStats, Vec<StepRecord>), SimError> {
        let (parts, info) = self.parts(seed)?;
        let mut engine = Engine::new(parts)?;
        let log_path = self.log.as_ref().filter(|_| keep);
        if let Some(path) = log_path {
            let model = engine.model().clone();
            let spec = controllers::actuator_spec(&self.controller, &model, &self.options)?;
            let description = format!(
                "safeloop sim --plant {} --controller {} --reference {} --uplink {} --downlink {} --seed {seed}",
                self.plant, self.controller, self.reference, self.uplink, self.downlink
            );
            let log = log::SimLog::create(
                path,
                &self.controller_section(),
                model.period,
                &spec,
                &description,
            )
            .map_err(|e| SimError::Log {
                path: path.display().to_string(),
                reason: e.to_string(),
            })?;
            engine.attach_log(log);
        }
        let (stats, records) = engine.run(keep)?;
        Ok((info, stats, records))
    }
}

/// The outcome of [`run_batch`].
#[derive(Debug, Clone)]
pub struct Batch {
    /// Description of the loop.
    pub info: LoopInfo,
    /// Aggregate over runs.
    pub summary: Summary,
    /// Per-run statistics, in seed order.
    pub runs: Vec<RunStats>,
    /// Every step of the first run.
    pub first: Vec<StepRecord>,
}

/// Runs seeds `cfg.seed .. cfg.seed + runs` in parallel; `on_run_done` is called once per run
/// (from worker threads), e.g. to advance a progress bar.
pub fn run_batch(
    cfg: &SimConfig,
    runs: usize,
    on_run_done: &(dyn Fn() + Sync),
) -> Result<Batch, SimError> {
    if runs == 0 {
        return Err(SimError::Param {
            field: "runs",
            reason: "must be at least 1".into(),
        });
    }
    let results: Vec<(LoopInfo, RunStats, Vec<StepRecord>)> = (0..runs as u64)
        .into_par_iter()
        .map(|k| {
            let out = cfg.run_one(cfg.seed.wrapping_add(k), k == 0);
            on_run_done();
            out
        })
        .collect::<Result<_, _>>()?;
    let mut results = results.into_iter();
    let (info, first_stats, first) = results
        .next()
        .ok_or_else(|| SimError::Internal("no run".into()))?;
    let mut stats = vec![first_stats];
    stats.extend(results.map(|(_, s, _)| s));
    let summary = Summary::new(&info, cfg.seed, &stats);
    Ok(Batch {
        info,
        summary,
        runs: stats,
        first,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_and_rows_are_read_from_axis_aligned_constraints() {
        let model = plant::builtin::model("segway", Loop::PreStabilized, None).unwrap();
        assert_eq!(
            output_limits(&model),
            vec![(Some(-0.1), Some(0.1)), (Some(-11.0), Some(11.0))]
        );
        assert_eq!(row_description(&model, 0), "tilt [rad] <= 0.1");
        assert_eq!(row_description(&model, 3), "motor voltage [V] >= -11");

        let mut skew = model.clone();
        skew.h[(0, 1)] = 1.0;
        assert_eq!(row_description(&skew, 0), "row 0 of H y <= h");
        assert_eq!(output_limits(&skew)[0], (Some(-0.1), None));
    }

    #[test]
    fn run_seeds_are_distinct_streams() {
        let a = RunSeeds::from_seed(1);
        let b = RunSeeds::from_seed(2);
        assert_eq!(a.channel, 1);
        assert_ne!(a.disturbance, a.plant);
        assert_ne!(a.disturbance, b.disturbance);
        assert_ne!(a.plant, b.plant);
    }
}
