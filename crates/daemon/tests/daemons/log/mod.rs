//! Run logs: every record type round-trips and matches its JSON Schema (in the subset Foxglove
//! reads), and a log cut short, at any byte or by SIGKILL, still yields what was flushed.
//!
//! One module per concern: `samples` (a value of every record type),
//! `schema` (the samples against their schemas, Foxglove's rules), `round_trip` (write, read
//! back, errors) and `durability` (cut files, flushes, SIGKILL).

mod durability;
mod never_overwrite;
mod round_trip;
mod samples;
mod schema;
