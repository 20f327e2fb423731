//! The integration tests of this crate, one binary: a module per subject.

mod common;
mod exit_codes;
mod moas;
mod moas_minimal;
mod mpc;
mod mpc_dense;
mod node;
mod node_handshake;
mod rg_equivalence;
