//! The trainer's integration tests: golden maths, config validation, checkpoint/resume
//! equivalence, and small learning tests (toy environment and the real simulator).

mod checkpoint;
mod config;
mod golden;
mod interrupt;
mod learning_sim;
mod learning_toy;
mod onnx;
mod threads;
mod toy;
