//! Which smart actuator to run, as a configuration file or the controller registry names it.

use serde::{Deserialize, Serialize};

use crate::monitor::{self, MonitorSet, MonitorSpec};
use crate::{
    ActuatorError, Integrator, MpcActuator, SequenceBuffer, SmartActuator, TubeActuator,
    ZeroOrderHold,
};

/// A smart actuator by kind, with the parameters its law needs (`kind = "zero-order-hold"`, ...).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ActuatorSpec {
    /// Zero-order hold (eq. 3.20), for Reference Reset and the event-based RG.
    ZeroOrderHold {
        /// The admissibility monitor (absent: none, and the daemon warns).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        monitor: Option<MonitorSpec>,
    },
    /// Integrator (eq. 3.21), for Additive Update.
    Integrator {
        /// The admissibility monitor (absent: none, and the daemon warns).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        monitor: Option<MonitorSpec>,
    },
    /// MPC sequence buffer with mismatch detection and the auxiliary law (sec. 4.4).
    Mpc {
        /// Terminal gain K, one row per input (u = ū + K (x - x̄)); it must be the gain the
        /// remote MPC was designed with.
        gain: Vec<Vec<f64>>,
        /// The admissibility monitor (absent: none, and the daemon warns).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        monitor: Option<MonitorSpec>,
    },
    /// The Networked MPC baseline's buffer: applies the sequence, holds its last entry.
    SequenceBuffer {},
    /// The tube actuator of `mpc-tracking-robust`: the `mpc` law on a nominal state it
    /// carries, plus the ancillary feedback on the deviation from it.
    Tube {
        /// Terminal gain K (m rows of n), as for `mpc`.
        gain: Vec<Vec<f64>>,
        /// Ancillary gain K_a (m rows of n): u = v + K_a (x - z).
        ancillary: Vec<Vec<f64>>,
        /// Nominal A (n rows of n): z+ = A z + B v.
        a: Vec<Vec<f64>>,
        /// Nominal B (n rows of m).
        b: Vec<Vec<f64>>,
        /// The admissibility monitor: the tightened design's set with its deviation rows
        /// (absent: none, and the daemon warns).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        monitor: Option<MonitorSpec>,
    },
}

impl ActuatorSpec {
    /// The kind as written in a configuration file.
    pub fn kind(&self) -> &'static str {
        match self {
            ActuatorSpec::ZeroOrderHold { .. } => "zero-order-hold",
            ActuatorSpec::Integrator { .. } => "integrator",
            ActuatorSpec::Mpc { .. } => "mpc",
            ActuatorSpec::SequenceBuffer {} => "sequence-buffer",
            ActuatorSpec::Tube { .. } => "tube",
        }
    }

    /// The `monitor` entry as written (`None` when absent or for a kind without one).
    pub fn monitor(&self) -> Option<&MonitorSpec> {
        match self {
            ActuatorSpec::ZeroOrderHold { monitor }
            | ActuatorSpec::Integrator { monitor }
            | ActuatorSpec::Mpc { monitor, .. }
            | ActuatorSpec::Tube { monitor, .. } => monitor.as_ref(),
            ActuatorSpec::SequenceBuffer {} => None,
        }
    }

    /// The same spec with its monitor set to `set` (`None`: off, written as `monitor = false`).
    /// The sequence buffer of the Networked MPC baseline has no monitor and stays as it is.
    pub fn with_monitor(mut self, set: Option<MonitorSet>) -> Self {
        let entry = Some(match set {
            Some(s) => MonitorSpec::Set(Box::new(s)),
            None => MonitorSpec::Switch(false),
        });
        match &mut self {
            ActuatorSpec::ZeroOrderHold { monitor }
            | ActuatorSpec::Integrator { monitor }
            | ActuatorSpec::Mpc { monitor, .. }
            | ActuatorSpec::Tube { monitor, .. } => *monitor = entry,
            ActuatorSpec::SequenceBuffer {} => {}
        }
        self
    }

    /// Whether the built actuator checks commands (a set is given and not switched off).
    pub fn monitored(&self) -> bool {
        matches!(self.monitor(), Some(MonitorSpec::Set(_)))
    }

    /// The actuator, started at step 0 with measured state `x0` and applied input `u0`
    /// (with its monitor when the spec gives one).
    pub fn build(&self, x0: &[f64], u0: Vec<f64>) -> Result<Box<dyn SmartActuator>, ActuatorError> {
        let mon = monitor::from_spec(self.monitor())?;
        Ok(match self {
            ActuatorSpec::ZeroOrderHold { .. } => Box::new(ZeroOrderHold::monitored(u0, mon)?),
            ActuatorSpec::Integrator { .. } => Box::new(Integrator::monitored(u0, mon)?),
            ActuatorSpec::Mpc { gain, .. } => {
                Box::new(MpcActuator::monitored(gain.clone(), x0, u0, mon)?)
            }
            ActuatorSpec::SequenceBuffer {} => Box::new(SequenceBuffer::new(u0)?),
            ActuatorSpec::Tube {
                gain,
                ancillary,
                a,
                b,
                ..
            } => Box::new(TubeActuator::monitored(
                gain.clone(),
                ancillary.clone(),
                a.clone(),
                b.clone(),
                x0,
                u0,
                mon,
            )?),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_forms_round_trip_and_unknown_fields_are_refused() {
        #[derive(Deserialize)]
        struct W {
            actuator: ActuatorSpec,
        }
        let w: W = toml::from_str("[actuator]\nkind = \"mpc\"\ngain = [[1.0, 2.0]]\n").unwrap();
        assert_eq!(
            w.actuator,
            ActuatorSpec::Mpc {
                gain: vec![vec![1.0, 2.0]],
                monitor: None,
            }
        );
        let w: W = toml::from_str("[actuator]\nkind = \"zero-order-hold\"\n").unwrap();
        assert_eq!(w.actuator.kind(), "zero-order-hold");
        let err = toml::from_str::<W>("[actuator]\nkind = \"integrator\"\ngain = 1\n")
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("gain"), "{err}");
        let err = toml::from_str::<W>("[actuator]\nkind = \"magic\"\n")
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("magic"), "{err}");
        let w: W = toml::from_str("[actuator]\nkind = \"integrator\"\nmonitor = false\n").unwrap();
        assert_eq!(w.actuator.monitor(), Some(&MonitorSpec::Switch(false)));
        assert!(!w.actuator.monitored());
        assert!(
            ActuatorSpec::ZeroOrderHold {
                monitor: Some(MonitorSpec::Switch(true))
            }
            .build(&[0.0], vec![0.0])
            .is_err()
        );
    }

    #[test]
    fn the_tube_kind_takes_a_monitor_like_the_others() {
        #[derive(Deserialize)]
        struct W {
            actuator: ActuatorSpec,
        }
        let text = "[actuator]\nkind = \"tube\"\ngain = [[0.0]]\nancillary = [[0.0]]\na = [[1.0]]\nb = [[1.0]]\n";
        let w: W = toml::from_str(text).unwrap();
        assert!(w.actuator.monitor().is_none());
        let off = w.actuator.clone().with_monitor(None);
        assert_eq!(off.monitor(), Some(&MonitorSpec::Switch(false)));
        assert!(off.build(&[0.0], vec![0.0]).is_ok());
        let w: W = toml::from_str(&format!("{text}monitor = true\n")).unwrap();
        assert!(w.actuator.build(&[0.0], vec![0.0]).is_err());
    }

    #[test]
    fn built_actuators_start_at_u0_and_check_dimensions() {
        let a = ActuatorSpec::Integrator { monitor: None }
            .build(&[0.0, 0.0], vec![0.5])
            .unwrap();
        assert_eq!(a.current(), &[0.5]);
        let bad = ActuatorSpec::Mpc {
            gain: vec![vec![1.0]],
            monitor: None,
        };
        assert!(bad.build(&[0.0, 0.0], vec![0.0]).is_err());
    }
}
