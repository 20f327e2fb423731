//! The estimator with intermittent observations (thesis 2.1, eqs. 2.4-2.7): constant gain and
//! the time-varying optimal gain (Kalman filtering with intermittent observations), scalar and
//! vector systems.
//!
//! The estimator is x̂(t+1) = A x̂(t) + gamma_t K_t (y_t - C x̂(t)). Eq. 2.4 prints a minus
//! before gamma_t K_t; only the plus sign gives the error dynamics (2.6) it derives,
//! e(t+1) = (A - gamma_t K_t C) e(t) + w_t - gamma_t K_t v_t, which is what is simulated here.

use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::error::{EstimationError, check_non_negative, check_probability};

/// Where the arrival sequence gamma_t comes from.
#[derive(Debug, Clone, Copy)]
pub enum Arrivals<'a> {
    /// I.i.d. Bernoulli arrivals with this arrival rate (thesis 2.1).
    Bernoulli(f64),
    /// A recorded sequence (e.g. a trace's link column), repeated when the run is longer.
    Sequence(&'a [bool]),
}

impl Arrivals<'_> {
    /// Refuses a rate outside [0, 1] and an empty sequence.
    pub fn validate(&self) -> Result<(), EstimationError> {
        match self {
            Arrivals::Bernoulli(g) => check_probability("arrival", *g),
            Arrivals::Sequence([]) => Err(EstimationError::parameter(
                "arrivals",
                "the arrival sequence is empty",
            )),
            Arrivals::Sequence(_) => Ok(()),
        }
    }

    /// The long-run arrival rate: the Bernoulli mean or the sequence's fraction of arrivals.
    pub fn rate(&self) -> f64 {
        match self {
            Arrivals::Bernoulli(g) => *g,
            Arrivals::Sequence(s) => s.iter().filter(|&&b| b).count() as f64 / s.len() as f64,
        }
    }

    /// gamma_t, drawing from `rng` for Bernoulli arrivals.
    fn at(&self, t: usize, rng: &mut ChaCha8Rng) -> bool {
        match self {
            Arrivals::Bernoulli(g) => rng.random::<f64>() < *g,
            Arrivals::Sequence(s) => s[t % s.len()],
        }
    }
}

/// A scalar system x+ = a x + w, y = c x + v with a constant-gain estimator (eq. 2.7).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScalarEstimator {
    /// State coefficient A.
    pub a: f64,
    /// Output coefficient C.
    pub c: f64,
    /// Estimator gain K.
    pub k: f64,
    /// Process noise variance Q.
    pub q: f64,
    /// Measurement noise variance R.
    pub r: f64,
}

impl ScalarEstimator {
    /// The thesis' toy system (2.2): C = 1, Q = 1, R = 0, and K chosen so that A - KC = `a_kc`.
    pub fn toy(a: f64, a_kc: f64) -> Self {
        ScalarEstimator {
            a,
            c: 1.0,
            k: a - a_kc,
            q: 1.0,
            r: 0.0,
        }
    }

    /// Refuses non-finite coefficients and negative variances.
    pub fn validate(&self) -> Result<(), EstimationError> {
        for (name, v) in [("a", self.a), ("c", self.c), ("k", self.k)] {
            if !v.is_finite() {
                return Err(EstimationError::parameter(
                    name,
                    format!("{v} is not finite"),
                ));
            }
        }
        check_non_negative("q", self.q)?;
        check_non_negative("r", self.r)
    }

    /// A - KC: the error's multiplier when a measurement arrives.
    pub fn closed_loop(&self) -> f64 {
        self.a - self.k * self.c
    }

    /// `steps` errors e_t after `burn_in` discarded steps, from e_0 = 0.
    pub fn simulate(
        &self,
        arrivals: Arrivals<'_>,
        burn_in: usize,
        steps: usize,
        seed: u64,
    ) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (sq, sr, f) = (self.q.sqrt(), self.r.sqrt(), self.closed_loop());
        let mut e = 0.0f64;
        let mut out = Vec::with_capacity(steps);
        for t in 0..burn_in + steps {
            if t >= burn_in {
                out.push(e);
            }
            let w: f64 = sq * rng.sample::<f64, _>(StandardNormal);
            e = if arrivals.at(t, &mut rng) {
                let v: f64 = sr * rng.sample::<f64, _>(StandardNormal);
                f * e + w - self.k * v
            } else {
                self.a * e + w
            };
        }
        out
    }
}

/// A vector system x+ = A x + w, y = C x + v (noise covariances Q, R) and its estimator gain.
#[derive(Debug, Clone, PartialEq)]
pub struct VectorSystem {
    /// State matrix A (n x n).
    pub a: DMatrix<f64>,
    /// Output matrix C (p x n).
    pub c: DMatrix<f64>,
    /// Process noise covariance Q (n x n).
    pub q: DMatrix<f64>,
    /// Measurement noise covariance R (p x p).
    pub r: DMatrix<f64>,
}

/// Which gain the vector estimator uses.
#[derive(Debug, Clone, PartialEq)]
pub enum Gain {
    /// A constant gain K (n x p), eq. 2.7.
    Constant(DMatrix<f64>),
    /// The time-varying optimal gain K_t = A P C' (C P C' + R)^-1 with the modified Riccati
    /// recursion of intermittent observations, from P_0 = Q.
    Optimal,
}

impl VectorSystem {
    /// Refuses shapes that do not fit.
    pub fn validate(&self) -> Result<(), EstimationError> {
        let n = self.a.nrows();
        let p = self.c.nrows();
        let ok = self.a.is_square()
            && self.c.ncols() == n
            && self.q.shape() == (n, n)
            && self.r.shape() == (p, p);
        if ok && n > 0 {
            Ok(())
        } else {
            Err(EstimationError::Dimension(format!(
                "A {:?}, C {:?}, Q {:?}, R {:?}",
                self.a.shape(),
                self.c.shape(),
                self.q.shape(),
                self.r.shape()
            )))
        }
    }

    /// The steady-state predictor gain K = A P C' (C P C' + R)^-1 of the Riccati equation with
    /// every measurement received (the constant gain of a plant file).
    pub fn predictor_gain(&self) -> Result<DMatrix<f64>, EstimationError> {
        let mut p = self.q.clone();
        for _ in 0..100_000 {
            let next = mare_step(self, &p, 1.0)?;
            let diff = (&next - &p).abs().max();
            p = next;
            if diff <= 1e-12 * (1.0 + p.abs().max()) {
                return gain(self, &p);
            }
            if !p.iter().all(|v| v.is_finite()) {
                break;
            }
        }
        Err(EstimationError::Numerical(
            "the Riccati equation did not converge: is (A, C) detectable?".into(),
        ))
    }

    /// The norms |e_t| of `steps` errors after `burn_in` steps, from e_0 = 0, with `gain`.
    pub fn simulate_norms(
        &self,
        gain_kind: &Gain,
        arrivals: Arrivals<'_>,
        burn_in: usize,
        steps: usize,
        seed: u64,
    ) -> Result<Vec<f64>, EstimationError> {
        self.validate()?;
        let n = self.a.nrows();
        let p = self.c.nrows();
        let sq = sqrt_psd(&self.q);
        let sr = sqrt_psd(&self.r);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut e = DVector::<f64>::zeros(n);
        let mut cov = self.q.clone();
        let mut out = Vec::with_capacity(steps);
        for t in 0..burn_in + steps {
            if t >= burn_in {
                out.push(e.norm());
            }
            let w = &sq * DVector::<f64>::from_fn(n, |_, _| rng.sample(StandardNormal));
            let arrived = arrivals.at(t, &mut rng);
            let k = match gain_kind {
                Gain::Constant(k) => k.clone(),
                Gain::Optimal => {
                    let k = gain(self, &cov)?;
                    cov = mare_step(self, &cov, if arrived { 1.0 } else { 0.0 })?;
                    k
                }
            };
            e = if arrived {
                let v = &sr * DVector::<f64>::from_fn(p, |_, _| rng.sample(StandardNormal));
                (&self.a - &k * &self.c) * &e + w - k * v
            } else {
                &self.a * &e + w
            };
        }
        Ok(out)
    }
}

/// K = A P C' (C P C' + R)^-1.
fn gain(sys: &VectorSystem, p: &DMatrix<f64>) -> Result<DMatrix<f64>, EstimationError> {
    let s = &sys.c * p * sys.c.transpose() + &sys.r;
    let inv = s
        .clone()
        .try_inverse()
        .ok_or_else(|| EstimationError::Numerical("C P C' + R is singular".into()))?;
    Ok(&sys.a * p * sys.c.transpose() * inv)
}

/// One step of the (modified) Riccati recursion with arrival weight `g` in [0, 1]:
/// P+ = A P A' + Q - g A P C' (C P C' + R)^-1 C P A' (g = gamma_t for a realization, g = the
/// arrival rate for the expected recursion, eq. (6.8) after (6.7) by the inversion lemma).
pub fn mare_step(
    sys: &VectorSystem,
    p: &DMatrix<f64>,
    g: f64,
) -> Result<DMatrix<f64>, EstimationError> {
    let apa = &sys.a * p * sys.a.transpose() + &sys.q;
    if g == 0.0 {
        return Ok(apa);
    }
    let k = gain(sys, p)?;
    let next = apa - g * &k * &sys.c * p * sys.a.transpose();
    Ok((&next + next.transpose()) * 0.5)
}

/// The symmetric square root V diag(sqrt(max(l, 0))) V' of a covariance matrix.
pub fn sqrt_psd(m: &DMatrix<f64>) -> DMatrix<f64> {
    let sym = (m + m.transpose()) * 0.5;
    let eig = sym.symmetric_eigen();
    let d = DMatrix::from_diagonal(&eig.eigenvalues.map(|l| l.max(0.0).sqrt()));
    &eig.eigenvectors * d * eig.eigenvectors.transpose()
}
