//! The naive design: the reference is sent as the input, whatever the network does.

use wire::{Command, Downlink};

use crate::Controller;

/// Sends r_t every step; with a zero-order hold this is what most networked systems do today.
#[derive(Debug, Default, Clone)]
pub struct Naive;

impl Controller for Naive {
    fn name(&self) -> &'static str {
        "none"
    }
    fn compute(&mut self, _t: u64, _downlink: Option<&Downlink>, r: &[f64]) -> Command {
        Command::Input(r.to_vec())
    }
}
