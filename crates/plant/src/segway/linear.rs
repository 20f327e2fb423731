//! The Segway's linear design models: the printed A.2 matrices and gains, re-sampled to other
//! periods, and the nonlinear robot's own linearization used by `segway-nonlinear`.

use nalgebra::{DMatrix, DVector};

use super::params::SegwayParams;
use crate::PlantError;
use crate::discretize::resample;
use crate::lqr::{dlqr, nominal_tracking_gain, prestabilize};
use crate::model::LinearModel;
use crate::thesis::{InnerLoop, Loop, THESIS_PERIOD, is_thesis_period, resolve_period, scale_bw};

/// A.2 open-loop state matrix at 10 ms, state (wheel angle, tilt, wheel rate, tilt rate).
pub const SEGWAY_A_OL: [[f64; 4]; 4] = [
    [1.0, 0.0022, 0.0098, 0.0001],
    [0.0, 1.0027, 0.0001, 0.0099],
    [0.0, 0.4345, 0.9624, 0.0359],
    [0.0, 0.5488, 0.0198, 0.9801],
];

/// A.2 open-loop input matrix at 10 ms (input: motor voltage).
pub const SEGWAY_B_OL: [f64; 4] = [0.0002, -0.001, 0.0472, -0.0317];

/// A.2 printed state feedback at 10 ms, u = -K x + Nr v.
///
/// `dlqr` with the A.2 weights on the printed A_ol, B_ol gives
/// K = [-2.8900 -58.5970 -1.7713 -6.4839], not the printed one; on the consistent (unrounded)
/// linearization of [`SegwayParams::A2`] it gives K = [-2.8927 -75.7304 -2.1380 -8.4451],
/// closer. The gap comes mostly from B_ol(2) = -0.001, about six times what the ZOH sampling
/// of any mechanical model gives (~ -1.6e-4, the input enters through the accelerations
/// only), which looks like a misprint; with a weight of 1000 on the tilt the gain is very
/// sensitive to it. We keep the printed K at 10 ms because the thesis results use it.
pub const SEGWAY_K: [f64; 4] = [-2.8747, -83.6534, -2.1875, -8.8631];

/// A.2 printed feedforward gain (nominal tracking of the wheel angle: Nr = K_1).
pub const SEGWAY_NR: f64 = -2.8747;

/// A.2 LQR weights: Q = diag(100, 1000, 1, 1), R = 10.
pub const SEGWAY_Q: [f64; 4] = [100.0, 1000.0, 1.0, 1.0];

/// A.2 LQR input weight.
pub const SEGWAY_R: f64 = 10.0;

/// Wheel radius (m) (A.2): the tracked output is the travelled distance R θ.
pub const SEGWAY_WHEEL_RADIUS: f64 = 0.034;

/// A.2 disturbance generator at 10 ms.
pub const SEGWAY_BW: [f64; 4] = [0.01, 0.001, 0.0, 0.0];

/// Segway (A_ol, B_ol) at period `t`: the printed A.2 matrices, re-sampled when t != 10 ms.
pub fn segway_open_loop(t: f64) -> Result<(DMatrix<f64>, DMatrix<f64>), PlantError> {
    let t = resolve_period("segway", Some(t))?;
    let a = DMatrix::from_fn(4, 4, |i, j| SEGWAY_A_OL[i][j]);
    let b = DMatrix::from_column_slice(4, 1, &SEGWAY_B_OL);
    if is_thesis_period(t) {
        Ok((a, b))
    } else {
        resample(&a, &b, THESIS_PERIOD, t)
    }
}

/// Segway inner loop (K 1x4, Nr 1x1) at period `t`: the printed A.2 gains at 10 ms, otherwise
/// a dlqr with the A.2 weights on the re-sampled model and nominal tracking of the wheel angle.
pub fn segway_inner_loop(t: f64) -> Result<InnerLoop, PlantError> {
    let t = resolve_period("segway", Some(t))?;
    if is_thesis_period(t) {
        return Ok((
            DMatrix::from_row_slice(1, 4, &SEGWAY_K),
            DMatrix::from_element(1, 1, SEGWAY_NR),
        ));
    }
    let (a, b) = segway_open_loop(t)?;
    let q = DMatrix::from_diagonal(&DVector::from_column_slice(&SEGWAY_Q));
    let r = DMatrix::from_element(1, 1, SEGWAY_R);
    let k = dlqr(&a, &b, &q, &r)?;
    let wheel = DMatrix::from_row_slice(1, 4, &[1.0, 0.0, 0.0, 0.0]);
    let nr = nominal_tracking_gain(&a, &b, &k, &wheel)?;
    Ok((k, nr))
}

/// The nonlinear robot's own linearization at upright, ZOH-sampled at `t`: the design model of
/// `segway-nonlinear`. It matches A.2 within 0.13% on every entry above 0.01, but not on the
/// small ones, among them B_ol(2) = -0.001 as printed vs -1.6e-4 here (most likely a misprint:
/// physically it is about T²/2 times the tilt-acceleration entry). With the high tilt gain of
/// the inner loop that entry decides the closed-loop tilt response, so a governor designed on
/// the printed matrices mispredicts the nonlinear robot's tilt by ~30% and violates its limit
/// even on a perfect channel; designing on the robot's own linearization removes that.
pub fn segway_nonlinear_open_loop(t: f64) -> Result<(DMatrix<f64>, DMatrix<f64>), PlantError> {
    let t = resolve_period("segway-nonlinear", Some(t))?;
    SegwayParams::A2.linearize_discrete(t)
}

/// Inner loop of `segway-nonlinear` at period `t`: dlqr with the A.2 weights on its own
/// linearization (at 10 ms: K = [-2.89, -75.7, -2.14, -8.45], close to the printed gains).
pub fn segway_nonlinear_inner_loop(t: f64) -> Result<InnerLoop, PlantError> {
    let (a, b) = segway_nonlinear_open_loop(t)?;
    let q = DMatrix::from_diagonal(&DVector::from_column_slice(&SEGWAY_Q));
    let r = DMatrix::from_element(1, 1, SEGWAY_R);
    let k = dlqr(&a, &b, &q, &r)?;
    let wheel = DMatrix::from_row_slice(1, 4, &[1.0, 0.0, 0.0, 0.0]);
    let nr = nominal_tracking_gain(&a, &b, &k, &wheel)?;
    Ok((k, nr))
}

/// The linear model of `segway` (printed A.2) or `segway-nonlinear` (the robot's own
/// linearization) at period `t`, with or without the inner loop.
pub(crate) fn segway_model(lp: Loop, t: f64, nonlinear: bool) -> Result<LinearModel, PlantError> {
    let (a_ol, b_ol) = if nonlinear {
        segway_nonlinear_open_loop(t)?
    } else {
        segway_open_loop(t)?
    };
    let (a, b, c, d) = match lp {
        Loop::PreStabilized => {
            let (k, nr) = if nonlinear {
                segway_nonlinear_inner_loop(t)?
            } else {
                segway_inner_loop(t)?
            };
            let (a, b) = prestabilize(&a_ol, &b_ol, &k, &nr)?;
            let mut c = DMatrix::<f64>::zeros(2, 4);
            c[(0, 1)] = 1.0;
            c.set_row(1, &(-&k).row(0));
            let d = DMatrix::from_row_slice(2, 1, &[0.0, nr[(0, 0)]]);
            (a, b, c, d)
        }
        Loop::OpenLoop => {
            let mut c = DMatrix::<f64>::zeros(2, 4);
            c[(0, 1)] = 1.0;
            (a_ol, b_ol, c, DMatrix::from_row_slice(2, 1, &[0.0, 1.0]))
        }
    };
    let model = LinearModel {
        name: "segway".into(),
        a,
        b,
        c,
        d,
        h: DMatrix::from_row_slice(4, 2, &[1.0, 0.0, -1.0, 0.0, 0.0, 1.0, 0.0, -1.0]),
        h_rhs: DVector::from_row_slice(&[0.1, 0.1, 11.0, 11.0]),
        bw: scale_bw(&SEGWAY_BW, t),
        period: t,
        c_out: DMatrix::from_row_slice(1, 4, &[SEGWAY_WHEEL_RADIUS, 0.0, 0.0, 0.0]),
        output_names: vec!["tilt [rad]".into(), "motor voltage [V]".into()],
        state_names: vec![
            "wheel angle [rad]".into(),
            "tilt [rad]".into(),
            "wheel rate [rad/s]".into(),
            "tilt rate [rad/s]".into(),
        ],
    };
    model.validate()?;
    Ok(model)
}
