//! Estimation over lossy links, without IO.
//!
//! Thesis chapter 2 (heavy tails of the estimation error with intermittent observations):
//! - [`intermittent`]: the constant-gain and the time-varying optimal estimator (2.4-2.7).
//! - [`lyapunov`]: the Lyapunov exponent, exact for scalar systems (Theorem 2.2), estimated with
//!   a confidence interval for vector systems, and the bound (2.9).
//! - [`mean_square`]: the mean-square condition (2.10), its vector form and gamma_c.
//! - [`tail`]: the Kesten/Goldie tail equation (2.15), the Hill estimator, the log-log CCDF fit
//!   and the comparison against a Gaussian of the same variance.
//!
//! Thesis chapter 6 (sensor power allocation with multi-packet reception and SIC):
//! - [`channel`]: Rayleigh fading, power levels, the simple and the SIC receiver (6.9-6.14).
//! - [`arrivals`]: arrival probabilities, closed forms for N = 2 and numerical integration.
//! - [`kalman`]: the information-form Kalman filter with intermittent partial observations.
//! - [`policy`]: the power allocation policies (6.3-6.6) and the systems of 6.6.
//!
//! [`stats`] holds the small statistics every module shares.

pub mod arrivals;
pub mod channel;
pub mod error;
pub mod intermittent;
pub mod kalman;
pub mod lyapunov;
pub mod mean_square;
pub mod policy;
pub mod stats;
pub mod tail;

pub use error::EstimationError;
