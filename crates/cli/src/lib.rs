//! safeloop's command-line library: the closed-loop simulator, the controller registry, plots.

pub mod cmd_moas;
pub mod cmd_netem;
pub mod cmd_record;
pub mod cmd_replay;
pub mod cmd_setup;
pub mod cmd_trace;
pub mod controllers;
pub mod demo;
pub mod error;
pub mod plot;
pub mod sim;
