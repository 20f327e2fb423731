//! Plant-side halves of the MPC family: the consistency-checking smart actuator of thesis sec. 4.4
//! and the plain sequence buffer of the Networked MPC baseline \[59\].
//!
//! Plain `Vec<f64>` arithmetic only: this runs on the plant-side board, without a solver or a
//! linear-algebra crate. The only computation is the auxiliary law u = v + K x.

use wire::{Command, Uplink};

use crate::{ActuatorError, Monitor, SmartActuator, StartStatus, check_initial};

/// A received sequence U_k: `inputs[i]` is for step `start + i`; the last entry of an MPC for
/// Tracking sequence is the wrap v = ū - K x̄ instead.
#[derive(Debug, Clone, PartialEq)]
struct Buffer {
    start: u64,
    inputs: Vec<Vec<f64>>,
}

/// The time stamp and sequence carried by `uplink` if it is for step `t` and well formed.
fn sequence_for_step<'a>(
    t: u64,
    uplink: Option<&'a Uplink>,
    m: usize,
    rejected: &mut u64,
) -> Option<(u64, &'a [Vec<f64>])> {
    let up = uplink?;
    if up.step != t {
        *rejected += 1;
        return None;
    }
    match &up.command {
        Command::Empty => None,
        Command::Sequence { q, inputs }
            if !inputs.is_empty()
                && inputs
                    .iter()
                    .all(|u| u.len() == m && u.iter().all(|v| v.is_finite())) =>
        {
            Some((*q, inputs))
        }
        Command::Sequence { .. } | Command::Input(_) => {
            *rejected += 1;
            None
        }
    }
}

/// The smart actuator of MPC for Tracking (thesis sec. 4.4).
///
/// * Θ_t (eq. 4.20) = 1 iff U_t arrived and every U_k with q_t < k <= t arrived too: only then
///   was the controller's estimate built from the inputs really applied (Lemma 4.1).
/// * s_t (eq. 4.21) is the step of the sequence in use; it is reported on the downlink.
/// * u_t (eq. 4.22) is entry t - s_t of U_{s_t} while that is one of its first N entries, then
///   the auxiliary law u = v + K x_t with the wrap v = ū - K x̄ (the last entry).
///
/// Before any sequence is accepted the actuator runs the auxiliary law around the initial
/// condition, u = u_0 + K (x - x_0): at rest in a steady state that is the law of the thesis'
/// special case after Prop. 4.2 (admissible steady state until the first sequence arrives).
#[derive(Debug, Clone)]
pub struct MpcActuator {
    n: usize,
    /// K, m rows of n.
    k: Vec<Vec<f64>>,
    buf: Buffer,
    s: u64,
    /// Latest step whose packet did not arrive (or carried no usable sequence).
    last_miss: Option<u64>,
    last_t: u64,
    consistent: bool,
    u: Vec<f64>,
    rejected: u64,
    discarded: u64,
    monitor: Option<Monitor>,
    inadmissible: u64,
    /// Ticks ran without a measured state since the last step: the plan is re-checked at the
    /// next one.
    recheck: bool,
    /// The plan failed its re-check and the auxiliary law was not admissible either: the input
    /// is held until a sequence is accepted.
    holding: bool,
    /// Steps reported skipped through [`SmartActuator::on_skipped`].
    skipped: u64,
    /// Re-checks after skipped steps whose plan was refused.
    fallbacks: u64,
    /// Sequences built on a downlink before this step are stale (see `recheck_at`).
    stale_before: Option<u64>,
    /// The outcome of the latest re-check.
    last_resume: Resume,
}

/// What the actuator does with its plan after skipped ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Resume {
    /// No re-check was due (or no monitor: the plan goes on unchecked).
    Unchecked,
    /// The rest of the plan still passes the monitor from the measured state.
    Plan,
    /// The rest of the plan failed; the auxiliary law with the plan's wrap is admissible.
    Auxiliary,
    /// Neither passed: the current input is held until a sequence is accepted.
    Hold,
}

impl MpcActuator {
    /// An actuator with terminal gain `k` (m rows of n, thesis sign u = ū + K (x - x̄)) that
    /// starts at step 0 in (x_0, u_0).
    pub fn new(k: Vec<Vec<f64>>, x0: &[f64], u0: Vec<f64>) -> Result<Self, ActuatorError> {
        Self::monitored(k, x0, u0, None)
    }

    /// The same, checking every received sequence with `monitor` (its pairs are the terminal
    /// set over (x, v), its rollout the nominal model): a sequence whose rollout from x_t leaves
    /// the constraints or ends outside the terminal set is refused like a lost one.
    pub fn monitored(
        k: Vec<Vec<f64>>,
        x0: &[f64],
        u0: Vec<f64>,
        monitor: Option<Monitor>,
    ) -> Result<Self, ActuatorError> {
        check_initial(&u0)?;
        let n = x0.len();
        if n == 0 || x0.iter().any(|v| !v.is_finite()) {
            return Err(ActuatorError::InitialInput(format!(
                "initial state {x0:?} must be non-empty and finite"
            )));
        }
        if k.len() != u0.len()
            || k.iter()
                .any(|r| r.len() != n || r.iter().any(|v| !v.is_finite()))
        {
            return Err(ActuatorError::InitialInput(format!(
                "gain K must be {} finite rows of {n}",
                u0.len()
            )));
        }
        if let Some(mon) = &monitor
            && (mon.n() != n || mon.m() != u0.len())
        {
            return Err(ActuatorError::Monitor(format!(
                "the set is for n = {}, m = {}, the actuator has n = {n}, m = {}",
                mon.n(),
                mon.m(),
                u0.len()
            )));
        }
        let kx0 = mat_vec(&k, x0);
        let wrap: Vec<f64> = u0.iter().zip(&kx0).map(|(u, kx)| u - kx).collect();
        Ok(Self {
            n,
            k,
            buf: Buffer {
                start: 0,
                inputs: vec![wrap],
            },
            s: 0,
            last_miss: None,
            last_t: 0,
            consistent: true,
            u: u0,
            rejected: 0,
            discarded: 0,
            monitor,
            inadmissible: 0,
            recheck: false,
            holding: false,
            skipped: 0,
            fallbacks: 0,
            stale_before: None,
            last_resume: Resume::Unchecked,
        })
    }

    /// Steps reported skipped (plant-state timeouts) so far.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }
    /// Re-checks after skipped steps whose plan the monitor refused (auxiliary law or hold).
    pub fn fallbacks(&self) -> u64 {
        self.fallbacks
    }
    /// The outcome of the latest re-check after skipped ticks.
    pub fn last_resume(&self) -> Resume {
        self.last_resume
    }
    /// Whether the input is held because neither the plan nor the auxiliary law passed.
    pub fn holding(&self) -> bool {
        self.holding
    }
    /// The plan is re-checked at step `t`'s measured state (as after skipped ticks), and a
    /// sequence built on a downlink before `t` is discarded: the tube actuator calls it when
    /// it moves its nominal state, which every such sequence was planned from.
    pub fn recheck_at(&mut self, t: u64) {
        self.recheck = true;
        self.stale_before = Some(self.stale_before.map_or(t, |s| s.max(t)));
    }
    /// The monitor the actuator checks sequences with.
    pub(crate) fn monitor(&self) -> Option<&Monitor> {
        self.monitor.as_ref()
    }

    /// Re-checks the rest of the plan from `x` at step `t` (the monitor's rollout of the
    /// entries not yet applied, then the wrap): keeps it, falls back to the auxiliary law, or
    /// holds. Every fallback counts as a miss at `t`, so a sequence built on an earlier
    /// downlink (which assumed the plan ran) is discarded by the mismatch test.
    fn resume(&mut self, t: u64, x: &[f64]) -> Resume {
        let Some(mon) = &self.monitor else {
            return Resume::Unchecked;
        };
        let age = usize::try_from(t.saturating_sub(self.buf.start)).unwrap_or(usize::MAX);
        let last = self.buf.inputs.len() - 1;
        let rest = &self.buf.inputs[age.min(last)..];
        if !self.holding && mon.admits_sequence(x, rest) {
            return Resume::Plan;
        }
        self.fallbacks += 1;
        self.last_miss = Some(t);
        let wrap = self.buf.inputs[last].clone();
        if mon.admits(x, &wrap) {
            // The plan's wrap alone: the auxiliary law from now on, s_t unchanged.
            self.buf.inputs = vec![wrap];
            self.holding = false;
            Resume::Auxiliary
        } else {
            self.holding = true;
            Resume::Hold
        }
    }

    /// Θ_t of the latest step: the received sequence was accepted.
    pub fn consistent(&self) -> bool {
        self.consistent
    }
    /// s_t of the latest step.
    pub fn sequence_step(&self) -> u64 {
        self.s
    }
    /// Sequences that arrived but were discarded by the mismatch test (Θ_t = 0 with θ_t = 1).
    pub fn discarded(&self) -> u64 {
        self.discarded
    }
    /// Whether the latest input came from the auxiliary law (the sequence had expired).
    pub fn expired(&self) -> bool {
        self.last_t.saturating_sub(self.buf.start) + 1 >= self.buf.inputs.len() as u64
    }
}

fn mat_vec(k: &[Vec<f64>], x: &[f64]) -> Vec<f64> {
    k.iter()
        .map(|row| row.iter().zip(x).map(|(a, b)| a * b).sum())
        .collect()
}

impl SmartActuator for MpcActuator {
    fn apply(&mut self, t: u64, uplink: Option<&Uplink>, x: &[f64]) -> Vec<f64> {
        if t <= self.last_t && t != 0 {
            // A step applied twice: the law is a function of the step, keep the applied input.
            return self.u.clone();
        }
        if t > self.last_t + 1 {
            // Steps never applied had no packet either, and their plan entries never reached
            // the plant: what is left of the plan is checked again at this step's x.
            self.last_miss = Some(t - 1);
            self.recheck = true;
        }
        if let Some(stale) = self.stale_before.take() {
            self.last_miss = Some(self.last_miss.map_or(stale, |m| m.max(stale)));
        }
        self.last_t = t;
        let m = self.u.len();
        let arrived = sequence_for_step(t, uplink, m, &mut self.rejected).filter(|(q, _)| *q < t);
        self.consistent = match arrived {
            Some((q, inputs)) => {
                // Θ_t = Π_{k=q+1}^{t} θ_k: no miss after q.
                let in_step = self.last_miss.is_none_or(|miss| miss <= q);
                let admissible = !in_step
                    || self
                        .monitor
                        .as_ref()
                        .is_none_or(|mon| mon.admits_sequence(x, inputs));
                if !admissible {
                    // Refused like a lost packet, so that a later sequence that assumed this
                    // one applied is discarded by the mismatch test.
                    self.inadmissible += 1;
                    self.last_miss = Some(t);
                    false
                } else if in_step {
                    self.buf = Buffer {
                        start: t,
                        inputs: inputs.to_vec(),
                    };
                    self.s = t;
                    // Checked at this step's x: nothing older is left to re-check.
                    self.recheck = false;
                    self.holding = false;
                    true
                } else {
                    self.discarded += 1;
                    false
                }
            }
            None => {
                self.last_miss = Some(t);
                false
            }
        };
        if std::mem::take(&mut self.recheck) {
            self.last_resume = self.resume(t, x);
        } else if self.holding {
            // Still no admissible plan: Θ stays 0 for sequences built before now.
            self.last_miss = Some(t);
        }
        let age = usize::try_from(t - self.buf.start).unwrap_or(usize::MAX);
        let last = self.buf.inputs.len() - 1;
        if self.holding {
            // Neither the plan nor the auxiliary law passed the monitor: hold.
        } else if age < last {
            self.u.clone_from(&self.buf.inputs[age]);
        } else if x.len() == self.n && x.iter().all(|v| v.is_finite()) {
            let kx = mat_vec(&self.k, x);
            let u: Vec<f64> = self.buf.inputs[last]
                .iter()
                .zip(&kx)
                .map(|(v, kx)| v + kx)
                .collect();
            // A huge measurement can overflow v + K x: an inf never reaches the plant.
            if u.iter().all(|v| v.is_finite()) {
                self.u = u;
            }
        }
        // Without a usable measurement the auxiliary law cannot run: hold the last input.
        self.u.clone()
    }
    fn current(&self) -> &[f64] {
        &self.u
    }
    fn status(&self) -> Vec<f64> {
        vec![self.s as f64]
    }
    fn rejected(&self) -> u64 {
        self.rejected
    }
    fn inadmissible(&self) -> u64 {
        self.inadmissible
    }
    /// Marks the plan for a re-check at the next measured state: the entries not yet applied
    /// are rolled out from it by the monitor; on failure the auxiliary law takes over if the
    /// pair (x, wrap) is in the terminal set, else the input is held until a sequence passes.
    fn on_skipped(&mut self, n: u64) {
        self.skipped = self.skipped.saturating_add(n);
        if n > 0 {
            self.recheck = true;
        }
    }
    /// The auxiliary law from x_0: its wrap v = u_0 - K x_0 if (x_0, v) is in the terminal
    /// set, else an admissible v found by the monitor's 1-D search (u_0 = v + K x_0).
    fn start(&mut self, x0: &[f64]) -> StartStatus {
        let Some(mon) = &self.monitor else {
            return StartStatus::Unchecked;
        };
        if x0.len() != self.n || x0.iter().any(|v| !v.is_finite()) {
            return StartStatus::NoAdmissibleInput;
        }
        let kx0 = mat_vec(&self.k, x0);
        let wrap: Vec<f64> = self.u.iter().zip(&kx0).map(|(u, kx)| u - kx).collect();
        match mon.start_input(x0, &wrap) {
            Some(v) if v == wrap => {
                self.buf = Buffer {
                    start: 0,
                    inputs: vec![v],
                };
                StartStatus::Admissible
            }
            Some(v) => {
                self.u = v.iter().zip(&kx0).map(|(v, kx)| v + kx).collect();
                self.buf = Buffer {
                    start: 0,
                    inputs: vec![v],
                };
                StartStatus::Adjusted
            }
            None => StartStatus::NoAdmissibleInput,
        }
    }
}

/// The plant side of the Networked MPC baseline \[59\]: keep the newest sequence, apply its entry
/// for the current step, and hold its last entry once it runs out (sec. 3.8). No consistency
/// check, no state feedback.
#[derive(Debug, Clone)]
pub struct SequenceBuffer {
    buf: Option<Buffer>,
    u: Vec<f64>,
    rejected: u64,
}

impl SequenceBuffer {
    /// A buffer that holds `u0` until the first sequence arrives.
    pub fn new(u0: Vec<f64>) -> Result<Self, ActuatorError> {
        check_initial(&u0)?;
        Ok(Self {
            buf: None,
            u: u0,
            rejected: 0,
        })
    }
}

impl SmartActuator for SequenceBuffer {
    fn apply(&mut self, t: u64, uplink: Option<&Uplink>, _x: &[f64]) -> Vec<f64> {
        if let Some((_, inputs)) = sequence_for_step(t, uplink, self.u.len(), &mut self.rejected) {
            self.buf = Some(Buffer {
                start: t,
                inputs: inputs.to_vec(),
            });
        }
        if let Some(b) = &self.buf {
            let age = usize::try_from(t.saturating_sub(b.start)).unwrap_or(usize::MAX);
            let i = age.min(b.inputs.len() - 1);
            self.u.clone_from(&b.inputs[i]);
        }
        self.u.clone()
    }
    fn current(&self) -> &[f64] {
        &self.u
    }
    fn status(&self) -> Vec<f64> {
        self.buf
            .as_ref()
            .map(|b| vec![b.start as f64])
            .unwrap_or_default()
    }
    fn rejected(&self) -> u64 {
        self.rejected
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn accepted_sequence_plays_then_falls_back_to_the_auxiliary_law() {
        // K = [2], x0 = 0, u0 = 0.
        let mut a = MpcActuator::new(vec![vec![2.0]], &[0.0], vec![0.0]).unwrap();
        assert_eq!(
            a.apply(1, Some(&seq(1, 0, &[1.0, 2.0, 10.0])), &[0.5]),
            vec![1.0]
        );
        assert!(a.consistent());
        assert_eq!(a.apply(2, None, &[0.5]), vec![2.0]);
        // Expired: v + K x = 10 + 2 * 0.5.
        assert_eq!(a.apply(3, None, &[0.5]), vec![11.0]);
        assert!(a.expired());
        assert_eq!(a.status(), vec![1.0]);
    }

    #[test]
    fn sequence_built_on_a_lost_sequence_is_discarded() {
        let mut a = MpcActuator::new(vec![vec![0.0]], &[0.0], vec![0.0]).unwrap();
        assert_eq!(
            a.apply(1, Some(&seq(1, 0, &[1.0, 1.0, 1.0, 0.0])), &[0.0]),
            vec![1.0]
        );
        // U_2 lost; U_3 was computed from q = 0 assuming U_2 applied: Θ_3 = θ_1 θ_2 θ_3 = 0.
        assert_eq!(a.apply(2, None, &[0.0]), vec![1.0]);
        assert_eq!(a.apply(3, Some(&seq(3, 0, &[7.0, 7.0])), &[0.0]), vec![1.0]);
        assert!(!a.consistent());
        assert_eq!(a.discarded(), 1);
        assert_eq!(a.status(), vec![1.0]);
        // U_4 built on the downlink of step 3 (q = 3): accepted.
        assert_eq!(a.apply(4, Some(&seq(4, 3, &[5.0, 0.0])), &[0.0]), vec![5.0]);
        assert!(a.consistent());
        assert_eq!(a.status(), vec![4.0]);
    }

    #[test]
    fn malformed_late_and_future_stamped_packets_are_not_used() {
        let mut a = MpcActuator::new(vec![vec![1.0]], &[0.0], vec![0.0]).unwrap();
        assert_eq!(a.apply(1, Some(&seq(2, 0, &[9.0, 0.0])), &[1.0]), vec![1.0]);
        assert_eq!(a.rejected(), 1);
        // q must be in the past.
        assert_eq!(a.apply(2, Some(&seq(2, 2, &[9.0, 0.0])), &[1.0]), vec![1.0]);
        let nan = Uplink {
            step: 3,
            command: Command::Sequence {
                q: 2,
                inputs: vec![vec![f64::NAN]],
            },
        };
        assert_eq!(a.apply(3, Some(&nan), &[1.0]), vec![1.0]);
        assert_eq!(a.rejected(), 2);
        // A bad measurement holds the input instead of producing NaN.
        assert_eq!(a.apply(4, None, &[f64::NAN]), vec![1.0]);
        assert!(MpcActuator::new(vec![vec![1.0, 2.0]], &[0.0], vec![0.0]).is_err());
    }

    /// x+ = x + u, stage |x| <= 1 and |u| <= 1, terminal pairs |x| <= 1 and |v| <= 0.2.
    fn monitor() -> Monitor {
        use crate::monitor::{MonitorSet, Rollout};
        let boxed = crate::monitor::scalar_box;
        Monitor::new(&MonitorSet {
            n: 1,
            m: 1,
            pairs: boxed(1.0, 0.2),
            rollout: Some(Rollout {
                a: vec![vec![1.0]],
                b: vec![vec![1.0]],
                stage: boxed(1.0, 1.0),
            }),
            tolerance: 0.0,
            deviation: None,
        })
        .unwrap()
    }

    /// Accepts [0.2, 0.2, 0.2, 0.2, wrap 0.1] at step 1 from x = 0 (rollout 0.2 .. 0.8).
    fn started() -> MpcActuator {
        let mut a =
            MpcActuator::monitored(vec![vec![0.0]], &[0.0], vec![0.0], Some(monitor())).unwrap();
        let u = a.apply(1, Some(&seq(1, 0, &[0.2, 0.2, 0.2, 0.2, 0.1])), &[0.0]);
        assert_eq!(u, vec![0.2]);
        assert!(a.consistent());
        a
    }

    #[test]
    fn after_skipped_ticks_the_rest_of_the_plan_is_checked_at_the_measured_state() {
        // Step 2 skipped; the plant is at 0.4 at step 3: 0.4 + 0.2 + 0.2 = 0.8, the plan holds.
        let mut a = started();
        a.on_skipped(1);
        assert_eq!(a.apply(3, None, &[0.4]), vec![0.2]);
        assert_eq!(
            (a.last_resume(), a.skipped(), a.fallbacks()),
            (Resume::Plan, 1, 0)
        );
        // At 0.9 the rest [0.2, 0.2] reaches 1.3: refused; (0.9, wrap 0.1) is terminal, so the
        // auxiliary law 0.1 + 0 x runs; no on_skipped call: the gap in the steps is enough.
        let mut a = started();
        assert_eq!(a.apply(3, None, &[0.9]), vec![0.1]);
        assert_eq!((a.last_resume(), a.fallbacks()), (Resume::Auxiliary, 1));
        assert!(a.expired());
        // At 1.05 neither: the input 0.2 applied at step 1 is held, also at the next step ...
        let mut a = started();
        assert_eq!(a.apply(3, None, &[1.05]), vec![0.2]);
        assert_eq!(a.last_resume(), Resume::Hold);
        assert!(a.holding());
        assert_eq!(a.apply(4, None, &[1.05]), vec![0.2]);
        // ... a sequence built on the downlink of step 2 is stale (it assumed the plan ran) ...
        assert_eq!(
            a.apply(5, Some(&seq(5, 2, &[-0.1, 0.0])), &[1.0]),
            vec![0.2]
        );
        assert!(!a.consistent() && a.holding());
        // ... one built on the step before, checked from x, ends the hold.
        assert_eq!(
            a.apply(6, Some(&seq(6, 5, &[-0.1, 0.0])), &[0.95]),
            vec![-0.1]
        );
        assert!(a.consistent() && !a.holding());
        // Without a monitor nothing is checked: the plan's entry for step 3 is applied.
        let mut b = MpcActuator::new(vec![vec![0.0]], &[0.0], vec![0.0]).unwrap();
        b.apply(1, Some(&seq(1, 0, &[0.2, 0.2, 0.2, 0.2, 0.1])), &[0.0]);
        b.on_skipped(1);
        assert_eq!(b.apply(3, None, &[1.05]), vec![0.2]);
        assert_eq!(b.last_resume(), Resume::Unchecked);
    }

    #[test]
    fn networked_buffer_holds_the_last_entry() {
        let mut b = SequenceBuffer::new(vec![0.5]).unwrap();
        assert_eq!(b.apply(1, None, &[]), vec![0.5]);
        assert_eq!(b.apply(2, Some(&seq(2, 1, &[1.0, 2.0])), &[]), vec![1.0]);
        assert_eq!(b.apply(3, None, &[]), vec![2.0]);
        assert_eq!(b.apply(9, None, &[]), vec![2.0]);
        assert_eq!(b.status(), vec![2.0]);
    }
}
