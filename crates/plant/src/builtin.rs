//! The builtin plants: the Segway of thesis A.2 (linear and nonlinear) and the double
//! integrator of sec. 3.7, each pre-stabilized (for the Reference Governor) or open loop (for
//! MPC), at the thesis period of 10 ms or re-sampled to another period.

use nalgebra::{Complex, DMatrix, DVector};

use crate::PlantError;
use crate::lqr::{nominal_tracking_gain, place, prestabilize};
use crate::model::{LinearModel, LinearPlant, Plant};
use crate::segway::linear::segway_model;
use crate::segway::{NonlinearSegway, SegwayParams, SensorModel};
use crate::thesis::{is_thesis_period, resolve_period, scale_bw};

pub use crate::segway::linear::{
    SEGWAY_A_OL, SEGWAY_B_OL, SEGWAY_BW, SEGWAY_K, SEGWAY_NR, SEGWAY_Q, SEGWAY_R,
    SEGWAY_WHEEL_RADIUS, segway_inner_loop, segway_nonlinear_inner_loop,
    segway_nonlinear_open_loop, segway_open_loop,
};
pub use crate::thesis::{InnerLoop, Loop, THESIS_PERIOD};

/// Names accepted by [`model`], [`plant`] and [`inner_loop`].
pub const NAMES: &[&str] = &["segway", "segway-nonlinear", "double-integrator"];

/// Sec. 3.7 disturbance bound on the position at 10 ms (|w1| <= 0.05, w2 = 0).
pub const DOUBLE_INTEGRATOR_BW: [f64; 2] = [0.05, 0.0];

/// A user model file (`*.toml`, see [`crate::file`]); `--period` must agree with its period.
fn from_file(path: &str, period: Option<f64>) -> Result<LinearModel, PlantError> {
    let m = crate::file::read(std::path::Path::new(path))?;
    if let Some(t) = period
        && (t - m.period).abs() > 1e-12 * m.period
    {
        return Err(PlantError::Invalid {
            model: m.name,
            field: "period".into(),
            reason: format!(
                "the file is sampled at {} s, --period asks for {t} s (re-sample the file instead)",
                m.period
            ),
        });
    }
    Ok(m)
}

fn unknown(name: &str) -> PlantError {
    PlantError::UnknownPlant {
        name: name.into(),
        known: NAMES.iter().map(|s| s.to_string()).collect(),
    }
}

/// Double-integrator (A_ol, B_ol) at period `t` (exact ZOH of a unit mass).
pub fn double_integrator_open_loop(t: f64) -> (DMatrix<f64>, DMatrix<f64>) {
    (
        DMatrix::from_row_slice(2, 2, &[1.0, t, 0.0, 1.0]),
        DMatrix::from_row_slice(2, 1, &[t * t / 2.0, t]),
    )
}

/// Closed-loop poles of the double integrator at period `t`: ±0.5i at 10 ms (sec. 3.7), and
/// at other periods the poles z = e^{sT} of the same continuous-time closed loop.
pub fn double_integrator_poles(t: f64) -> [Complex<f64>; 2] {
    if is_thesis_period(t) {
        return [Complex::new(0.0, 0.5), Complex::new(0.0, -0.5)];
    }
    let ratio = t / THESIS_PERIOD;
    let z = Complex::from_polar(0.5f64.powf(ratio), std::f64::consts::FRAC_PI_2 * ratio);
    [z, z.conj()]
}

/// Double-integrator inner loop (K 1x2 by pole placement, Nr for unit DC gain to position).
pub fn double_integrator_inner_loop(t: f64) -> Result<InnerLoop, PlantError> {
    let t = resolve_period("double-integrator", Some(t))?;
    let (a, b) = double_integrator_open_loop(t);
    let k = place(&a, &b, &double_integrator_poles(t))?;
    let pos = DMatrix::from_row_slice(1, 2, &[1.0, 0.0]);
    let nr = nominal_tracking_gain(&a, &b, &k, &pos)?;
    Ok((k, nr))
}

/// The inner loop (K, Nr) of a builtin plant at `period` (default 10 ms), for documentation
/// and plots; `None` for a plant without one.
pub fn inner_loop(name: &str, period: Option<f64>) -> Result<Option<InnerLoop>, PlantError> {
    match name {
        "segway" => Ok(Some(segway_inner_loop(resolve_period(name, period)?)?)),
        "segway-nonlinear" => Ok(Some(segway_nonlinear_inner_loop(resolve_period(
            name, period,
        )?)?)),
        "double-integrator" => Ok(Some(double_integrator_inner_loop(resolve_period(
            name, period,
        )?)?)),
        _ => Err(unknown(name)),
    }
}

fn double_integrator_model(lp: Loop, t: f64) -> Result<LinearModel, PlantError> {
    let (a_ol, b_ol) = double_integrator_open_loop(t);
    let (a, b) = match lp {
        Loop::PreStabilized => {
            let (k, nr) = double_integrator_inner_loop(t)?;
            prestabilize(&a_ol, &b_ol, &k, &nr)?
        }
        Loop::OpenLoop => (a_ol, b_ol),
    };
    let model = LinearModel {
        name: "double-integrator".into(),
        a,
        b,
        c: DMatrix::from_row_slice(1, 2, &[0.0, 1.0]),
        d: DMatrix::zeros(1, 1),
        h: DMatrix::from_row_slice(2, 1, &[1.0, -1.0]),
        h_rhs: DVector::from_row_slice(&[10.0, 10.0]),
        bw: scale_bw(&DOUBLE_INTEGRATOR_BW, t),
        period: t,
        c_out: DMatrix::from_row_slice(1, 2, &[1.0, 0.0]),
        output_names: vec!["velocity [m/s]".into()],
        state_names: vec!["position [m]".into(), "velocity [m/s]".into()],
    };
    model.validate()?;
    Ok(model)
}

/// The linear design model of a builtin plant at `period` (default 10 ms, the thesis period).
/// `segway-nonlinear` gives the robot's own linearization (see [`segway_nonlinear_open_loop`]),
/// which is what its controllers use.
pub fn model(name: &str, lp: Loop, period: Option<f64>) -> Result<LinearModel, PlantError> {
    if crate::file::is_model_file(name) {
        return from_file(name, period);
    }
    match name {
        "segway" => segway_model(lp, resolve_period(name, period)?, false),
        "segway-nonlinear" => segway_model(lp, resolve_period(name, period)?, true),
        "double-integrator" => double_integrator_model(lp, resolve_period(name, period)?),
        _ => Err(unknown(name)),
    }
}

/// The simulated plant, at rest at the origin. Linear plants are exact and noise free;
/// `segway-nonlinear` is [`NonlinearSegway`] with [`SegwayParams::A2`] and the default sensors,
/// whose noise is seeded by `seed`.
pub fn plant(
    name: &str,
    lp: Loop,
    period: Option<f64>,
    seed: u64,
) -> Result<Box<dyn Plant>, PlantError> {
    if crate::file::is_model_file(name) {
        let m = from_file(name, period)?;
        let x0 = DVector::zeros(m.n());
        return Ok(Box::new(LinearPlant::new(m, x0)));
    }
    match name {
        "segway" | "double-integrator" => {
            let m = model(name, lp, period)?;
            let x0 = DVector::zeros(m.n());
            Ok(Box::new(LinearPlant::new(m, x0)))
        }
        "segway-nonlinear" => Ok(Box::new(NonlinearSegway::new(
            SegwayParams::A2,
            SensorModel::default(),
            lp,
            Some(resolve_period(name, period)?),
            seed,
        )?)),
        _ => Err(unknown(name)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lqr::{dlqr, eigen, spectral_radius};

    fn v(x: &[f64]) -> DVector<f64> {
        DVector::from_row_slice(x)
    }

    #[test]
    fn segway_open_loop_unstable_eigenvalue() {
        let m = model("segway", Loop::OpenLoop, None).unwrap();
        let ev = eigen(&m.a).unwrap();
        let unstable: Vec<_> = ev.iter().filter(|e| e.norm() > 1.0 + 1e-9).collect();
        assert_eq!(unstable.len(), 1, "{ev:?}");
        assert!(unstable[0].im.abs() < 1e-12);
        assert!((unstable[0].re - 1.0741).abs() < 1e-4, "{}", unstable[0]);
    }

    #[test]
    fn segway_prestabilized_is_schur_stable() {
        for period in [0.01, 0.005, 0.001, 0.02] {
            let m = model("segway", Loop::PreStabilized, Some(period)).unwrap();
            let rho = spectral_radius(&m.a).unwrap();
            println!("T={period}: spectral radius {rho}");
            assert!(rho < 1.0, "T={period}: {rho}");
        }
        // Printed K at 10 ms: ~0.9737 (computed independently with the same data).
        let rho = spectral_radius(&model("segway", Loop::PreStabilized, None).unwrap().a).unwrap();
        assert!((rho - 0.97372).abs() < 1e-4, "{rho}");
    }

    #[test]
    fn segway_tracks_wheel_angle_with_unit_gain() {
        for period in [0.01, 0.005] {
            let m = model("segway", Loop::PreStabilized, Some(period)).unwrap();
            let x = m.equilibrium(&v(&[1.0])).unwrap();
            assert!((x[0] - 1.0).abs() < 1e-9, "T={period}: {x}");
            assert!(x.rows(1, 3).amax() < 1e-9);
            let g = m.tracking_gain().unwrap();
            assert!((g[(0, 0)] - 0.034).abs() < 1e-10, "{g}");
            let u = m.reference_to_input(&v(&[1.0])).unwrap();
            assert!((u[0] - 1.0 / 0.034).abs() < 1e-7, "{u}");
            // Independently: simulate the loop until it settles.
            let mut p = LinearPlant::new(m.clone(), DVector::zeros(4));
            for _ in 0..(30.0 / period) as usize {
                p.step(&v(&[2.0]), &DVector::zeros(4));
            }
            assert!(
                (p.state()[0] - 2.0).abs() < 1e-6,
                "T={period}: {}",
                p.state()
            );
        }
        // At 10 ms nominal tracking reproduces the printed Nr.
        let (a, b) = segway_open_loop(0.01).unwrap();
        let k = DMatrix::from_row_slice(1, 4, &SEGWAY_K);
        let wheel = DMatrix::from_row_slice(1, 4, &[1.0, 0.0, 0.0, 0.0]);
        let nr = nominal_tracking_gain(&a, &b, &k, &wheel).unwrap();
        assert!((nr[(0, 0)] - SEGWAY_NR).abs() < 1e-9, "{nr}");
    }

    #[test]
    fn segway_prestabilized_structure() {
        let m = model("segway", Loop::PreStabilized, None).unwrap();
        let mut p = LinearPlant::new(m.clone(), v(&[0.1, 0.02, -0.3, 0.4]));
        let x = p.state();
        let y = p.constrained_output(&v(&[0.7]));
        let kx: f64 = SEGWAY_K.iter().zip(x.iter()).map(|(k, x)| k * x).sum();
        assert_eq!(y[0], 0.02);
        assert!((y[1] - (-kx + SEGWAY_NR * 0.7)).abs() < 1e-12);
        assert_eq!(m.h_rhs, v(&[0.1, 0.1, 11.0, 11.0]));
        assert_eq!(m.bw, DMatrix::from_column_slice(4, 1, &SEGWAY_BW));
        p.step(&v(&[0.0]), &DVector::zeros(4));

        let ol = model("segway", Loop::OpenLoop, None).unwrap();
        assert_eq!(ol.a, DMatrix::from_fn(4, 4, |i, j| SEGWAY_A_OL[i][j]));
        assert_eq!(ol.output(&x, &v(&[3.0])), v(&[0.02, 3.0]));
        // The disturbance bound per second is the same at every period.
        let m5 = model("segway", Loop::PreStabilized, Some(0.005)).unwrap();
        assert!((&m5.bw * 2.0 - &m.bw).amax() < 1e-15);
        // The nonlinear plant's design model is its own linearization with its own inner loop.
        let nl = plant("segway-nonlinear", Loop::PreStabilized, Some(0.005), 0).unwrap();
        let (a_lin, b_lin) = segway_nonlinear_open_loop(0.005).unwrap();
        let (k, nr) = segway_nonlinear_inner_loop(0.005).unwrap();
        let (a_cl, _) = prestabilize(&a_lin, &b_lin, &k, &nr).unwrap();
        assert_eq!(nl.model().a, a_cl);
        assert!(crate::lqr::spectral_radius(&a_cl).unwrap() < 1.0);
    }

    #[test]
    fn segway_dlqr_gains() {
        let (a, b) = segway_open_loop(0.01).unwrap();
        let q = DMatrix::from_diagonal(&DVector::from_column_slice(&SEGWAY_Q));
        let k10 = dlqr(&a, &b, &q, &DMatrix::from_element(1, 1, SEGWAY_R)).unwrap();
        let (k5, nr5) = segway_inner_loop(0.005).unwrap();
        println!("dlqr K at 10 ms: {k10}printed K: {SEGWAY_K:?}\nK at 5 ms: {k5}Nr at 5 ms: {nr5}");
        // The value quoted in the SEGWAY_K docs.
        let want = [-2.8900, -58.5970, -1.7713, -6.4839];
        for (j, w) in want.iter().enumerate() {
            assert!((k10[(0, j)] - w).abs() < 1e-3, "{k10}");
        }
        assert!((nr5[(0, 0)] - k5[(0, 0)]).abs() < 1e-9);
    }

    #[test]
    fn double_integrator_poles_at_half_i() {
        let m = model("double-integrator", Loop::PreStabilized, None).unwrap();
        let mut ev = eigen(&m.a).unwrap();
        ev.sort_by(|a, b| a.im.total_cmp(&b.im));
        assert!((ev[0] - Complex::new(0.0, -0.5)).norm() < 1e-12, "{ev:?}");
        assert!((ev[1] - Complex::new(0.0, 0.5)).norm() < 1e-12, "{ev:?}");
        let (k, nr) = inner_loop("double-integrator", None).unwrap().unwrap();
        assert!((k[(0, 0)] - 12500.0).abs() < 1e-6 && (k[(0, 1)] - 137.5).abs() < 1e-9);
        assert!((nr[(0, 0)] - 12500.0).abs() < 1e-6);
        let x = m.equilibrium(&v(&[1.0])).unwrap();
        assert!((x[0] - 1.0).abs() < 1e-9 && x[1].abs() < 1e-9);
        // At 5 ms the poles of the same continuous closed loop: two 5 ms steps have the
        // spectrum of one 10 ms step.
        let m5 = model("double-integrator", Loop::PreStabilized, Some(0.005)).unwrap();
        for e in eigen(&(&m5.a * &m5.a)).unwrap() {
            assert!(e.re.abs() < 1e-9 && (e.im.abs() - 0.5).abs() < 1e-9, "{e}");
        }
        for e in eigen(&m5.a).unwrap() {
            assert!(
                (e.re - 0.5).abs() < 1e-9 && (e.im.abs() - 0.5).abs() < 1e-9,
                "{e}"
            );
        }
        let ol = model("double-integrator", Loop::OpenLoop, None).unwrap();
        assert_eq!(ol.a, DMatrix::from_row_slice(2, 2, &[1.0, 0.01, 0.0, 1.0]));
        assert_eq!(ol.h_rhs, v(&[10.0, 10.0]));
        assert_eq!(ol.bw, DMatrix::from_column_slice(2, 1, &[0.05, 0.0]));
    }

    #[test]
    fn every_builtin_validates() {
        for name in NAMES {
            for lp in [Loop::PreStabilized, Loop::OpenLoop] {
                for period in [None, Some(0.01), Some(0.005), Some(0.001), Some(0.02)] {
                    let m = model(name, lp, period).unwrap();
                    m.validate().unwrap();
                    let p = plant(name, lp, period, 1).unwrap();
                    p.model().validate().unwrap();
                    assert_eq!(p.model().period, period.unwrap_or(0.01));
                    assert!(inner_loop(name, period).unwrap().is_some());
                }
            }
        }
    }

    #[test]
    fn unknown_name_lists_valid_names() {
        let check = |err: PlantError| {
            let msg = err.to_string();
            assert!(msg.contains("`segwy`"), "{msg}");
            for n in NAMES {
                assert!(msg.contains(n), "{msg}");
            }
        };
        check(model("segwy", Loop::OpenLoop, None).unwrap_err());
        check(plant("segwy", Loop::OpenLoop, None, 0).err().unwrap());
        check(inner_loop("segwy", None).unwrap_err());
    }

    #[test]
    fn bad_period_is_rejected() {
        for t in [0.0, -0.005, f64::NAN, f64::INFINITY] {
            for name in NAMES {
                let msg = model(name, Loop::PreStabilized, Some(t))
                    .unwrap_err()
                    .to_string();
                assert!(msg.contains("period") && msg.contains(name), "{msg}");
                assert!(plant(name, Loop::OpenLoop, Some(t), 0).is_err());
            }
        }
    }
}
