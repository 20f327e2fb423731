//! Nonlinear Segway-like robot (thesis A.2): a wheeled inverted pendulum on two DC gearmotors.
//!
//! The controllers are designed on the linear A.2 model; this plant is what they really face:
//! the full Lagrangian dynamics, encoder quantization, IMU noise, voltage saturation and a
//! robot that can fall over.
//!
//! # Model
//!
//! Generalized coordinates: wheel angle θ (absolute, so the travelled distance is R θ) and
//! body tilt ψ from the vertical, both positive in the direction of travel. State
//! x = (θ, ψ, θ', ψ'), the coordinates of the A.2 design model. With the two wheels and the
//! two motors lumped together (no steering), the Lagrangian gives
//!
//! ```text
//! M11 θ'' + M12(ψ) ψ'' = M R L sin ψ ψ'^2 + τ - b_w θ'
//! M12(ψ) θ'' + M22 ψ'' = M g L sin ψ - τ
//! M11 = (m_w + M) R^2 + J_w + 2 n^2 J_m,  M12 = M R L cos ψ - 2 n^2 J_m,
//! M22 = M L^2 + J_b + 2 n^2 J_m
//! τ = 2 n K_t (u - n K_b (θ' - ψ')) / R_a - 2 b_m (θ' - ψ')
//! ```
//!
//! The motor torque acts between body and wheel, so back-EMF and gear friction see the
//! relative rate θ' - ψ'; armature inductance is neglected (electrical time constant far
//! below the sampling period). The reflected rotor inertia 2 n^2 J_m dominates M R L, which
//! makes M12 negative: that is what gives the wheel row of A.2 its positive tilt coupling.
//!
//! # Parameters ([`SegwayParams::A2`])
//!
//! Calibrated (least squares on the relative errors) so that the linearization at upright,
//! ZOH-sampled at 10 ms, reproduces A_ol and B_ol of A.2; R and n are from A.2/A.4, the body
//! mass, wheel mass and armature resistance were chosen, the rest fitted. Plausible for the
//! robot of figure A.2 but not measured on it.
//!
//! | symbol | field | value | unit | source |
//! |---|---|---|---|---|
//! | R | `wheel_radius` | 0.034 | m | A.2 |
//! | m_w | `wheel_mass` | 0.1 | kg (both wheels) | chosen |
//! | J_w | `wheel_inertia` | 5.78e-5 | kg m² (both, = m_w R²/2) | chosen |
//! | M | `body_mass` | 1.3 | kg | chosen |
//! | L | `com_height` | 0.02929 | m (axle to COM) | fitted |
//! | J_b | `body_inertia` | 2.043e-3 | kg m² (pitch, about the COM) | fitted |
//! | n | `gear_ratio` | 30 | – | A.4 (Pololu 30:1) |
//! | J_m | `rotor_inertia` | 6.864e-6 | kg m² (per motor, motor side) | fitted |
//! | K_t | `torque_constant` | 0.01392 | N m/A | fitted |
//! | K_b | `back_emf_constant` | 0.01392 | V s/rad (= K_t in SI) | fitted |
//! | R_a | `armature_resistance` | 8.0 | Ω (incl. driver) | chosen |
//! | b_m | `gear_friction` | 0.01544 | N m s/rad (per motor, wheel side) | fitted |
//! | b_w | `rolling_friction` | 2.404e-3 | N m s/rad (wheel to ground) | fitted |
//! | g | `gravity` | 9.81 | m/s² | |
//!
//! # Linearization residuals
//!
//! Relative error (linearized-and-sampled minus A.2, over A.2) per entry of [A_ol | B_ol]
//! at T = 10 ms, from the test `linearization_reproduces_a2`; entries of magnitude below
//! 0.01 (marked *) are printed with 4 decimals in A.2, so their rounding alone is up to 50 %.
//! A(0,3) and B(1) differ by more than rounding: the ZOH of a mechanical model gives about
//! T²/2 times the acceleration entry (1.7e-4 and -1.6e-4 here, since the voltage and the tilt
//! rate act through the accelerations only), so the printed 0.0001 and especially -0.001
//! look like misprints (see `builtin::SEGWAY_K`).
//!
//! ```text
//! entry      A.2      model    rel.err
//! A(0,0)  +1.0000  +1.000000  +0.00%
//! A(0,1)  +0.0022  +0.002172  -1.29%*
//! A(0,2)  +0.0098  +0.009810  +0.10%*
//! A(0,3)  +0.0001  +0.000178  +77.58%*
//! B(0)    +0.0002  +0.000239  +19.39%*
//! A(1,1)  +1.0027  +1.002744  +0.00%
//! A(1,2)  +0.0001  +0.000100  +0.06%*
//! A(1,3)  +0.0099  +0.009895  -0.05%*
//! B(1)    -0.0010  -0.000160  -84.01%*
//! A(2,1)  +0.4345  +0.434885  +0.09%
//! A(2,2)  +0.9624  +0.962400  +0.00%
//! A(2,3)  +0.0359  +0.035884  -0.04%
//! B(2)    +0.0472  +0.047258  +0.12%
//! A(3,1)  +0.5488  +0.548314  -0.09%
//! A(3,2)  +0.0198  +0.019817  +0.09%
//! A(3,3)  +0.9801  +0.980127  +0.00%
//! B(3)    -0.0317  -0.031702  +0.01%
//! (A(i,0) = 0 for i > 0 in both.)
//! ```
//!
//! # Sensors
//!
//! - Wheel encoder: the motor encoder reads the wheel angle relative to the body, θ - ψ,
//!   quantized to 1920 counts per wheel revolution (64 counts per motor revolution in 4x
//!   quadrature, times the 30:1 gearbox). The wheel rate is the count difference over the last
//!   period, as a microcontroller computes it. Absolute θ and θ' add the IMU tilt and rate.
//! - IMU (MPU6050 class): tilt with Gaussian noise σ = 1e-3 rad (a complementary filter's
//!   output), tilt rate with σ = 1e-3 rad/s (gyro noise density 0.005 °/s/√Hz over ~100 Hz).
//! - One reading per sample, drawn when the sample begins (at reset and after each step) from a
//!   `ChaCha8Rng` seeded by the plant's seed: the controller's [`Plant::measure`] and the inner
//!   loop see the same reading, and the same seed gives bit-identical readings.
//!
//! # Actuation and falling
//!
//! The motor voltage saturates at ±11 V (battery/driver) and is held over the period; RK4
//! integrates with an internal step of at most 0.5 ms. A tilt beyond π/2 means the body
//! touched the ground: [`Plant::fallen`] becomes true and the state is frozen there.

use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::builtin::{self, Loop};
use crate::model::{LinearModel, Plant};
use crate::{PlantError, discretize};

/// Motor voltage limit (A.2): the driver cannot apply more than ±11 V.
pub const VOLTAGE_LIMIT: f64 = 11.0;

/// Largest RK4 step inside one sampling period.
pub const MAX_INTERNAL_STEP: f64 = 5e-4;

/// Physical parameters of the wheeled inverted pendulum (two wheels and motors lumped).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegwayParams {
    /// Wheel radius R (m).
    pub wheel_radius: f64,
    /// Mass of both wheels m_w (kg).
    pub wheel_mass: f64,
    /// Inertia of both wheels about the axle J_w (kg m²).
    pub wheel_inertia: f64,
    /// Body (chassis, battery, boards, motor stators) mass M (kg).
    pub body_mass: f64,
    /// Distance from the axle to the body centre of mass L (m).
    pub com_height: f64,
    /// Body pitch inertia about its centre of mass J_b (kg m²).
    pub body_inertia: f64,
    /// Gearbox ratio n (motor turns per wheel turn).
    pub gear_ratio: f64,
    /// Rotor inertia of one motor, motor side J_m (kg m²).
    pub rotor_inertia: f64,
    /// Motor torque constant K_t (N m/A).
    pub torque_constant: f64,
    /// Motor back-EMF constant K_b (V s/rad).
    pub back_emf_constant: f64,
    /// Armature resistance R_a (Ω).
    pub armature_resistance: f64,
    /// Viscous gear friction of one motor, wheel side, on the relative rate b_m (N m s/rad).
    pub gear_friction: f64,
    /// Viscous wheel-ground friction on the absolute wheel rate b_w (N m s/rad).
    pub rolling_friction: f64,
    /// Gravitational acceleration g (m/s²).
    pub gravity: f64,
}

impl SegwayParams {
    /// Parameters calibrated to reproduce the A.2 linear model (see the module docs).
    pub const A2: SegwayParams = SegwayParams {
        wheel_radius: 0.034,
        wheel_mass: 0.1,
        wheel_inertia: 0.5 * 0.1 * 0.034 * 0.034,
        body_mass: 1.3,
        com_height: 0.02929,
        body_inertia: 2.043e-3,
        gear_ratio: 30.0,
        rotor_inertia: 6.864e-6,
        torque_constant: 0.01392,
        back_emf_constant: 0.01392,
        armature_resistance: 8.0,
        gear_friction: 0.01544,
        rolling_friction: 2.404e-3,
        gravity: 9.81,
    };

    /// Checks that every parameter is finite and physically meaningful.
    pub fn validate(&self) -> Result<(), PlantError> {
        let positive = [
            ("wheel_radius", self.wheel_radius),
            ("body_mass", self.body_mass),
            ("com_height", self.com_height),
            ("gear_ratio", self.gear_ratio),
            ("torque_constant", self.torque_constant),
            ("back_emf_constant", self.back_emf_constant),
            ("armature_resistance", self.armature_resistance),
            ("gravity", self.gravity),
        ];
        let nonnegative = [
            ("wheel_mass", self.wheel_mass),
            ("wheel_inertia", self.wheel_inertia),
            ("body_inertia", self.body_inertia),
            ("rotor_inertia", self.rotor_inertia),
            ("gear_friction", self.gear_friction),
            ("rolling_friction", self.rolling_friction),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(field, format!("{v} must be positive and finite")));
            }
        }
        for (field, v) in nonnegative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(invalid(
                    field,
                    format!("{v} must be non-negative and finite"),
                ));
            }
        }
        Ok(())
    }

    /// Continuous-time dynamics x' = f(x, u) for x = (θ, ψ, θ', ψ') and motor voltage u.
    pub fn derivative(&self, x: &[f64; 4], u: f64) -> [f64; 4] {
        let p = self;
        let (psi, dth, dpsi) = (x[1], x[2], x[3]);
        let (r, l, m) = (p.wheel_radius, p.com_height, p.body_mass);
        let jr = 2.0 * p.gear_ratio * p.gear_ratio * p.rotor_inertia;
        let m11 = (p.wheel_mass + m) * r * r + p.wheel_inertia + jr;
        let m12 = m * r * l * psi.cos() - jr;
        let m22 = m * l * l + p.body_inertia + jr;
        let rel = dth - dpsi;
        let tau =
            2.0 * p.gear_ratio * p.torque_constant * (u - p.gear_ratio * p.back_emf_constant * rel)
                / p.armature_resistance
                - 2.0 * p.gear_friction * rel;
        let f1 = m * r * l * psi.sin() * dpsi * dpsi + tau - p.rolling_friction * dth;
        let f2 = m * p.gravity * l * psi.sin() - tau;
        // The mass matrix is the kinetic energy's Hessian: positive definite for any ψ.
        let det = m11 * m22 - m12 * m12;
        [
            dth,
            dpsi,
            (m22 * f1 - m12 * f2) / det,
            (m11 * f2 - m12 * f1) / det,
        ]
    }

    /// Continuous-time linearization (Ac, Bc) at upright rest by central differences.
    pub fn linearize(&self) -> (DMatrix<f64>, DMatrix<f64>) {
        let h = 1e-6;
        let mut ac = DMatrix::<f64>::zeros(4, 4);
        for j in 0..4 {
            let (mut xp, mut xm) = ([0.0; 4], [0.0; 4]);
            xp[j] = h;
            xm[j] = -h;
            let (fp, fm) = (self.derivative(&xp, 0.0), self.derivative(&xm, 0.0));
            for i in 0..4 {
                ac[(i, j)] = (fp[i] - fm[i]) / (2.0 * h);
            }
        }
        let (fp, fm) = (
            self.derivative(&[0.0; 4], h),
            self.derivative(&[0.0; 4], -h),
        );
        let bc = DMatrix::from_fn(4, 1, |i, _| (fp[i] - fm[i]) / (2.0 * h));
        (ac, bc)
    }

    /// The linearization ZOH-sampled at `period`: (A_ol, B_ol).
    pub fn linearize_discrete(
        &self,
        period: f64,
    ) -> Result<(DMatrix<f64>, DMatrix<f64>), PlantError> {
        let (ac, bc) = self.linearize();
        discretize::c2d(&ac, &bc, period)
    }
}

fn invalid(field: &str, reason: String) -> PlantError {
    PlantError::Invalid {
        model: "segway-nonlinear".into(),
        field: field.into(),
        reason,
    }
}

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

    fn validate(&self) -> Result<(), PlantError> {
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

/// The simulated nonlinear robot; its [`Plant::model`] is the linear A.2 design model.
#[derive(Debug, Clone)]
pub struct NonlinearSegway {
    params: SegwayParams,
    sensors: SensorModel,
    lp: Loop,
    model: LinearModel,
    /// Inner-loop gain (PreStabilized only): voltage = -K x_meas + Nr v.
    k: [f64; 4],
    nr: f64,
    period: f64,
    substeps: usize,
    x: [f64; 4],
    fallen: bool,
    rng: ChaCha8Rng,
    /// Encoder count at the previous sample, for the rate by differences.
    enc_prev: i64,
    /// This sample's reading, drawn when the sample began.
    meas: [f64; 4],
    applied: f64,
}

impl NonlinearSegway {
    /// A robot at upright rest with the given parameters, sensors, loop and period (default
    /// 10 ms); `seed` drives the sensor noise.
    pub fn new(
        params: SegwayParams,
        sensors: SensorModel,
        lp: Loop,
        period: Option<f64>,
        seed: u64,
    ) -> Result<Self, PlantError> {
        params.validate()?;
        sensors.validate()?;
        let model = builtin::model("segway-nonlinear", lp, period)?;
        let period = model.period;
        let (k, nr) = match lp {
            Loop::PreStabilized => {
                let (k, nr) = builtin::segway_nonlinear_inner_loop(period)?;
                ([k[(0, 0)], k[(0, 1)], k[(0, 2)], k[(0, 3)]], nr[(0, 0)])
            }
            Loop::OpenLoop => ([0.0; 4], 1.0),
        };
        let substeps = (period / MAX_INTERNAL_STEP).ceil().max(1.0) as usize;
        let mut plant = Self {
            params,
            sensors,
            lp,
            model,
            k,
            nr,
            period,
            substeps,
            x: [0.0; 4],
            fallen: false,
            rng: ChaCha8Rng::seed_from_u64(seed),
            enc_prev: 0,
            meas: [0.0; 4],
            applied: 0.0,
        };
        plant.reset_state([0.0; 4]);
        Ok(plant)
    }

    /// The physical parameters.
    pub fn params(&self) -> &SegwayParams {
        &self.params
    }

    /// The voltage actually applied over the last step, after saturation.
    pub fn applied_voltage(&self) -> f64 {
        self.applied
    }

    /// The voltage commanded for input `u` at this sample, before saturation.
    pub fn commanded_voltage(&self, u: &DVector<f64>) -> f64 {
        let u0 = u.get(0).copied().unwrap_or(0.0);
        match self.lp {
            Loop::OpenLoop => u0,
            Loop::PreStabilized => {
                let fb: f64 = self
                    .k
                    .iter()
                    .zip(self.meas.iter())
                    .map(|(k, m)| k * m)
                    .sum();
                -fb + self.nr * u0
            }
        }
    }

    fn encoder_count(&self, x: &[f64; 4]) -> i64 {
        let cpr = f64::from(self.sensors.counts_per_rev);
        ((x[0] - x[1]) * cpr / std::f64::consts::TAU).round() as i64
    }

    fn noise(&mut self, std: f64) -> f64 {
        if std == 0.0 {
            return 0.0;
        }
        let z: f64 = StandardNormal.sample(&mut self.rng);
        std * z
    }

    /// Draws the reading of the sample that begins now; `enc_prev` is the previous count.
    fn sample_sensors(&mut self) {
        let x = self.x;
        let tilt = x[1] + self.noise(self.sensors.tilt_noise_std);
        let rate = x[3] + self.noise(self.sensors.tilt_rate_noise_std);
        let (rel_angle, rel_rate) = if self.sensors.counts_per_rev == 0 {
            (x[0] - x[1], x[2] - x[3])
        } else {
            let step = std::f64::consts::TAU / f64::from(self.sensors.counts_per_rev);
            let enc = self.encoder_count(&x);
            let rel_rate = (enc - self.enc_prev) as f64 * step / self.period;
            self.enc_prev = enc;
            (enc as f64 * step, rel_rate)
        };
        self.meas = [rel_angle + tilt, tilt, rel_rate + rate, rate];
    }

    fn reset_state(&mut self, x: [f64; 4]) {
        self.x = x;
        self.fallen = x[1].abs() > std::f64::consts::FRAC_PI_2;
        self.applied = 0.0;
        if self.sensors.counts_per_rev > 0 {
            // Pretend the robot moved at the given rates during the last period, so the first
            // differenced rate is the reset rate, not a spike.
            let back = [
                x[0] - x[2] * self.period,
                x[1] - x[3] * self.period,
                0.0,
                0.0,
            ];
            self.enc_prev = self.encoder_count(&back);
        }
        self.sample_sensors();
    }

    fn rk4(&self, x: &[f64; 4], u: f64, h: f64) -> [f64; 4] {
        let p = &self.params;
        let add = |a: &[f64; 4], b: &[f64; 4], s: f64| {
            [
                a[0] + s * b[0],
                a[1] + s * b[1],
                a[2] + s * b[2],
                a[3] + s * b[3],
            ]
        };
        let k1 = p.derivative(x, u);
        let k2 = p.derivative(&add(x, &k1, h / 2.0), u);
        let k3 = p.derivative(&add(x, &k2, h / 2.0), u);
        let k4 = p.derivative(&add(x, &k3, h), u);
        let mut out = *x;
        for i in 0..4 {
            out[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        out
    }
}

impl Plant for NonlinearSegway {
    fn model(&self) -> &LinearModel {
        &self.model
    }

    fn state(&self) -> DVector<f64> {
        DVector::from_row_slice(&self.x)
    }

    /// Missing entries of `x` are taken as zero, extra entries are ignored.
    fn reset(&mut self, x: &DVector<f64>) {
        let mut s = [0.0; 4];
        for (i, v) in x.iter().take(4).enumerate() {
            s[i] = *v;
        }
        self.reset_state(s);
    }

    fn measure(&mut self) -> DVector<f64> {
        DVector::from_row_slice(&self.meas)
    }

    fn constrained_output(&self, u: &DVector<f64>) -> DVector<f64> {
        DVector::from_vec(vec![self.x[1], self.commanded_voltage(u)])
    }

    fn step(&mut self, u: &DVector<f64>, w: &DVector<f64>) {
        if self.fallen {
            return;
        }
        let volt = self.commanded_voltage(u);
        // A NaN command must not poison the state: the driver outputs nothing.
        let volt = if volt.is_nan() { 0.0 } else { volt };
        self.applied = volt.clamp(-VOLTAGE_LIMIT, VOLTAGE_LIMIT);
        let h = self.period / self.substeps as f64;
        let mut x = self.x;
        for _ in 0..self.substeps {
            x = self.rk4(&x, self.applied, h);
            if x[1].abs() > std::f64::consts::FRAC_PI_2 {
                self.fallen = true;
                break;
            }
        }
        if !self.fallen {
            for (xi, wi) in x.iter_mut().zip(w.iter()) {
                *xi += wi;
            }
            self.fallen = x[1].abs() > std::f64::consts::FRAC_PI_2;
        }
        self.x = x;
        self.sample_sensors();
    }

    fn fallen(&self) -> bool {
        self.fallen
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::builtin::{SEGWAY_A_OL, SEGWAY_B_OL};
    use crate::lqr::spectral_radius;

    fn v(x: &[f64]) -> DVector<f64> {
        DVector::from_row_slice(x)
    }

    fn segway(lp: Loop, period: f64, sensors: SensorModel, seed: u64) -> NonlinearSegway {
        NonlinearSegway::new(SegwayParams::A2, sensors, lp, Some(period), seed).unwrap()
    }

    #[test]
    fn linearization_reproduces_a2() {
        let (a, b) = SegwayParams::A2.linearize_discrete(0.01).unwrap();
        let mut table = String::from("entry      A.2      model    rel.err\n");
        let mut worst: f64 = 0.0;
        for i in 0..4 {
            for j in 0..5 {
                let (want, got, name) = if j < 4 {
                    (SEGWAY_A_OL[i][j], a[(i, j)], format!("A({i},{j})"))
                } else {
                    (SEGWAY_B_OL[i], b[(i, 0)], format!("B({i})  "))
                };
                let checked = want.abs() > 0.01;
                let rel = if want != 0.0 {
                    (got - want) / want
                } else {
                    f64::NAN
                };
                if checked {
                    worst = worst.max(rel.abs());
                }
                let mark = if checked || want == 0.0 { ' ' } else { '*' };
                let rel_s = if want == 0.0 {
                    format!("abs {:+.1e}", got - want)
                } else {
                    format!("{:+.2}%", 100.0 * rel)
                };
                table += &format!("{name}  {want:+.4}  {got:+.6}  {rel_s}{mark}\n");
            }
        }
        println!("{table}");
        assert!(worst < 0.10, "worst relative error {worst}\n{table}");
        // The wheel angle never feeds back (rolling on flat ground): column 0 is e_1.
        for i in 0..4 {
            let want = if i == 0 { 1.0 } else { 0.0 };
            assert!((a[(i, 0)] - want).abs() < 1e-12, "A({i},0) = {}", a[(i, 0)]);
        }
    }

    #[test]
    fn linearization_matches_analytic_jacobian() {
        // Independent check of the central differences: the hand-derived linear model.
        let p = SegwayParams::A2;
        let jr = 2.0 * p.gear_ratio.powi(2) * p.rotor_inertia;
        let m11 = (p.wheel_mass + p.body_mass) * p.wheel_radius.powi(2) + p.wheel_inertia + jr;
        let m12 = p.body_mass * p.wheel_radius * p.com_height - jr;
        let m22 = p.body_mass * p.com_height.powi(2) + p.body_inertia + jr;
        let det = m11 * m22 - m12 * m12;
        let (pp, qq, ss) = (m22 / det, -m12 / det, m11 / det);
        let g = p.body_mass * p.gravity * p.com_height;
        let alpha = 2.0 * p.gear_ratio * p.torque_constant / p.armature_resistance;
        let beta = 2.0
            * (p.gear_ratio.powi(2) * p.torque_constant * p.back_emf_constant
                / p.armature_resistance
                + p.gear_friction);
        let bw = p.rolling_friction;
        let want_a = DMatrix::from_row_slice(
            4,
            4,
            &[
                0.0,
                0.0,
                1.0,
                0.0, //
                0.0,
                0.0,
                0.0,
                1.0, //
                0.0,
                qq * g,
                -(beta + bw) * pp + beta * qq,
                beta * (pp - qq), //
                0.0,
                ss * g,
                -(beta + bw) * qq + beta * ss,
                beta * (qq - ss),
            ],
        );
        let want_b =
            DMatrix::from_row_slice(4, 1, &[0.0, 0.0, alpha * (pp - qq), alpha * (qq - ss)]);
        let (ac, bc) = p.linearize();
        assert!(
            (&ac - &want_a).amax() < 1e-6 * want_a.amax(),
            "{ac}\n{want_a}"
        );
        assert!(
            (&bc - &want_b).amax() < 1e-6 * want_b.amax(),
            "{bc}\n{want_b}"
        );
    }

    #[test]
    fn small_motion_follows_the_linearization() {
        // RK4 with the voltage held must agree with the exact ZOH of the Jacobian up to
        // second-order terms in the state.
        let (a, b) = SegwayParams::A2.linearize_discrete(0.005).unwrap();
        let mut s = segway(Loop::OpenLoop, 0.005, SensorModel::IDEAL, 0);
        let x0 = v(&[0.01, 1e-3, -0.02, 0.01]);
        s.reset(&x0);
        let u = v(&[0.5]);
        s.step(&u, &v(&[0.0; 4]));
        let want = &a * &x0 + &b * &u;
        assert!(
            (s.state() - &want).amax() < 1e-7,
            "{} vs {}",
            s.state(),
            want
        );
    }

    #[test]
    fn falls_from_large_tilt_and_freezes() {
        let mut s = segway(Loop::OpenLoop, 0.005, SensorModel::default(), 1);
        s.reset(&v(&[0.0, 1.0, 0.0, 0.0]));
        assert!(!s.fallen());
        let zero_u = v(&[0.0]);
        let zero_w = v(&[0.0; 4]);
        let mut steps = 0;
        while !s.fallen() && steps < 2000 {
            s.step(&zero_u, &zero_w);
            steps += 1;
        }
        assert!(s.fallen(), "did not fall in {steps} steps: {}", s.state());
        // Falling forward from 1 rad takes a fraction of a second.
        assert!(steps < 200, "{steps}");
        let frozen = s.state();
        assert!(frozen[1] > std::f64::consts::FRAC_PI_2);
        for _ in 0..10 {
            s.step(&v(&[5.0]), &v(&[0.1; 4]));
        }
        assert_eq!(s.state(), frozen);
        s.reset(&v(&[0.0; 4]));
        assert!(!s.fallen());
    }

    #[test]
    fn voltage_saturates_at_11_volts() {
        // Open loop: 20 V and 11 V give the same motion.
        let run = |u: f64| {
            let mut s = segway(Loop::OpenLoop, 0.005, SensorModel::IDEAL, 0);
            for _ in 0..20 {
                s.step(&v(&[u]), &v(&[0.0; 4]));
            }
            (s.state(), s.applied_voltage())
        };
        let (x20, a20) = run(20.0);
        let (x11, a11) = run(11.0);
        let (x5, _) = run(5.0);
        assert_eq!(x20, x11);
        assert_eq!((a20, a11), (11.0, 11.0));
        assert!((x5 - &x11).amax() > 1e-3);
        let (xm, am) = run(-30.0);
        assert_eq!(am, -11.0);
        assert_eq!(xm, run(-11.0).0);

        // Pre-stabilized: the constrained output reports the commanded voltage, the plant gets
        // the saturated one.
        let mut s = segway(Loop::PreStabilized, 0.005, SensorModel::IDEAL, 0);
        let (k, nr) = builtin::segway_nonlinear_inner_loop(0.005).unwrap();
        let x0 = v(&[0.0, 0.05, 0.0, 0.0]);
        s.reset(&x0);
        let big = v(&[20.0]);
        let y = s.constrained_output(&big);
        let want = -(&k * &x0)[(0, 0)] + nr[(0, 0)] * 20.0;
        assert_eq!(y[0], 0.05);
        assert!((y[1] - want).abs() < 1e-12, "{} vs {want}", y[1]);
        assert!(want.abs() > VOLTAGE_LIMIT, "{want}");
        s.step(&big, &v(&[0.0; 4]));
        assert_eq!(s.applied_voltage(), VOLTAGE_LIMIT * want.signum());
    }

    #[test]
    fn same_seed_gives_identical_measurements() {
        let run = |seed: u64| {
            let mut s = segway(Loop::PreStabilized, 0.005, SensorModel::default(), seed);
            s.reset(&v(&[0.0, 0.02, 0.0, 0.0]));
            let mut out = Vec::new();
            for k in 0..200 {
                out.push(s.measure());
                s.step(&v(&[if k > 50 { 1.0 } else { 0.0 }]), &v(&[0.0; 4]));
            }
            out
        };
        let (a, b, c) = (run(42), run(42), run(43));
        let bits = |m: &Vec<DVector<f64>>| -> Vec<u64> {
            m.iter()
                .flat_map(|x| x.iter().map(|v| v.to_bits()))
                .collect()
        };
        assert_eq!(bits(&a), bits(&b));
        assert_ne!(bits(&a), bits(&c));
    }

    #[test]
    fn sensors_quantize_and_add_noise() {
        let mut s = segway(Loop::OpenLoop, 0.005, SensorModel::default(), 9);
        let x = v(&[0.3, 0.01, 0.0, 0.0]);
        s.reset(&x);
        let step = std::f64::consts::TAU / 1920.0;
        let mut tilt_err = Vec::new();
        for _ in 0..400 {
            s.reset(&x);
            let m = s.measure();
            // Encoder reading of theta - psi is a whole number of counts.
            let enc = m[0] - m[1];
            assert!((enc / step - (enc / step).round()).abs() < 1e-6);
            assert!((enc - (x[0] - x[1])).abs() <= step / 2.0 + 1e-12);
            tilt_err.push(m[1] - x[1]);
        }
        let sd = (tilt_err.iter().map(|e| e * e).sum::<f64>() / tilt_err.len() as f64).sqrt();
        assert!((sd - 1e-3).abs() < 2e-4, "tilt noise sd {sd}");
    }

    #[test]
    fn prestabilized_robot_balances_and_tracks() {
        for period in [0.01, 0.005] {
            let mut s = segway(Loop::PreStabilized, period, SensorModel::default(), 5);
            s.reset(&v(&[0.0, 0.03, 0.0, 0.0]));
            let steps = (8.0 / period) as usize;
            // v = 0.5 rad of wheel angle (1.7 cm), well inside the constraints.
            let mut max_tilt: f64 = 0.0;
            for k in 0..steps {
                s.step(&v(&[if k * 2 > steps { 0.5 } else { 0.0 }]), &v(&[0.0; 4]));
                max_tilt = max_tilt.max(s.state()[1].abs());
            }
            println!("T={period}: max tilt {max_tilt}, final {}", s.state());
            assert!(!s.fallen());
            assert!(max_tilt < 0.05, "T={period}: max tilt {max_tilt}");
            let x = s.state();
            assert!(
                (x[0] - 0.5).abs() < 0.05,
                "T={period}: wheel angle {}",
                x[0]
            );
            assert!(x[1].abs() < 0.01, "T={period}: tilt {}", x[1]);
        }
    }

    #[test]
    fn inner_loop_stabilizes_the_nonlinear_linearization() {
        for period in [0.01, 0.005, 0.001] {
            let (a, b) = SegwayParams::A2.linearize_discrete(period).unwrap();
            let (k, _) = builtin::segway_inner_loop(period).unwrap();
            let rho = spectral_radius(&(&a - &b * &k)).unwrap();
            assert!(rho < 1.0, "T={period}: rho {rho}");
        }
    }

    #[test]
    fn dlqr_on_consistent_linearization() {
        // The comparison quoted in the docs of builtin::SEGWAY_K.
        let (a, b) = SegwayParams::A2.linearize_discrete(0.01).unwrap();
        let q = DMatrix::from_diagonal(&v(&builtin::SEGWAY_Q));
        let r = DMatrix::from_element(1, 1, builtin::SEGWAY_R);
        let k = crate::lqr::dlqr(&a, &b, &q, &r).unwrap();
        println!("dlqr K on the linearization at 10 ms: {k}");
        for (j, w) in [-2.8927, -75.7304, -2.1380, -8.4451].iter().enumerate() {
            assert!((k[(0, j)] - w).abs() < 0.01 * w.abs(), "{k}");
        }
    }

    #[test]
    fn rejects_bad_parameters() {
        let mut p = SegwayParams::A2;
        p.com_height = -0.1;
        let err = NonlinearSegway::new(p, SensorModel::default(), Loop::OpenLoop, None, 0)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("com_height") && err.contains("positive"),
            "{err}"
        );
        let sm = SensorModel {
            tilt_noise_std: f64::NAN,
            ..SensorModel::default()
        };
        let err = NonlinearSegway::new(SegwayParams::A2, sm, Loop::OpenLoop, None, 0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("tilt_noise_std"), "{err}");
    }
}
