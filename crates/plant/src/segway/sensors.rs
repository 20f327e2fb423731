//! The robot's encoder and IMU models.

use super::params::invalid;
use crate::PlantError;

/// Sensor models of the robot (see the module docs for the chosen values).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorModel {
    /// Encoder counts per wheel revolution; 0 means an ideal (unquantized) encoder.
    pub counts_per_rev: u32,
    /// Standard deviation of the IMU tilt reading (rad).
    pub tilt_noise_std: f64,
    /// Standard deviation of the gyro tilt-rate reading (rad/s).
    pub tilt_rate_noise_std: f64,
}

impl Default for SensorModel {
    fn default() -> Self {
        Self {
            counts_per_rev: 1920,
            tilt_noise_std: 1e-3,
            tilt_rate_noise_std: 1e-3,
        }
    }
}

impl SensorModel {
    /// Exact sensors: no quantization, no noise, true rates.
    pub const IDEAL: SensorModel = SensorModel {
        counts_per_rev: 0,
        tilt_noise_std: 0.0,
        tilt_rate_noise_std: 0.0,
    };

    pub(super) fn validate(&self) -> Result<(), PlantError> {
        for (field, v) in [
            ("tilt_noise_std", self.tilt_noise_std),
            ("tilt_rate_noise_std", self.tilt_rate_noise_std),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(invalid(
                    field,
                    format!("{v} must be non-negative and finite"),
                ));
            }
        }
        Ok(())
    }
}
