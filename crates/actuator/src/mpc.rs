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
        })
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
            // Steps never applied had no packet either.
            self.last_miss = Some(t - 1);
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
        let age = usize::try_from(t - self.buf.start).unwrap_or(usize::MAX);
        let last = self.buf.inputs.len() - 1;
        if age < last {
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
