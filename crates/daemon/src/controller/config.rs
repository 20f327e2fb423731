//! The `[controller]` section of the controller daemon's configuration: the typed section of
//! the `sim` crate (`sim::config`), which `safeloop sim`, `replay`, `setup` and the plots share
//! with the daemon, resolved here with errors that name the configuration file.

use std::path::Path;

pub use sim::config::{ControllerSection, Design, META_PERIOD, META_SECTION};

use crate::shell::{ShellError, field};

/// Checks `[controller]` for a loop of period `period_s` seconds; `origin` names the file in
/// messages and anchors a relative model path.
pub fn design(
    section: &ControllerSection,
    period_s: f64,
    origin: &Path,
) -> Result<Design, ShellError> {
    section
        .resolve(period_s, origin)
        .map_err(|e| field(origin, e.field, e.reason))
}
