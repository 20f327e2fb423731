//! The integration tests of this crate, one binary: a module per subject.

mod adversary;
mod engine;
mod monitor_set;
mod mpc_closed_loop;
mod mpc_networked;
mod mpc_nonlinear;
mod mpc_robust;
mod mpc_sim;
mod rg_comparisons;
mod rg_exhaustive;
mod rg_nonlinear;
mod rg_nonlinear_margins;
mod rg_properties;
mod rg_random;
