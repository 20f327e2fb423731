//! The two systems of thesis 6.6, each two identical decoupled subsystems observed by one
//! position sensor each: two drones (double integrators, T = 0.1 s) and two Segways (the
//! linearized inverted pendulum [[0, 1], [g/l, 0]] with l = 0.25 m, discretized with
//! T = 0.01 s). Q = 0.1 I as in the thesis; the thesis gives no measurement noise, so R is the
//! caller's.

use nalgebra::DMatrix;

use crate::error::{EstimationError, check_positive};
use crate::kalman::MultiSensorSystem;

/// Gravitational acceleration (m/s^2) of the Segway model.
pub const G: f64 = 9.81;
/// Pendulum length l (m) of the Segway model.
pub const SEGWAY_LENGTH: f64 = 0.25;
/// Sampling period of the Segway model (s).
pub const SEGWAY_PERIOD: f64 = 0.01;
/// Sampling period of the drone model (s).
pub const DRONE_PERIOD: f64 = 0.1;

/// The 6.6 systems by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Example {
    /// Two drones: A_i = [[1, T], [0, 1]].
    TwoDrones,
    /// Two Segways: A_i = expm([[0, 1], [g/l, 0]] T).
    TwoSegways,
}

impl std::str::FromStr for Example {
    type Err = EstimationError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "two-drones" => Ok(Example::TwoDrones),
            "two-segways" => Ok(Example::TwoSegways),
            other => Err(EstimationError::parameter(
                "system",
                format!("`{other}`: expected `two-drones` or `two-segways`"),
            )),
        }
    }
}

impl Example {
    /// One subsystem's state matrix.
    pub fn subsystem(self) -> DMatrix<f64> {
        match self {
            Example::TwoDrones => DMatrix::from_row_slice(2, 2, &[1.0, DRONE_PERIOD, 0.0, 1.0]),
            Example::TwoSegways => segway_discrete(SEGWAY_LENGTH, SEGWAY_PERIOD),
        }
    }

    /// The coupled-free system of two subsystems, sensor i measuring subsystem i's position
    /// with noise variance `r`.
    pub fn system(self, r: f64) -> Result<MultiSensorSystem, EstimationError> {
        self.system_with(0.1, r)
    }

    /// The same with process noise Q = q I instead of the thesis' 0.1 I.
    pub fn system_with(self, q: f64, r: f64) -> Result<MultiSensorSystem, EstimationError> {
        check_positive("q", q)?;
        check_positive("r", r)?;
        decoupled(&[self.subsystem(), self.subsystem()], q, r)
    }
}

/// expm([[0, 1], [w^2, 0]] T) with w^2 = g/l: [[cosh wT, sinh(wT)/w], [w sinh wT, cosh wT]].
pub fn segway_discrete(length: f64, period: f64) -> DMatrix<f64> {
    let w = (G / length).sqrt();
    let (ch, sh) = ((w * period).cosh(), (w * period).sinh());
    DMatrix::from_row_slice(2, 2, &[ch, sh / w, w * sh, ch])
}

/// Block-diagonal A of the subsystems, Q = q I, sensor i reading the first state of block i
/// with noise variance r.
pub fn decoupled(
    blocks: &[DMatrix<f64>],
    q: f64,
    r: f64,
) -> Result<MultiSensorSystem, EstimationError> {
    let n: usize = blocks.iter().map(|b| b.nrows()).sum();
    let mut a = DMatrix::zeros(n, n);
    let mut cs = Vec::with_capacity(blocks.len());
    let mut at = 0;
    for b in blocks {
        let k = b.nrows();
        a.view_mut((at, at), (k, k)).copy_from(b);
        let mut c = DMatrix::zeros(1, n);
        c[(0, at)] = 1.0;
        cs.push(c);
        at += k;
    }
    let rs = vec![DMatrix::from_element(1, 1, r); blocks.len()];
    MultiSensorSystem::new(a, DMatrix::identity(n, n) * q, cs, rs)
}
