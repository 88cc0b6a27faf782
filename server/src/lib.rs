//! Coalition's server: gRPC API, REST dashboard, queue and store (SQLite or PostgreSQL), worker supervision and the CLI.
//!
//! Main design choice: one binary, `coalition`, for everything a user runs; the simulator and
//! trainer live in the `coalition-worker` library and are reached only through it. Inside the
//! server, the store and the queue have their own types; protobuf stops in [`grpc`], HTTP in
//! [`rest`].

pub mod app;
pub mod bench;
pub mod changes;
pub mod cli;
pub mod client;
pub mod console;
pub mod datasets;
pub mod error;
pub mod grpc;
pub mod load;
pub mod policy_files;
pub mod queue;
pub mod quickstart;
pub mod resources;
pub mod rest;
pub mod state;
pub mod store;
pub mod supervisor;
pub mod telemetry;
pub mod tls;
