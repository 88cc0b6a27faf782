//! End-to-end tests: start the real `coalition` binary (server, supervised and stand-alone
//! worker processes) on a fresh temp data directory and talk gRPC and HTTP to it as a client
//! would.

mod cancel;
mod cli;
mod dashboard;
mod datasets;
mod helpers;
mod lifecycle;
mod openapi;
mod resilience;
mod scale_out;
mod tenancy;
mod tls;
mod validation;
