//! The trainer's random numbers: the project's seedable, serialisable SplitMix64 generator
//! (`sim::rng`), shared so that one generator type is checkpointed everywhere.

pub use crate::sim::rng::Rng;
