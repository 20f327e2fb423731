//! Reference Governors over lossy links (thesis 3.5): Reference Reset with a zero-order hold,
//! Additive Update with an integrator, and the event-based baseline of 3.8.

mod additive;
mod core;
mod dense;
mod design;
mod event;
mod lazy;
mod reset;

pub use additive::{AU_EXACT_COST_LIMIT, AdditiveUpdate};
pub use core::RgOptions;
pub use design::{BRUTE_FORCE_LIMIT, RgDesign, WorstCase};
pub use event::EventRg;
pub use reset::ReferenceReset;
