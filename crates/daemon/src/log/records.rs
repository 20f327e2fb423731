//! The records the daemons log, one type per topic.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use wire::{Command, Downlink, RejectCounters, Uplink};

use super::Record;
use super::repr::command_repr::LoggedCommand;
use super::repr::uplink_repr::LoggedUplink;
use super::repr::{command_repr, uplink_repr};
use super::schemas::{
    DownlinkSchema, FOXGLOVE_LOG, LatenessSchema, RejectCountersSchema, derived_record,
};
use crate::ticker::LatenessSummary;

/// Severity of a [`LogEvent`], numbered as `foxglove.LogLevel` (0 = UNKNOWN is not written).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(into = "u8", try_from = "u8")]
pub enum Level {
    /// Diagnostics for developers.
    Debug = 1,
    /// Normal operation (started, connected, finished).
    Info = 2,
    /// Something to look at (a blackout, a missed deadline burst); flushed at once.
    Warning = 3,
    /// The run is degraded (plant link lost, fallback engaged); flushed at once.
    Error = 4,
    /// The daemon stops; flushed at once.
    Fatal = 5,
}

impl From<Level> for u8 {
    fn from(level: Level) -> u8 {
        level as u8
    }
}

impl TryFrom<u8> for Level {
    type Error = String;

    fn try_from(n: u8) -> Result<Self, String> {
        Ok(match n {
            1 => Level::Debug,
            2 => Level::Info,
            3 => Level::Warning,
            4 => Level::Error,
            5 => Level::Fatal,
            _ => return Err(format!("log level {n} is not 1..=5")),
        })
    }
}

/// A point in time as `foxglove.Log` writes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Timestamp {
    /// Whole seconds since the UNIX epoch.
    pub sec: u64,
    /// Nanoseconds within the second, 0..=999_999_999.
    pub nsec: u32,
}

impl Timestamp {
    /// From nanoseconds since the UNIX epoch.
    pub fn from_ns(ns: u64) -> Self {
        Self {
            sec: ns / 1_000_000_000,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }

    /// Nanoseconds since the UNIX epoch (saturating).
    pub fn as_ns(&self) -> u64 {
        self.sec
            .saturating_mul(1_000_000_000)
            .saturating_add(u64::from(self.nsec))
    }
}

/// An event on [`EVENTS_TOPIC`](super::EVENTS_TOPIC), in the standard `foxglove.Log` schema
/// (the Log panel).
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct LogEvent {
    /// When it happened.
    pub timestamp: Timestamp,
    /// Severity.
    pub level: Level,
    /// What happened.
    pub message: String,
    /// The process that logged it (the run's role).
    pub name: String,
    /// The source file of the call.
    pub file: String,
    /// The source line of the call.
    pub line: u32,
}

impl Record for LogEvent {
    const SCHEMA_NAME: &'static str = "foxglove.Log";
    fn json_schema() -> &'static str {
        FOXGLOVE_LOG
    }
}

/// The plant's step as the plant process saw it (topic `/plant/state`).
#[derive(Serialize, Deserialize, JsonSchema, Debug, Clone, PartialEq)]
pub struct PlantState {
    /// Step index.
    pub step: u64,
    /// Simulated time, `step * period`, in seconds.
    pub time: f64,
    /// True state: violations are judged on it, never on a measurement.
    pub x: Vec<f64>,
    /// Measured state, as handed to the actuator.
    pub x_meas: Vec<f64>,
    /// Input applied during the step.
    pub u: Vec<f64>,
    /// Constrained output y = C x + D u.
    pub y: Vec<f64>,
    /// Whether some row of H y <= h is violated.
    pub violation: bool,
    /// max over rows of (H y - h): negative inside the constraints.
    pub max_excess: f64,
    /// The nonlinear Segway fell (tilt past pi/2) and stopped.
    pub fallen: bool,
}

derived_record!(PlantState, "safeloop.PlantState");

/// The actuator's step (topic `/actuator/tick`).
#[derive(Serialize, Deserialize, JsonSchema, Debug, Clone, PartialEq)]
pub struct ActuatorTick {
    /// Step index.
    pub step: u64,
    /// How late the ticker woke for this step.
    pub lateness_us: f64,
    /// Measured state handed to the actuator.
    pub x: Vec<f64>,
    /// The uplink packet accepted for this step, if any (absent from the JSON when none).
    #[serde(default, skip_serializing_if = "Option::is_none", with = "uplink_repr")]
    #[schemars(with = "LoggedUplink")]
    pub uplink: Option<Uplink>,
    /// Input applied.
    pub u: Vec<f64>,
    /// Actuator status s_t sent on the downlink.
    pub s: Vec<f64>,
    /// Θ_t of thesis (4.20) for the sequence actuators: the sequence that arrived at this step
    /// was taken (s_t = t); absent for the Reference Governor's actuators, which have no s_t.
    #[serde(default, rename = "Theta", skip_serializing_if = "Option::is_none")]
    #[schemars(with = "bool")]
    pub big_theta: Option<bool>,
    /// The plant process answered in time.
    pub plant_ok: bool,
}

derived_record!(ActuatorTick, "safeloop.ActuatorTick");

impl ActuatorTick {
    /// Θ_t from the status s_t the actuator reports after `step`: by (4.21), s_t = t exactly
    /// when Θ_t = 1 (s_{t-1} < t). `None` when the actuator has no s_t.
    pub fn theta_of(step: u64, s: &[f64]) -> Option<bool> {
        s.first().map(|&st| st == step as f64)
    }
}

/// The controller's step (topic `/controller/step`).
#[derive(Serialize, Deserialize, JsonSchema, Debug, Clone, PartialEq)]
pub struct ControllerStep {
    /// The step the command is for.
    pub step: u64,
    /// The newest downlink handed to the controller, if any (absent from the JSON when none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(with = "DownlinkSchema")]
    pub downlink: Option<Downlink>,
    /// Reference.
    pub r: Vec<f64>,
    /// The command computed.
    #[serde(with = "command_repr")]
    #[schemars(with = "LoggedCommand")]
    pub command: Command,
    /// Solver time (us).
    pub solve_us: f64,
    /// The command was sent (in time).
    pub sent: bool,
    /// The optimization problem was feasible.
    pub feasible: bool,
}

derived_record!(ControllerStep, "safeloop.ControllerStep");

/// Whether the packet of a step arrived (topics `/link/uplink`, `/link/downlink`).
#[derive(Serialize, Deserialize, JsonSchema, Debug, Clone, PartialEq)]
pub struct Arrival {
    /// Step index.
    pub step: u64,
    /// theta_t (uplink) or gamma_t (downlink).
    pub arrived: bool,
}

derived_record!(Arrival, "safeloop.Arrival");

/// The receive filter's counters (topics `/actuator/rejections`, `/controller/rejections`).
#[derive(Serialize, Deserialize, JsonSchema, Debug, Clone, PartialEq)]
pub struct Rejections {
    /// Accepted and rejected datagrams by reason (flattened into this object in the JSON).
    #[serde(flatten)]
    #[schemars(with = "RejectCountersSchema")]
    pub counters: RejectCounters,
    /// Datagrams dropped because a queue was full.
    pub overflow: u64,
}

derived_record!(Rejections, "safeloop.Rejections");

impl Rejections {
    /// The counters of a receive filter plus the queue overflows.
    pub fn from_counters(counters: &RejectCounters, overflow: u64) -> Self {
        Self {
            counters: *counters,
            overflow,
        }
    }
}

/// The start of a session: the initial condition both sides know (topics
/// `/actuator/session`, `/controller/session`); replay starts a state machine from it.
#[derive(Serialize, Deserialize, JsonSchema, Debug, Clone, PartialEq)]
pub struct SessionStart {
    /// The session id (JSON keeps all 64 bits; Foxglove displays it as a float).
    pub session: u64,
    /// The initial downlink (x_0, u_0, s_0) the session starts from.
    #[schemars(with = "DownlinkSchema")]
    pub initial: Downlink,
}

derived_record!(SessionStart, "safeloop.SessionStart");

/// A daemon's ticker lateness so far (topics `/actuator/timing`, `/controller/timing`).
#[derive(Serialize, Deserialize, JsonSchema, Debug, Clone, PartialEq)]
pub struct Timing {
    /// Which daemon.
    pub role: String,
    /// The ticker's summary (flattened into this object in the JSON).
    #[serde(flatten)]
    #[schemars(with = "LatenessSchema")]
    pub lateness: LatenessSummary,
}

derived_record!(Timing, "safeloop.Timing");
