//! The reports `analyze tails` and `analyze power` print and draw.

use std::str::FromStr;

use estimation::channel::Receiver;
use estimation::policy::Hardware;
use estimation::policy::bounds::ExistenceBounds;
use estimation::stats::Interval;
use estimation::tail::{GaussianComparison, TailEstimates};
use serde::Serialize;

/// Arrival-rate thresholds of the scalar system.
#[derive(Debug, Serialize)]
pub struct Thresholds {
    /// Rate above which the error converges in distribution (Lyapunov exponent < 0).
    pub lyapunov: Option<f64>,
    /// Rate above which the constant-gain estimator is mean-square stable (2.10).
    pub mean_square: Option<f64>,
    /// gamma_c of the optimal estimator (1 - 1/A^2 for a scalar system).
    pub gamma_c: Option<f64>,
}

/// The report of `safeloop analyze tails`.
#[derive(Debug, Serialize)]
pub struct TailsReport {
    /// `scalar` or the plant file.
    pub system: String,
    /// Scalar A, when scalar.
    pub a: Option<f64>,
    /// Scalar A - KC, when scalar.
    pub a_kc: Option<f64>,
    /// The arrival rate (the trace's fraction of arrivals when a trace is used).
    pub arrival: f64,
    /// `bernoulli` or `trace:FILE:LINK`.
    pub arrivals: String,
    /// The Lyapunov exponent: exact for a scalar system with i.i.d. arrivals (Theorem 2.2),
    /// otherwise the estimate of `lyapunov_interval`.
    pub lyapunov_exponent: f64,
    /// The 95 % interval of the estimated exponent (`null` when exact).
    pub lyapunov_interval: Option<Interval>,
    /// The bound mu of condition (2.9).
    pub lyapunov_bound: f64,
    /// Whether the error converges to a stationary distribution (exponent < 0).
    pub bounded_in_probability: bool,
    /// (1-gamma) A^2 + gamma (A-KC)^2, or the spectral radius of the second-moment map.
    pub ms_factor: f64,
    /// Mean-square stable (ms_factor < 1; for a trace, with i.i.d. arrivals at its rate).
    pub ms_stable: bool,
    /// Rate thresholds (scalar systems).
    pub thresholds: Option<Thresholds>,
    /// The solution of the tail equation (2.15) (scalar, i.i.d. arrivals, stationary).
    pub tail_exponent: Option<f64>,
    /// Hill and log-log estimates of the tail exponent from the simulated run.
    pub estimates: Option<TailEstimates>,
    /// The Hill estimate (same as `estimates.hill`).
    pub hill: Option<Interval>,
    /// The run's 1e-4 quantile of |e| against the Gaussian of the same variance.
    pub gaussian_1e4: Option<GaussianComparison>,
    /// Simulated steps.
    pub steps: u64,
    /// Seed.
    pub seed: u64,
}

/// The planning horizon of the policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Horizon {
    /// K = 1: minimize C(P, u) at the exact covariance (6.4-6.5, Fig. 6.8).
    OneStep,
    /// K stages of backward induction on the covariance grid, first-stage action applied.
    Finite(usize),
    /// Discounted infinite horizon: value iteration on the grid, lookup policy (6.3, 6.6).
    Infinite,
}

impl FromStr for Horizon {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "one-step" | "1" => Ok(Horizon::OneStep),
            "infinite" => Ok(Horizon::Infinite),
            k => match k.parse::<usize>() {
                Ok(k) if k >= 2 => Ok(Horizon::Finite(k)),
                _ => Err(format!(
                    "`{s}`: expected one-step, infinite or a horizon K >= 1"
                )),
            },
        }
    }
}

/// One simulated point of a policy's curve.
#[derive(Debug, Clone, Serialize)]
pub struct CurvePoint {
    /// Power weight mu.
    pub mu: f64,
    /// Mean total transmit power over P_max.
    pub mean_power: f64,
    /// Mean Tr P(t+1|t).
    pub mean_trace: f64,
    /// Fraction of slots with simultaneous transmissions.
    pub simultaneous: f64,
    /// Long-run average one-step cost: mean trace + mu * mean power.
    pub average_cost: f64,
    /// Value-iteration iterations (infinite horizon).
    pub vi_iterations: Option<usize>,
    /// Value-iteration residual max |V_k+1 - V_k| (infinite horizon).
    pub vi_residual: Option<f64>,
}

/// A policy's curve over mu.
#[derive(Debug, Clone, Serialize)]
pub struct Curve {
    /// "SIC (M = 4)", "Simple rc (M = 4)", "Simple tx".
    pub name: String,
    /// Receiver.
    pub receiver: Receiver,
    /// Hardware.
    pub hardware: Hardware,
    /// The points, one per mu.
    pub points: Vec<CurvePoint>,
    /// Mean trace interpolated at mean power 1 (`null` outside the curve's range).
    pub trace_at_power_1: Option<f64>,
}

/// The report of `safeloop analyze power`.
#[derive(Debug, Serialize)]
pub struct PowerReport {
    /// System name.
    pub system: String,
    /// alpha.
    pub alpha: f64,
    /// sigma^2.
    pub noise: f64,
    /// Q = q I.
    pub q: f64,
    /// R.
    pub r: f64,
    /// beta.
    pub beta: f64,
    /// The horizon.
    pub horizon: Horizon,
    /// Lemma 6.1 for J = all sensors, simple receiver.
    pub bounds_simple: ExistenceBounds,
    /// Lemma 6.1 for J = all sensors, SIC receiver.
    pub bounds_sic: ExistenceBounds,
    /// The curves.
    pub policies: Vec<Curve>,
    /// SIC's mean trace over Simple rc's at mean power 1 (with --compare).
    pub sic_over_simple_rc_at_power_1: Option<f64>,
}
