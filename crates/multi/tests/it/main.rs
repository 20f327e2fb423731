//! Integration tests of the multi-agent RG, one binary: a module per subject.

mod baselines;
mod common;
mod design;
mod invariants;
mod monitor;
mod safety;
