//! Demonstrations (DESIGN §3): the scripted demonstrator that plays the paper's human
//! operator, the τ_E recorder for the Fig. 4 scenarios, and the versioned dataset format.
//!
//! # Contract for the trainer
//! - [`record_default`]`(seed)` records the default τ_E in-process (40 completed episodes,
//!   10 per scenario a–d, ≈ 20 s on one core).
//! - [`Dataset::load`]`(path, &expected_layout)` refuses another observation layout and any
//!   truncated or corrupt file; [`Dataset::pairs`] iterates the (observation, action) rows,
//!   [`Dataset::episodes`] gives the boundaries.

pub mod dataset;
pub mod demonstrator;
pub mod record;

pub use dataset::{Dataset, DatasetError, DatasetHeader, EpisodeMeta, ScenarioSummary};
pub use demonstrator::Demonstrator;
pub use record::{
    DemoEpisode, RecordConfig, RecordError, episode_seed, record, record_default, run_episode,
};
