//! The plant-side half of the tube-based MPC for Tracking (`mpc-tracking-robust`): the ch. 4
//! consistency-checking actuator run on a nominal state z it carries, plus the ancillary
//! feedback K_a (x - z) that is always active (the proof is in `governor::mpc::robust`).
//!
//! Plain `Vec<f64>` arithmetic, like [`crate::mpc`]: n² + n m + n m multiply-adds per step.

use wire::Uplink;

use crate::{ActuatorError, MpcActuator, SmartActuator, check_initial};

/// The tube actuator: v_t = the [`MpcActuator`] law on z_t (sequence entry or auxiliary law,
/// with Θ_t), u_t = v_t + K_a (x_t - z_t), z_{t+1} = A z_t + B v_t, z_0 = x_0.
///
/// The status sent on the downlink is [s_t, z_t, v_t]: the controller plans from the nominal
/// state, which no disturbance reaches, so its estimate is exact whenever Θ_t = 1.
#[derive(Debug, Clone)]
pub struct TubeActuator {
    inner: MpcActuator,
    a: Vec<Vec<f64>>,
    b: Vec<Vec<f64>>,
    ancillary: Vec<Vec<f64>>,
    /// z_t of the latest step (z_0 before the first).
    z: Vec<f64>,
    /// v_t of the latest step.
    v: Vec<f64>,
    /// z_{t+1}, what the next step starts from.
    z_next: Vec<f64>,
    u: Vec<f64>,
    last_t: u64,
}

fn mat_vec(k: &[Vec<f64>], x: &[f64]) -> Vec<f64> {
    k.iter()
        .map(|row| row.iter().zip(x).map(|(a, b)| a * b).sum())
        .collect()
}

fn check_matrix(name: &str, m: &[Vec<f64>], rows: usize, cols: usize) -> Result<(), ActuatorError> {
    if m.len() != rows
        || m.iter()
            .any(|r| r.len() != cols || r.iter().any(|v| !v.is_finite()))
    {
        return Err(ActuatorError::InitialInput(format!(
            "{name} must be {rows} finite rows of {cols}"
        )));
    }
    Ok(())
}

impl TubeActuator {
    /// An actuator with terminal gain `gain` (auxiliary law on z), ancillary gain `ancillary`
    /// (both m rows of n, thesis sign), nominal model (`a`: n rows of n, `b`: n rows of m),
    /// starting at step 0 in (x_0, u_0) with z_0 = x_0.
    pub fn new(
        gain: Vec<Vec<f64>>,
        ancillary: Vec<Vec<f64>>,
        a: Vec<Vec<f64>>,
        b: Vec<Vec<f64>>,
        x0: &[f64],
        u0: Vec<f64>,
    ) -> Result<Self, ActuatorError> {
        check_initial(&u0)?;
        let (n, m) = (x0.len(), u0.len());
        check_matrix("ancillary gain K_a", &ancillary, m, n)?;
        check_matrix("nominal A", &a, n, n)?;
        check_matrix("nominal B", &b, n, m)?;
        let inner = MpcActuator::new(gain, x0, u0.clone())?;
        Ok(Self {
            inner,
            a,
            b,
            ancillary,
            z: x0.to_vec(),
            v: u0.clone(),
            z_next: x0.to_vec(),
            u: u0,
            last_t: 0,
        })
    }

    /// The nominal state z_t of the latest step.
    pub fn nominal_state(&self) -> &[f64] {
        &self.z
    }
    /// The nominal input v_t of the latest step.
    pub fn nominal_input(&self) -> &[f64] {
        &self.v
    }
    /// The inner ch. 4 actuator (Θ_t, s_t, discarded sequences).
    pub fn nominal(&self) -> &MpcActuator {
        &self.inner
    }

    /// One nominal step: v_t from the inner law on z_t, then z_{t+1}.
    fn nominal_step(&mut self, t: u64, uplink: Option<&Uplink>) {
        self.z.clone_from(&self.z_next);
        self.v = self.inner.apply(t, uplink, &self.z);
        let az = mat_vec(&self.a, &self.z);
        let bv = mat_vec(&self.b, &self.v);
        self.z_next = az.iter().zip(&bv).map(|(a, b)| a + b).collect();
    }
}

impl SmartActuator for TubeActuator {
    fn apply(&mut self, t: u64, uplink: Option<&Uplink>, x: &[f64]) -> Vec<f64> {
        if t <= self.last_t && t != 0 {
            return self.u.clone();
        }
        // Steps never applied had no packet; the nominal state still moved through them.
        for k in self.last_t + 1..t {
            self.nominal_step(k, None);
        }
        if t == 0 {
            // Step 0 is the initial condition: (z_0, v_0) = (x_0, u_0), nothing to advance.
            return self.u.clone();
        }
        self.last_t = t;
        self.nominal_step(t, uplink);
        if x.len() == self.z.len() && x.iter().all(|v| v.is_finite()) {
            let dev: Vec<f64> = x.iter().zip(&self.z).map(|(x, z)| x - z).collect();
            let fb = mat_vec(&self.ancillary, &dev);
            self.u = self.v.iter().zip(&fb).map(|(v, f)| v + f).collect();
        }
        // Without a usable measurement the feedback cannot run: hold the last input.
        self.u.clone()
    }
    fn current(&self) -> &[f64] {
        &self.u
    }
    fn status(&self) -> Vec<f64> {
        let mut s = self.inner.status();
        s.extend_from_slice(&self.z);
        s.extend_from_slice(&self.v);
        s
    }
    fn rejected(&self) -> u64 {
        self.inner.rejected()
    }
    fn fork(&self) -> Option<Box<dyn SmartActuator>> {
        Some(Box::new(self.clone()))
    }
    fn as_any(&self) -> Option<&dyn std::any::Any> {
        Some(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wire::Command;

    fn seq(step: u64, q: u64, inputs: &[f64]) -> Uplink {
        Uplink {
            step,
            command: Command::Sequence {
                q,
                inputs: inputs.iter().map(|v| vec![*v]).collect(),
            },
        }
    }

    #[test]
    fn nominal_plan_plus_ancillary_feedback_and_the_status_carries_z_and_v() {
        // Scalar: z+ = 0.5 z + v, K = -0.25 (auxiliary), K_a = -1.
        let mut a = TubeActuator::new(
            vec![vec![-0.25]],
            vec![vec![-1.0]],
            vec![vec![0.5]],
            vec![vec![1.0]],
            &[0.0],
            vec![0.0],
        )
        .unwrap();
        assert_eq!(a.status(), vec![0.0, 0.0, 0.0]);
        // v_1 = 1, z_1 = 0; x_1 = 0.2 off the nominal: u = 1 - 0.2.
        assert_eq!(
            a.apply(1, Some(&seq(1, 0, &[1.0, 2.0, 4.0])), &[0.2]),
            vec![0.8]
        );
        assert_eq!(a.status(), vec![1.0, 0.0, 1.0]);
        // z_2 = 0.5 * 0 + 1 = 1, v_2 = 2, x_2 = 1: no deviation.
        assert_eq!(a.apply(2, None, &[1.0]), vec![2.0]);
        assert_eq!(a.status(), vec![1.0, 1.0, 2.0]);
        // z_3 = 0.5 + 2 = 2.5, plan expired: v = 4 + K z = 4 - 0.625; x_3 = 3: u = v - 0.5.
        let u = a.apply(3, None, &[3.0]);
        assert!((u[0] - (4.0 - 0.625 - 0.5)).abs() < 1e-12, "{u:?}");
        assert_eq!(a.nominal_state(), &[2.5]);
    }

    #[test]
    fn skipped_steps_advance_the_nominal_state_and_bad_input_is_refused() {
        let mk = || {
            TubeActuator::new(
                vec![vec![0.0]],
                vec![vec![0.0]],
                vec![vec![1.0]],
                vec![vec![1.0]],
                &[0.0],
                vec![1.0],
            )
            .unwrap()
        };
        let mut a = mk();
        a.apply(1, None, &[0.0]);
        // Steps 2 and 3 never ran: z_4 = z_1 + 3 v = 3 (v = u_0 = 1 held by the auxiliary law).
        a.apply(4, None, &[0.0]);
        assert_eq!(a.nominal_state(), &[3.0]);
        let mut b = mk();
        b.apply(1, None, &[0.0]);
        b.apply(2, None, &[0.0]);
        b.apply(3, None, &[0.0]);
        b.apply(4, None, &[0.0]);
        assert_eq!(b.status(), a.status());
        // A NaN measurement holds the input.
        assert_eq!(a.apply(5, None, &[f64::NAN]), a.current().to_vec());
        assert!(
            TubeActuator::new(
                vec![vec![0.0]],
                vec![vec![0.0, 1.0]],
                vec![vec![1.0]],
                vec![vec![1.0]],
                &[0.0],
                vec![1.0],
            )
            .is_err()
        );
    }
}
