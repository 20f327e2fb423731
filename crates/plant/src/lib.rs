//! Plant models for safeloop.

pub mod builtin;
pub mod discretize;
pub mod disturbance;
pub mod file;
pub mod lqr;
pub mod model;
pub mod process;
pub mod segway;

pub use builtin::Loop;
pub use disturbance::{Disturbance, DisturbanceMode};
pub use model::{LinearModel, LinearPlant, Plant};
pub use process::PlantProcess;

/// Errors raised while building or validating a plant model.
#[derive(Debug, thiserror::Error)]
pub enum PlantError {
    /// A matrix has the wrong shape.
    #[error("model `{model}`: field {field} has dimension {found}, expected {expected}")]
    Dimension {
        model: String,
        field: String,
        expected: String,
        found: String,
    },
    /// A matrix entry is NaN or infinite.
    #[error("model `{model}`: field {field} entry ({row}, {col}) is {value}, not a finite number")]
    NonFinite {
        model: String,
        field: String,
        row: usize,
        col: usize,
        value: f64,
    },
    /// A model file cannot be read or parsed.
    #[error("plant file {path}: {reason}")]
    File { path: String, reason: String },
    /// A field has an invalid value.
    #[error("model `{model}`: field {field}: {reason}")]
    Invalid {
        model: String,
        field: String,
        reason: String,
    },
    /// A numerical routine (expm, logm, Riccati, pole placement, ...) could not produce a result.
    #[error("{operation}: {reason}")]
    Numerical { operation: String, reason: String },
    /// A builtin plant name that does not exist.
    #[error("unknown plant `{name}`; known plants: {}, or a model file `*.toml`", .known.join(", "))]
    UnknownPlant { name: String, known: Vec<String> },
}
