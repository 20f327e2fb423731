//! The robot's physical parameters and its continuous-time dynamics.

use nalgebra::DMatrix;

use crate::{PlantError, discretize};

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

pub(super) fn invalid(field: &str, reason: String) -> PlantError {
    PlantError::Invalid {
        model: "segway-nonlinear".into(),
        field: field.into(),
        reason,
    }
}
