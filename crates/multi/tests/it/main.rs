//! Integration tests of the multi-agent RG.

mod common;
mod smoke;
