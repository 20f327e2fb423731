//! What every builtin plant shares: the thesis period of 10 ms, the per-step bounds scaled from
//! it, and the choice between the pre-stabilized and the open-loop model.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::PlantError;

/// Whether the model includes the local stabilizing loop u = -K x + Nr v.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Loop {
    /// Input v of the inner loop u = -K x + Nr v (what the Reference Governor needs).
    PreStabilized,
    /// Raw plant input u (what MPC for Tracking works with).
    OpenLoop,
}

/// The period at which the thesis gives both plants.
pub const THESIS_PERIOD: f64 = 0.01;

/// Inner-loop gains (K, Nr) of u = -K x + Nr v: K is m x n, Nr is m x m.
pub type InnerLoop = (DMatrix<f64>, DMatrix<f64>);

/// The period `period` asks for (default: the thesis period), checked positive and finite.
pub(crate) fn resolve_period(name: &str, period: Option<f64>) -> Result<f64, PlantError> {
    let t = period.unwrap_or(THESIS_PERIOD);
    if !(t.is_finite() && t > 0.0) {
        return Err(PlantError::Invalid {
            model: name.into(),
            field: "period".into(),
            reason: format!("{t} is not a positive finite number of seconds"),
        });
    }
    Ok(t)
}

/// Whether `t` is the thesis period, at which the printed matrices hold as they are.
pub(crate) fn is_thesis_period(t: f64) -> bool {
    (t - THESIS_PERIOD).abs() <= 1e-12
}

/// Scales a per-step disturbance bound given at 10 ms to period `t`.
///
/// The disturbance stands for model and linearization error, i.e. an unmodelled
/// continuous-time effect integrated over one period, so its per-step bound grows linearly
/// with T: the accumulated worst case per second stays the same at every period.
pub(crate) fn scale_bw(bw: &[f64], t: f64) -> DMatrix<f64> {
    DMatrix::from_iterator(bw.len(), 1, bw.iter().map(|v| v * t / THESIS_PERIOD))
}
