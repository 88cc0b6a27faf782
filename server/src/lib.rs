//! Coalition's server: gRPC API, REST dashboard, SQLite queue, worker supervision and the CLI.
//!
//! Main design choice: one binary, `coalition`, for everything a user runs; the simulator and
//! trainer live in the `coalition-worker` library and are reached only through it.

pub mod cli;
