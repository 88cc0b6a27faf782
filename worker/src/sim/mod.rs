//! The warehouse simulator (DESIGN §2): rapier3d physics, ray-cast sensors, the paper's
//! reward table, and a batched interface ([`VecSim`]) for the trainer.
//!
//! # Contract for the trainer
//! - [`SimConfig`] (serde, `deny_unknown_fields`, documented defaults) and
//!   [`SimConfig::validate`], whose [`ConfigError::field`] names the offending field.
//! - [`VecSim::new`]`(cfg, num_worlds)`; `obs_dim()` (formula in [`obs`]), `act_dim()` = 5,
//!   `num_agents()` = worlds × coalitions. One agent is one coalition: it acts with 5 floats
//!   (UGV a_x, a_y; UAV a_x, a_y, a_z in [−1, 1]) and gets one reward per step (UGV + UAV
//!   parts).
//! - `reset(seed, obs)`, then `step(actions, obs, rewards, terminated, truncated)`.
//!   Each coalition's episode ends and auto-resets on its own (see [`world`]); after a step,
//!   `finished()` lists the [`EpisodeInfo`]s of episodes that ended and `final_obs()` holds
//!   their last observations (bootstrap truncated ones from it); `obs` already holds the new
//!   episodes' first observations.
//! - `terminated` = all targets reached (do not bootstrap); `truncated` = `max_steps`.
//! - Determinism: same config, seed and actions ⇒ the same observations, bit for bit, on one
//!   build. [`Rng`] is the project's seedable, serialisable generator.
//!
//! # Physics
//! Agents are rapier dynamic bodies (rotations locked, no gravity) whose velocity is set
//! from the acceleration action each step; walls and racks are fixed cuboid colliders;
//! collisions are rapier contact-start events (so a long contact counts once); rays are cast
//! against the scene's boxes and balls directly (`ray_scene`), with rapier's hits. One physics step per 0.05 s control step by default
//! (`substeps`); walls are ≥ 0.4 m thick so no agent (≤ 3 m/s, ≤ 0.15 m per step) tunnels.

pub(crate) mod agents;
pub mod bench;
pub mod config;
pub mod config_error;
pub mod episode;
pub mod navigation;
pub mod obs;
pub(crate) mod ray_scene;
pub mod render;
pub mod reward;
pub mod rng;
pub(crate) mod sensors;
pub(crate) mod tags;
mod targets;
pub mod vec_sim;
pub mod warehouse;
pub mod world;

pub use config::{
    BatteryParams, ConfigError, Layout, RewardTable, Scenario, SensorParams, SimConfig,
    SpawnSelection, TargetSelection, UavParams, UgvParams,
};
pub use episode::{Collisions, EpisodeInfo, Target, Trajectory, TrajectoryPoint};
pub use obs::{ACT_DIM, ObsLayout};
pub use reward::RewardEvent;
pub use rng::Rng;
pub use sensors::RayCaster;
pub use vec_sim::{SimError, VecSim, WorldGroup};
pub use warehouse::Warehouse;
pub use world::{CoalitionState, World};
