//! `safeloop sim --log RUN.mcap`: the simulated run written with the same channels the daemons
//! write, so `safeloop replay` checks a simulation exactly as it checks a daemon run.

use std::path::Path;

use actuator::ActuatorSpec;
use daemon::background::Background;
use daemon::log::{
    ActuatorTick, Arrival, ControllerStep, Existing, LogError, LogOptions, PlantState, RunLog,
    RunMeta, SessionStart,
};
use sim::config::{ControllerSection, META_PERIOD, META_SECTION, META_SPEC};
use sim::{SIM_SESSION, StepDetail, StepSink};
use wire::{Command, Downlink};

/// A run log fed by the engine at every step.
pub struct SimLog {
    bg: Background,
    period_ns: f64,
    /// Wall-clock log time of step 0, ns since the UNIX epoch.
    epoch_ns: u64,
    path: std::path::PathBuf,
}

impl SimLog {
    /// Creates the file; `section` and `spec` let a replay rebuild the controller and actuator.
    /// Step 0 is logged at `epoch_ns` (wall clock); an existing file is refused unless
    /// `overwrite`.
    pub fn create(
        path: &Path,
        section: &ControllerSection,
        period_s: f64,
        spec: &ActuatorSpec,
        description: &str,
        epoch_ns: u64,
        overwrite: bool,
    ) -> Result<Self, LogError> {
        let options = LogOptions {
            existing: if overwrite {
                Existing::Overwrite
            } else {
                Existing::Refuse
            },
            ..LogOptions::default()
        };
        let meta = RunMeta::new("sim")
            .with("description", description)
            .with("controller", section.name.name())
            .with("plant", &section.plant)
            .with(
                META_SECTION,
                serde_json::to_string(section).unwrap_or_default(),
            )
            .with(META_PERIOD, format!("{period_s:?}"))
            .with(META_SPEC, serde_json::to_string(spec).unwrap_or_default())
            .with("version", env!("CARGO_PKG_VERSION"))
            .with("epoch_ns", epoch_ns.to_string());
        Ok(SimLog {
            bg: Background::spawn(RunLog::create_with(path, &meta, options)?)?,
            period_ns: period_s * 1e9,
            epoch_ns,
            path: path.to_path_buf(),
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The log time of step `t`: the run's wall-clock start plus t periods, so that Foxglove
    /// shows the date the run was made, not 1970.
    fn time(&self, t: u64) -> u64 {
        self.epoch_ns
            .saturating_add((t as f64 * self.period_ns) as u64)
    }

    /// The initial condition, known to both sides.
    pub fn start(&self, initial: &Downlink) {
        for topic in ["/controller/session", "/actuator/session"] {
            self.bg.write(
                topic,
                self.epoch_ns,
                SessionStart {
                    session: SIM_SESSION,
                    initial: initial.clone(),
                },
            );
        }
    }

    /// One step.
    pub fn step(&self, d: &StepDetail<'_>) {
        let rec = d.record;
        let at = self.time(rec.t);
        self.bg.write(
            "/controller/step",
            at,
            ControllerStep {
                step: rec.t,
                downlink: d.handed.cloned(),
                r: d.r.to_vec(),
                command: d.command.clone(),
                solve_us: d.solve_us,
                sent: true,
                feasible: !matches!(d.command, Command::Empty),
            },
        );
        self.bg.write(
            "/link/uplink",
            at,
            Arrival {
                step: rec.t,
                arrived: d.uplink.is_some(),
            },
        );
        self.bg.write(
            "/actuator/tick",
            at,
            ActuatorTick {
                step: rec.t,
                lateness_us: 0.0,
                x: rec.x_meas.clone(),
                uplink: d.uplink.cloned(),
                u: rec.u.clone(),
                s: d.s.to_vec(),
                big_theta: ActuatorTick::theta_of(rec.t, d.s),
                plant_ok: true,
            },
        );
        self.bg.write(
            "/plant/state",
            at,
            PlantState {
                step: rec.t,
                time: (at - self.epoch_ns) as f64 * 1e-9,
                x: rec.x.clone(),
                x_meas: rec.x_meas.clone(),
                u: rec.u.clone(),
                y: rec.y.clone(),
                violation: rec.violation,
                max_excess: d.max_excess,
                fallen: rec.fallen,
            },
        );
        self.bg.write(
            "/link/downlink",
            at,
            Arrival {
                step: rec.t,
                arrived: rec.gamma,
            },
        );
    }

    /// Writes everything and closes the file.
    pub fn finish(self) -> Result<(), LogError> {
        self.bg.finish()
    }
}

impl StepSink for SimLog {
    fn start(&mut self, initial: &Downlink) {
        SimLog::start(self, initial);
    }

    fn step(&mut self, detail: &StepDetail<'_>) {
        SimLog::step(self, detail);
    }

    fn finish(self: Box<Self>) -> Result<(), String> {
        let path = self.path.display().to_string();
        SimLog::finish(*self).map_err(|e| format!("{path}: {e}"))
    }
}
