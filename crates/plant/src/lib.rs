//! Plant models for safeloop.

pub mod builtin;
pub mod discretize;
pub mod disturbance;
pub mod file;
pub mod lqr;
pub mod model;
pub mod process;
pub mod segway;
mod thesis;
pub mod violation;

pub use disturbance::{Disturbance, DisturbanceMode};
pub use model::{LinearModel, LinearPlant, Plant};
pub use process::PlantProcess;
pub use thesis::Loop;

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
    /// A model file whose text cannot be parsed.
    #[error("plant file {path}: {reason}")]
    File { path: String, reason: String },
    /// A model file that cannot be read (missing, permissions, ...).
    #[error("plant file {path}: cannot be read")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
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

impl PlantError {
    /// The process exit code this error calls for: 2 when the model, its file or a name given
    /// by the user is at fault, 1 when a numerical routine failed on a valid model.
    pub fn exit_code(&self) -> u8 {
        match self {
            PlantError::Dimension { .. }
            | PlantError::NonFinite { .. }
            | PlantError::File { .. }
            | PlantError::Read { .. }
            | PlantError::Invalid { .. }
            | PlantError::UnknownPlant { .. } => 2,
            PlantError::Numerical { .. } => 1,
        }
    }
}
