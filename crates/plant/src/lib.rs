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
        /// Name of the model being validated.
        model: String,
        /// The offending matrix or vector (`A`, `Bw`, `h`, ...).
        field: String,
        /// Shape the model's dimensions call for, e.g. `4x1`.
        expected: String,
        /// Shape actually given.
        found: String,
    },
    /// A matrix entry is NaN or infinite.
    #[error("model `{model}`: field {field} entry ({row}, {col}) is {value}, not a finite number")]
    NonFinite {
        /// Name of the model being validated.
        model: String,
        /// The matrix or vector holding the entry.
        field: String,
        /// Zero-based row of the entry.
        row: usize,
        /// Zero-based column of the entry.
        col: usize,
        /// The non-finite value found there.
        value: f64,
    },
    /// A model file whose text cannot be parsed.
    #[error("plant file {path}: {reason}")]
    File {
        /// Path of the model file.
        path: String,
        /// What the parser rejected.
        reason: String,
    },
    /// A model file that cannot be read (missing, permissions, ...).
    #[error("plant file {path}: cannot be read")]
    Read {
        /// Path of the model file.
        path: String,
        /// The I/O error that stopped the read.
        #[source]
        source: std::io::Error,
    },
    /// A field has an invalid value.
    #[error("model `{model}`: field {field}: {reason}")]
    Invalid {
        /// Name of the model being validated.
        model: String,
        /// The field whose value is rejected.
        field: String,
        /// Why the value is rejected.
        reason: String,
    },
    /// A numerical routine (expm, logm, Riccati, pole placement, ...) could not produce a result.
    #[error("{operation}: {reason}")]
    Numerical {
        /// The routine that failed.
        operation: String,
        /// Why it failed.
        reason: String,
    },
    /// A builtin plant name that does not exist.
    #[error("unknown plant `{name}`; known plants: {}, or a model file `*.toml`", .known.join(", "))]
    UnknownPlant {
        /// The name asked for.
        name: String,
        /// The builtin names that exist, listed in the message.
        known: Vec<String>,
    },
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
