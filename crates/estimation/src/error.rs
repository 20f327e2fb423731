//! The one error type of the crate.

/// Why an analysis refused its parameters or could not finish.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimationError {
    /// A parameter outside its domain; `name` is the parameter as the caller calls it.
    #[error("{name}: {reason}")]
    Parameter {
        /// The parameter (`arrival`, `alpha`, ...).
        name: String,
        /// Why it was rejected.
        reason: String,
    },
    /// Matrices whose shapes do not fit together.
    #[error("dimension mismatch: {0}")]
    Dimension(String),
    /// A quantity that does not exist for these parameters (e.g. no positive tail exponent).
    #[error("{0}")]
    Undefined(String),
    /// A numerical procedure that did not converge or met a singular matrix.
    #[error("numerical failure: {0}")]
    Numerical(String),
}

impl EstimationError {
    /// The process exit code: 2 for parameters the user chose, 1 for a numerical failure.
    pub fn exit_code(&self) -> u8 {
        match self {
            EstimationError::Parameter { .. }
            | EstimationError::Dimension(_)
            | EstimationError::Undefined(_) => 2,
            EstimationError::Numerical(_) => 1,
        }
    }

    /// A bad value of parameter `name`.
    pub fn parameter(name: impl Into<String>, reason: impl Into<String>) -> Self {
        EstimationError::Parameter {
            name: name.into(),
            reason: reason.into(),
        }
    }
}

/// Refuses a probability outside [0, 1] (or not finite).
pub(crate) fn check_probability(name: &str, p: f64) -> Result<(), EstimationError> {
    if p.is_finite() && (0.0..=1.0).contains(&p) {
        Ok(())
    } else {
        Err(EstimationError::parameter(
            name,
            format!("{p} is not a probability in [0, 1]"),
        ))
    }
}

/// Refuses a value that is not finite and strictly positive.
pub(crate) fn check_positive(name: &str, v: f64) -> Result<(), EstimationError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(EstimationError::parameter(
            name,
            format!("{v} is not a finite positive number"),
        ))
    }
}

/// Refuses a value that is not finite and non-negative.
pub(crate) fn check_non_negative(name: &str, v: f64) -> Result<(), EstimationError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(EstimationError::parameter(
            name,
            format!("{v} is not a finite non-negative number"),
        ))
    }
}
