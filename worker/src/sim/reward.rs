//! Reward events (paper Table 1) and their values from the configured [`RewardTable`].
//!
//! The world reports what happened as `RewardEvent`s; this module is the one place that
//! turns an event into a number, so a test can check each event against its table entry.

use super::config::RewardTable;

/// Something that earns or costs reward for a coalition.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RewardEvent {
    /// A control step passed (the UGV's cost, every step).
    UgvStep,
    /// An airborne, enabled UAV flew this step.
    UavStep,
    /// The UGV reached a low target.
    UgvTarget,
    /// An airborne UAV entered the radius of a low (bad) target (a docked UAV does not scan;
    /// the target stays the UGV's to reach).
    UavBadTarget,
    /// The UAV reached a high (good) target.
    UavGoodTarget,
    /// Contact start between the UAV and a wall, rack, pillar, pallet or the ceiling
    /// (touching the floor is landing, not a collision).
    UavObstacleCollision,
    /// Contact start between the UAV and another coalition's agent.
    UavAgentCollision,
    /// Contact start between the UGV and an obstacle.
    UgvObstacleCollision,
    /// Contact start between the UGV and another coalition's agent.
    UgvAgentCollision,
    /// The last of the coalition's targets was reached.
    AllTargetsReached,
}

impl RewardTable {
    /// The configured value of `event`.
    pub fn value(&self, event: RewardEvent) -> f32 {
        match event {
            RewardEvent::UgvStep => self.ugv_step,
            RewardEvent::UavStep => self.uav_step,
            RewardEvent::UgvTarget => self.ugv_target,
            RewardEvent::UavBadTarget => self.uav_bad_target,
            RewardEvent::UavGoodTarget => self.uav_good_target,
            RewardEvent::UavObstacleCollision => self.uav_obstacle_collision,
            RewardEvent::UavAgentCollision => self.uav_agent_collision,
            RewardEvent::UgvObstacleCollision => self.ugv_obstacle_collision,
            RewardEvent::UgvAgentCollision => self.ugv_agent_collision,
            RewardEvent::AllTargetsReached => self.final_reward,
        }
    }
}
