//! A log's records of the drawn topics, and how they are placed in time.

use daemon::log::{ActuatorTick, Arrival, ControllerStep, LogContents, LogError, PlantState};

/// The topics [`plot_log`](super::plot_log) draws.
pub const LOG_TOPICS: [&str; 5] = [
    "/plant/state",
    "/actuator/tick",
    "/controller/step",
    "/link/uplink",
    "/link/downlink",
];

/// How a log's records are placed in time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Clock {
    /// `step * period`, from the metadata's `period_s` or `period_ms`.
    Steps { period: f64 },
    /// Log time since the first drawn record (no period, or steps restart: several sessions).
    LogTime { t0_ns: u64 },
}

impl Clock {
    pub(super) fn at(self, step: u64, log_ns: u64) -> f64 {
        match self {
            Clock::Steps { period } => step as f64 * period,
            Clock::LogTime { t0_ns } => log_ns.saturating_sub(t0_ns) as f64 * 1e-9,
        }
    }

    /// The duration a held value lasts after its last sample.
    pub(super) fn hold(self) -> Option<f64> {
        match self {
            Clock::Steps { period } => Some(period),
            Clock::LogTime { .. } => None,
        }
    }

    pub(super) fn axis(self) -> &'static str {
        match self {
            Clock::Steps { .. } => "time [s] (step x period)",
            Clock::LogTime { .. } => "log time [s] since the first record",
        }
    }
}

/// The design model a log names, its loop, and the controller family when known.
pub(super) type DesignModel = (plant::LinearModel, plant::Loop, Option<governor::Family>);

/// The sampling period named by a log's metadata.
pub(super) fn meta_period(meta: &daemon::log::RunMeta) -> Option<f64> {
    let parse = |key: &str| {
        meta.get(key)
            .and_then(|v| v.trim().parse::<f64>().ok())
            .filter(|p| p.is_finite() && *p > 0.0)
    };
    parse("period_s").or_else(|| parse("period_ms").map(|ms| ms * 1e-3))
}

/// The design model a log's metadata names, with the controller family when known: `plant`,
/// and the loop from `loop` (plant daemon) or from the family of `controller`.
pub(super) fn meta_model(meta: &daemon::log::RunMeta, period: Option<f64>) -> Option<DesignModel> {
    let family = meta
        .get("controller")
        .and_then(|c| c.parse::<sim::ControllerKind>().ok())
        .map(sim::ControllerKind::family);
    let lp = match meta.get("loop").map(str::trim) {
        Some("pre-stabilized") => plant::Loop::PreStabilized,
        Some("open-loop") => plant::Loop::OpenLoop,
        _ => sim::catalogue::plant_loop(family?),
    };
    let model = plant::builtin::model(meta.get("plant")?, lp, period).ok()?;
    Some((model, lp, family))
}

/// The records of the drawn topics, each with its log time (ns).
pub(super) struct Records {
    /// `/plant/state`.
    pub(super) plant: Vec<(u64, PlantState)>,
    /// `/actuator/tick`.
    pub(super) ticks: Vec<(u64, ActuatorTick)>,
    /// `/controller/step`.
    pub(super) steps: Vec<(u64, ControllerStep)>,
    /// `/link/uplink`.
    pub(super) up: Vec<(u64, Arrival)>,
    /// `/link/downlink`.
    pub(super) down: Vec<(u64, Arrival)>,
}

impl Records {
    /// Decodes the records of [`LOG_TOPICS`].
    pub(super) fn read(contents: &LogContents) -> Result<Self, LogError> {
        Ok(Self {
            plant: contents.records(LOG_TOPICS[0])?,
            ticks: contents.records(LOG_TOPICS[1])?,
            steps: contents.records(LOG_TOPICS[2])?,
            up: contents.records(LOG_TOPICS[3])?,
            down: contents.records(LOG_TOPICS[4])?,
        })
    }

    /// `step * period` when the period is known and the steps only increase on every topic,
    /// else the log time since the first record.
    pub(super) fn clock(&self, period: Option<f64>) -> Clock {
        fn monotone(steps: impl Iterator<Item = u64>) -> bool {
            let mut prev = 0;
            for k in steps {
                if k < prev {
                    return false;
                }
                prev = k;
            }
            true
        }
        let steps_monotone = monotone(self.plant.iter().map(|(_, r)| r.step))
            && monotone(self.ticks.iter().map(|(_, r)| r.step))
            && monotone(self.steps.iter().map(|(_, r)| r.step))
            && monotone(self.up.iter().map(|(_, r)| r.step))
            && monotone(self.down.iter().map(|(_, r)| r.step));
        match period {
            Some(period) if steps_monotone => Clock::Steps { period },
            _ => Clock::LogTime {
                t0_ns: self
                    .plant
                    .iter()
                    .map(|r| r.0)
                    .chain(self.ticks.iter().map(|r| r.0))
                    .chain(self.steps.iter().map(|r| r.0))
                    .chain(self.up.iter().map(|r| r.0))
                    .chain(self.down.iter().map(|r| r.0))
                    .min()
                    .unwrap_or(0),
            },
        }
    }

    /// The downlinks the controller was handed, placed at the step they were measured.
    pub(super) fn received(&self, clock: Clock) -> Vec<(f64, &wire::Downlink)> {
        self.steps
            .iter()
            .filter_map(|(ns, s)| {
                s.downlink.as_ref().map(|d| {
                    let t = match clock {
                        Clock::Steps { .. } => clock.at(d.step, 0),
                        Clock::LogTime { .. } => clock.at(0, *ns),
                    };
                    (t, d)
                })
            })
            .collect()
    }
}
