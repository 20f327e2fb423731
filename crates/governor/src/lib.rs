//! Remote controllers for safeloop.
//!
//! Every controller is a sans-IO state machine ([`Controller`]): it is handed the downlink
//! packet that arrived (if any) and the reference, and returns the command for the next step.

pub mod naive;

pub use naive::Naive;

use wire::{Command, Downlink};

/// A remote controller g(I_t^C).
pub trait Controller: Send {
    /// Short name as used on the command line (`none`, `rg-rr`, ...).
    fn name(&self) -> &'static str;
    /// Computes the command for step `t` (sent during (t-1, t)). `downlink` is the newest packet
    /// that reached the controller since the previous call (gamma_{t-1} = 1 means the packet of
    /// step t-1 is here); `r` is the desired reference r_t.
    fn compute(&mut self, t: u64, downlink: Option<&Downlink>, r: &[f64]) -> Command;
}
