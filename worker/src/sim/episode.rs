//! Per-episode outcome records: what the trainer logs (DESIGN §4 metrics) and what
//! `coalition render` draws.

use super::config::Layout;
use serde::{Deserialize, Serialize};

/// Contact-start counts, split by agent and by what was hit.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Collisions {
    /// UGV hit an obstacle.
    pub ugv_obstacle: u32,
    /// UGV hit another coalition's agent.
    pub ugv_agent: u32,
    /// UAV hit an obstacle.
    pub uav_obstacle: u32,
    /// UAV hit another coalition's agent.
    pub uav_agent: u32,
}

impl Collisions {
    /// All four counts summed.
    pub fn total(&self) -> u32 {
        self.ugv_obstacle + self.ugv_agent + self.uav_obstacle + self.uav_agent
    }
}

/// One target of a coalition.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Target {
    /// Position, m (world frame).
    pub pos: [f32; 3],
    /// Above the UGV's reach: only the UAV can reach it.
    pub high: bool,
    /// Reached this episode.
    pub reached: bool,
}

/// Positions of a coalition's two agents after one control step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryPoint {
    /// UGV centre, m.
    pub ugv: [f32; 3],
    /// UAV centre, m.
    pub uav: [f32; 3],
    /// Whether the UAV is docked on the UGV.
    pub docked: bool,
}

/// A recorded episode path (when `record_trajectory` is on), enough to draw it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    /// Layout the episode ran in.
    pub layout: Layout,
    /// The coalition's targets (with their final reached flags).
    pub targets: Vec<Target>,
    /// One point at reset, then one per step.
    pub points: Vec<TrajectoryPoint>,
}

/// The outcome of one finished episode of one coalition.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeInfo {
    /// World index in the `VecSim`.
    pub world: usize,
    /// Coalition index within the world.
    pub coalition: usize,
    /// Agent index = world · coalitions + coalition (row in the flat buffers).
    pub agent: usize,
    /// Sum of the coalition's extrinsic rewards.
    pub episode_return: f32,
    /// Control steps.
    pub steps: usize,
    /// All targets reached (`terminated`); the paper's task completion.
    pub success: bool,
    /// Ended by reaching all targets.
    pub terminated: bool,
    /// Ended by `max_steps`.
    pub truncated: bool,
    /// Contact-start counts.
    pub collisions: Collisions,
    /// Targets in the episode.
    pub targets_total: u32,
    /// Targets reached.
    pub targets_reached: u32,
    /// Bad-target events (UAV entering a low target's radius).
    pub bad_targets: u32,
    /// Steps the UAV spent airborne and enabled.
    pub uav_airborne_steps: u32,
    /// The battery ran out and disabled the UAV.
    pub battery_failure: bool,
    /// The path, when `record_trajectory` is on.
    pub trajectory: Option<Trajectory>,
}
