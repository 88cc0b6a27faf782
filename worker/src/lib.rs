//! Coalition's worker: the rapier3d warehouse simulator (`sim`), the scripted demonstrator
//! (`demo`), the candle trainer (`rl`) and the job loop that talks to the server over gRPC.
//!
//! Main design choice: `sim` and `rl` are plain synchronous libraries with no knowledge of the
//! service; only `job` speaks gRPC, so everything else can be tested and benchmarked alone.

pub mod demo;
pub mod interrupt;
pub mod job;
pub mod lab;
pub mod rl;
pub mod sim;
mod simd;
pub mod threads;
