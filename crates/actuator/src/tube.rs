//! The plant-side half of the tube-based MPC for Tracking (`mpc-tracking-robust`): the ch. 4
//! consistency-checking actuator run on a nominal state z it carries, plus the ancillary
//! feedback K_a (x - z) that is always active (the proof is in `governor::mpc::robust`).
//!
//! Plain `Vec<f64>` arithmetic, like [`crate::mpc`]: n² + n m + n m multiply-adds per step.

use wire::Uplink;

use crate::{ActuatorError, Monitor, MpcActuator, SmartActuator, StartStatus, check_initial};

/// The tube actuator: v_t = the [`MpcActuator`] law on z_t (sequence entry or auxiliary law,
/// with Θ_t), u_t = v_t + K_a (x_t - z_t), z_{t+1} = A z_t + B v_t, z_0 = x_0.
///
/// The status sent on the downlink is [s_t, z_t, v_t]: the controller plans from the nominal
/// state, which no disturbance reaches, so its estimate is exact whenever Θ_t = 1.
///
/// With a monitor (the tightened design's set, with deviation rows): a sequence is applied
/// only if its nominal rollout from z_t meets the tightened stage rows and ends in the
/// tightened terminal set, else it is refused like a lost one (`inadmissible`). The deviation
/// x_t - z_t is checked against the rows the tightening assumed; when it leaves them (a
/// disturbance outside W, a plant that is not the model) or after skipped ticks (the plant
/// got no input, so the tube recursion did not run), z is re-synchronised to x_t (e = 0, in
/// every tube) and the rest of the plan is re-checked from it: kept, the auxiliary law, or v
/// held. Without a monitor the law is the unchecked one above.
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
    /// `on_skipped` was called since the last step.
    skip_pending: bool,
    /// Times z was re-synchronised to x (deviation out of its rows, or skipped ticks).
    resyncs: u64,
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
        Self::monitored(gain, ancillary, a, b, x0, u0, None)
    }

    /// The same, checking every received sequence and the deviation with `monitor` (the
    /// tightened nominal design's set over (z, v), with deviation rows over x - z).
    pub fn monitored(
        gain: Vec<Vec<f64>>,
        ancillary: Vec<Vec<f64>>,
        a: Vec<Vec<f64>>,
        b: Vec<Vec<f64>>,
        x0: &[f64],
        u0: Vec<f64>,
        monitor: Option<Monitor>,
    ) -> Result<Self, ActuatorError> {
        check_initial(&u0)?;
        let (n, m) = (x0.len(), u0.len());
        check_matrix("ancillary gain K_a", &ancillary, m, n)?;
        check_matrix("nominal A", &a, n, n)?;
        check_matrix("nominal B", &b, n, m)?;
        if let Some(mon) = &monitor
            && !mon.has_deviation()
        {
            return Err(ActuatorError::Monitor(
                "a tube actuator's set needs its deviation rows (monitor.deviation)".into(),
            ));
        }
        let inner = MpcActuator::monitored(gain, x0, u0.clone(), monitor)?;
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
            skip_pending: false,
            resyncs: 0,
        })
    }

    /// Times z was re-synchronised to the measured x.
    pub fn resyncs(&self) -> u64 {
        self.resyncs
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
        let skipped = t > self.last_t + 1 || std::mem::take(&mut self.skip_pending);
        let usable = x.len() == self.z.len() && x.iter().all(|v| v.is_finite());
        let checked = self.inner.monitor().is_some();
        if !checked {
            let gap = t.saturating_sub(self.last_t.saturating_add(1));
            if gap > MAX_REPLAY && usable {
                // A gap this long (a session numbered from a wall-clock epoch, a long outage)
                // leaves no nominal trajectory worth replaying, and replaying it would stall the
                // tick: the nominal state restarts at the measurement.
                self.z_next.copy_from_slice(x);
                self.resyncs += 1;
            } else {
                // Steps never applied had no packet; the nominal state still moved through them.
                let first = self.last_t.saturating_add(1);
                for k in first..t.min(first.saturating_add(MAX_REPLAY)) {
                    self.nominal_step(k, None);
                }
            }
        }
        if t == 0 {
            // Step 0 is the initial condition: (z_0, v_0) = (x_0, u_0), nothing to advance.
            return self.u.clone();
        }
        self.last_t = t;
        if checked && usable {
            let e: Vec<f64> = x.iter().zip(&self.z_next).map(|(x, z)| x - z).collect();
            let in_tube = self.inner.monitor().is_some_and(|m| m.admits_deviation(&e));
            if skipped || !in_tube {
                // The tube's recursion e+ = A_K e + w did not run (or W was exceeded): restart
                // it at e = 0 and check the plan again from the new nominal state.
                self.z_next.copy_from_slice(x);
                self.resyncs += 1;
                self.inner.recheck_at(t);
            }
        }
        self.nominal_step(t, uplink);
        if usable {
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
    /// The inner actuator's safe start on z_0 = x_0 (the deviation is 0 there).
    fn start(&mut self, x0: &[f64]) -> StartStatus {
        if x0.len() == self.z.len() && x0.iter().all(|v| v.is_finite()) {
            self.z = x0.to_vec();
            self.z_next = x0.to_vec();
        }
        let status = self.inner.start(x0);
        self.v = self.inner.current().to_vec();
        self.u.clone_from(&self.v);
        status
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
    fn inadmissible(&self) -> u64 {
        self.inner.inadmissible()
    }
    /// z is re-synchronised to the next measured x and the plan re-checked from it.
    fn on_skipped(&mut self, n: u64) {
        if n > 0 {
            self.skip_pending = true;
        }
        self.inner.on_skipped(n);
    }
    fn fork(&self) -> Option<Box<dyn SmartActuator>> {
        Some(Box::new(self.clone()))
    }
    fn as_any(&self) -> Option<&dyn std::any::Any> {
        Some(self)
    }
}

/// The longest gap of steps whose nominal trajectory an unmonitored tube actuator replays
/// (about 5 min at 5 ms, a few ms of arithmetic); past it the nominal state restarts at x.
const MAX_REPLAY: u64 = 1 << 16;

#[cfg(test)]
mod tests {
    use super::*;
    use wire::Command;

    #[test]
    fn a_session_numbered_from_a_wall_clock_epoch_does_not_replay_the_epoch() {
        let mut a = scalar(-0.25, -1.0, 0.5, 1.0, 0.0);
        a.start(&[0.3]);
        // A fixed `network.session` numbers steps from the wall clock in periods (~3.4e11 at
        // 5 ms): the first tick must restart z at x, not step z through every one of them.
        let t0 = std::time::Instant::now();
        let epoch = 340_000_000_000;
        a.apply(epoch, None, &[0.3]);
        assert!(t0.elapsed() < std::time::Duration::from_secs(5));
        assert_eq!((a.resyncs(), a.nominal_state()), (1, &[0.3][..]));
        // After it, consecutive steps advance the nominal state as before: z = 0.5 z + v.
        let v = a.nominal_input()[0];
        a.apply(epoch + 1, None, &[0.0]);
        assert!((a.nominal_state()[0] - (0.5 * 0.3 + v)).abs() < 1e-12);
        assert_eq!(a.resyncs(), 1);
    }

    /// A scalar tube actuator x+ = a x + b u with gains K, K_a, from x = 0 holding u0.
    fn scalar(k: f64, ka: f64, a: f64, b: f64, u0: f64) -> TubeActuator {
        TubeActuator::new(
            vec![vec![k]],
            vec![vec![ka]],
            vec![vec![a]],
            vec![vec![b]],
            &[0.0],
            vec![u0],
        )
        .unwrap()
    }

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
        let mut a = scalar(-0.25, -1.0, 0.5, 1.0, 0.0);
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
        let mk = || scalar(0.0, 0.0, 1.0, 1.0, 1.0);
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

    /// z+ = z + v; tightened stage |z| <= 1, |v| <= 1; terminal |z| <= 1, |v| <= 0.5; the tube
    /// |x - z| <= 0.1.
    fn monitored() -> TubeActuator {
        use crate::monitor::{MonitorSet, PairRows, Rollout};
        let boxed = crate::monitor::scalar_box;
        let set = MonitorSet {
            n: 1,
            m: 1,
            pairs: boxed(1.0, 0.5),
            rollout: Some(Rollout {
                a: vec![vec![1.0]],
                b: vec![vec![1.0]],
                stage: boxed(1.0, 1.0),
            }),
            tolerance: 0.0,
            deviation: Some(PairRows {
                rows: vec![vec![1.0], vec![-1.0]],
                rhs: vec![0.1, 0.1],
            }),
        };
        TubeActuator::monitored(
            vec![vec![-0.5]],
            vec![vec![-0.5]],
            vec![vec![1.0]],
            vec![vec![1.0]],
            &[0.0],
            vec![0.0],
            Some(Monitor::new(&set).unwrap()),
        )
        .unwrap()
    }

    #[test]
    fn the_monitor_checks_the_nominal_rollout_and_resynchronises_z_out_of_the_tube() {
        let mut a = monitored();
        // Rollout from z_1 = 0: 0.3, 0.6, terminal (0.6, 0): accepted; u = 0.3 - 0.5 * 0.05.
        let u = a.apply(1, Some(&seq(1, 0, &[0.3, 0.3, 0.0])), &[0.05]);
        assert!((u[0] - 0.275).abs() < 1e-12, "{u:?}");
        assert_eq!(a.inadmissible(), 0);
        // v = 2 breaks the tightened |v| <= 1: refused, the plan goes on (v_2 = 0.3 at z = 0.3).
        assert_eq!(a.apply(2, Some(&seq(2, 1, &[2.0, 0.0])), &[0.3]), vec![0.3]);
        assert_eq!(a.inadmissible(), 1);
        // x_3 = 0.9 against z_3 = 0.6: out of the tube, z_3 := x_3 and the rest (the wrap 0)
        // is checked from it: (0.9, 0) is terminal, v = 0 - 0.5 * 0.9, u = v (e = 0).
        let u = a.apply(3, None, &[0.9]);
        assert!((u[0] + 0.45).abs() < 1e-12, "{u:?}");
        assert_eq!((a.resyncs(), a.nominal_state()), (1, &[0.9][..]));
        assert_eq!(a.nominal().last_resume(), crate::mpc::Resume::Plan);
        // In the tube no resync: z_4 = 0.9 - 0.45 = 0.45, x_4 = 0.5.
        a.apply(4, None, &[0.5]);
        assert_eq!(a.resyncs(), 1);
        assert!((a.nominal_state()[0] - 0.45).abs() < 1e-12);
        // Skipped ticks: z is not advanced blindly, it restarts at the measured x.
        a.on_skipped(2);
        a.apply(7, None, &[0.2]);
        assert_eq!((a.resyncs(), a.nominal_state()), (2, &[0.2][..]));
        assert_eq!(a.nominal().skipped(), 2);
        // A tube set without deviation rows is refused.
        assert!(
            TubeActuator::monitored(
                vec![vec![0.0]],
                vec![vec![0.0]],
                vec![vec![1.0]],
                vec![vec![1.0]],
                &[0.0],
                vec![0.0],
                Some(
                    Monitor::new(&crate::monitor::MonitorSet {
                        n: 1,
                        m: 1,
                        pairs: crate::monitor::PairRows {
                            rows: vec![vec![1.0, 0.0]],
                            rhs: vec![1.0],
                        },
                        rollout: None,
                        tolerance: 0.0,
                        deviation: None,
                    })
                    .unwrap()
                ),
            )
            .is_err()
        );
    }
}
