//! The integration tests of the `sim` crate, one binary: modules by subject.

mod designs;
mod golden;
