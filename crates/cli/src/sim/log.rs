//! `safeloop sim --log RUN.mcap`: the simulated run written with the same channels the daemons
//! write, so `safeloop replay` checks a simulation exactly as it checks a daemon run.

use std::path::Path;

use actuator::ActuatorSpec;
use daemon::background::Background;
use daemon::controller::ControllerSection;
use daemon::log::{
    ActuatorTick, Arrival, ControllerStep, LogError, PlantState, RunLog, RunMeta, SessionStart,
};
use wire::{Command, Downlink, Uplink};

/// The session id a simulated run logs (there is one session, from step 0).
pub const SIM_SESSION: u64 = 1;

/// A run log fed by the engine at every step.
pub struct SimLog {
    bg: Background,
    period_ns: f64,
    path: std::path::PathBuf,
}

/// What the engine hands the log at one step.
pub struct StepLog<'a> {
    /// Step.
    pub t: u64,
    /// The downlink handed to the controller, if gamma_{t-1}.
    pub handed: Option<&'a Downlink>,
    /// The reference handed to the controller.
    pub r: &'a [f64],
    /// The command it returned.
    pub command: &'a Command,
    /// Its computation time, µs.
    pub solve_us: f64,
    /// The uplink the actuator got, if theta_t.
    pub uplink: Option<&'a Uplink>,
    /// The true state.
    pub x: &'a [f64],
    /// The measured state handed to the actuator.
    pub x_meas: &'a [f64],
    /// u_t.
    pub u: &'a [f64],
    /// s_t.
    pub s: &'a [f64],
    /// The true constrained output.
    pub y: &'a [f64],
    /// max_i (H y - h)_i.
    pub max_excess: f64,
    /// Violation beyond tolerance.
    pub violation: bool,
    /// gamma_t.
    pub gamma: bool,
    /// The plant has fallen.
    pub fallen: bool,
}

impl SimLog {
    /// Creates the file; `section` and `spec` let a replay rebuild the controller and actuator.
    pub fn create(
        path: &Path,
        section: &ControllerSection,
        period_s: f64,
        spec: &ActuatorSpec,
        description: &str,
    ) -> Result<Self, LogError> {
        let meta = RunMeta::new("sim")
            .with("description", description)
            .with("controller", &section.name)
            .with("plant", &section.plant)
            .with(
                daemon::controller::META_SECTION,
                serde_json::to_string(section).unwrap_or_default(),
            )
            .with(daemon::controller::META_PERIOD, format!("{period_s:?}"))
            .with(
                daemon::actuator::META_SPEC,
                serde_json::to_string(spec).unwrap_or_default(),
            )
            .with("version", env!("CARGO_PKG_VERSION"));
        Ok(SimLog {
            bg: Background::spawn(RunLog::create(path, &meta)?)?,
            period_ns: period_s * 1e9,
            path: path.to_path_buf(),
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn time(&self, t: u64) -> u64 {
        (t as f64 * self.period_ns) as u64
    }

    /// The initial condition, known to both sides.
    pub fn start(&self, initial: &Downlink) {
        for topic in ["/controller/session", "/actuator/session"] {
            self.bg.write(
                topic,
                0,
                SessionStart {
                    session: SIM_SESSION,
                    initial: initial.clone(),
                },
            );
        }
    }

    /// One step.
    pub fn step(&self, s: StepLog<'_>) {
        let at = self.time(s.t);
        self.bg.write(
            "/controller/step",
            at,
            ControllerStep {
                step: s.t,
                downlink: s.handed.cloned(),
                r: s.r.to_vec(),
                command: s.command.clone(),
                solve_us: s.solve_us,
                sent: true,
                feasible: !matches!(s.command, Command::Empty),
            },
        );
        self.bg.write(
            "/link/uplink",
            at,
            Arrival {
                step: s.t,
                arrived: s.uplink.is_some(),
            },
        );
        self.bg.write(
            "/actuator/tick",
            at,
            ActuatorTick {
                step: s.t,
                lateness_us: 0.0,
                x: s.x_meas.to_vec(),
                uplink: s.uplink.cloned(),
                u: s.u.to_vec(),
                s: s.s.to_vec(),
                plant_ok: true,
            },
        );
        self.bg.write(
            "/plant/state",
            at,
            PlantState {
                step: s.t,
                time: at as f64 * 1e-9,
                x: s.x.to_vec(),
                x_meas: s.x_meas.to_vec(),
                u: s.u.to_vec(),
                y: s.y.to_vec(),
                violation: s.violation,
                max_excess: s.max_excess,
                fallen: s.fallen,
            },
        );
        self.bg.write(
            "/link/downlink",
            at,
            Arrival {
                step: s.t,
                arrived: s.gamma,
            },
        );
    }

    /// Writes everything and closes the file.
    pub fn finish(self) -> Result<(), LogError> {
        self.bg.finish()
    }
}
