//! The trainer (`rl`): IADRL and its baselines PPO, GAIL and BC on candle, behind one
//! [`Trainer`] driven by an [`ExperimentConfig`].
//!
//! Main design choice: the simulator is reached only through the [`env::VecEnv`] trait
//! (**architecture invariant**: nothing in `rl` except [`sim_env`] names `sim`'s types, and
//! `rl` knows nothing of gRPC or the database). Metrics leave through [`MetricSink`].
//! Paper: Zhang et al., "IADRL", IEEE Access 2020 (§III, Algorithm 1); equations are cited by
//! number where they are implemented.

pub mod bc;
pub mod bench;
pub mod checkpoint;
pub mod config;
pub mod dagger;
pub mod data;
pub mod drive;
pub mod env;
pub mod error;
pub mod eval;
pub mod expert;
pub mod footprint;
pub mod gail;
pub mod gaussian;
pub mod iadrl;
pub mod metrics;
pub mod nn;
pub mod normalizer;
pub mod onnx;
pub mod optim;
pub mod plot;
pub mod policy;
pub mod ppo;
pub(crate) mod replicas;
pub mod rng;
pub(crate) mod rollout;
pub mod sim_env;
pub mod trainer;

pub use config::{
    BcConfig, ConfigError, DatasetConfig, DemoSource, DiscriminatorConfig, ExperimentConfig,
    MlpConfig, NetworkConfig, PpoConfig,
};
pub use env::{EnvGroup, EpisodeStats, VecEnv};
pub use error::TrainError;
pub use eval::EvalReport;
pub use gail::RewardForm;
pub use iadrl::Algorithm;
pub use metrics::{EpisodeSummary, JsonlSink, MetricSink, NullSink, VecSink, keys};
pub use trainer::{ExpertData, IterationSummary, Trainer};
