//! The trainer's view of an environment: a batched, auto-resetting `VecEnv` over flat `f32`
//! buffers. `rl` sees the simulator only through this trait (**architecture invariant**).

use crate::threads::Threads;

/// Outcome of one finished episode of one agent (one coalition), as the trainer logs it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EpisodeStats {
    /// Index of the agent (`world * coalitions + coalition`).
    pub agent: usize,
    /// Sum of extrinsic rewards over the episode.
    pub ret: f64,
    /// Control steps in the episode.
    pub steps: u64,
    /// All the coalition's targets were reached (terminated, not truncated).
    pub success: bool,
    /// UGV–obstacle collisions (contact starts).
    pub ugv_obstacle: u64,
    /// UGV–agent collisions.
    pub ugv_agent: u64,
    /// UAV–obstacle collisions.
    pub uav_obstacle: u64,
    /// UAV–agent collisions.
    pub uav_agent: u64,
    /// Low targets reached by the UAV.
    pub bad_targets: u64,
    /// Steps the UAV spent airborne.
    pub airborne_steps: u64,
    /// The UAV's battery ran out.
    pub battery_failure: bool,
    /// Targets reached / targets in the episode.
    pub targets_reached: u64,
    /// Targets in the episode.
    pub targets_total: u64,
    /// Path when recording was asked for: one point at reset then one per step,
    /// `[ugv x, y, z, uav x, y, z, docked (0/1)]`, m.
    pub trajectory: Option<Vec<[f32; 7]>>,
    /// The episode's targets, `[x, y, z, high (0/1)]`, m (filled with the trajectory).
    pub targets: Vec<[f32; 4]>,
}

/// A batch of `num_agents()` agents stepping in lock-step, each auto-resetting when its
/// episode ends. All buffers are row-major `[agent][component]`. `Send`: the trainer's
/// iterations run on its compute pool.
pub trait VecEnv: Send {
    /// Length of one agent's observation.
    fn obs_dim(&self) -> usize;
    /// Length of one agent's action (each component in [−1, 1]).
    fn act_dim(&self) -> usize;
    /// Number of agents (coalitions over all worlds).
    fn num_agents(&self) -> usize;
    /// Resets every agent deterministically from `seed`; writes the first observations.
    fn reset(&mut self, seed: u64, obs: &mut [f32]) -> Result<(), String>;
    /// Steps all agents with `actions` (already bounded to [−1, 1]). Writes the next
    /// observations (the first of a new episode where one ended), rewards and done flags;
    /// `final_obs` receives, for agents whose episode ended this step, the last observation of
    /// that episode (used to bootstrap truncated episodes). Returns the finished episodes.
    fn step(
        &mut self,
        actions: &[f32],
        obs: &mut [f32],
        final_obs: &mut [f32],
        rewards: &mut [f32],
        terminated: &mut [bool],
        truncated: &mut [bool],
    ) -> Result<Vec<EpisodeStats>, String>;
    /// The agents split into at most `parts` groups of whole worlds, contiguous and in agent
    /// order, each stepped on its own: a rollout runs every group on its own thread for all
    /// its steps. An environment that cannot be split is one group (`vec![Box::new(self)]`).
    fn groups(&mut self, parts: usize) -> Vec<Box<dyn EnvGroup + '_>>;

    /// Turns trajectory recording on or off for subsequent episodes.
    fn set_record_trajectories(&mut self, _on: bool) {}

    /// Steps (and labels, and resets) its worlds on `threads` from now on; results must not
    /// depend on the thread count.
    fn set_threads(&mut self, _threads: &Threads) {}

    /// Writes an expert's action for every agent's current state (`num_agents · act_dim`
    /// floats; DAgger labels, `bc.dagger`), if this environment has an expert. It must be
    /// called before every `step` while used, since the expert may follow the episode.
    /// Returns `false` (and writes nothing) when there is none.
    fn expert_actions(&mut self, _actions: &mut [f32]) -> Result<bool, String> {
        Ok(false)
    }
}

/// Some of a [`VecEnv`]'s agents ([`VecEnv::groups`]): the part of its interface a rollout
/// steps, over the group's rows of the buffers. Episode agent indices stay the whole batch's.
pub trait EnvGroup: Send {
    /// Number of agents in the group.
    fn num_agents(&self) -> usize;
    /// [`VecEnv::step`] of the group's agents.
    fn step(
        &mut self,
        actions: &[f32],
        obs: &mut [f32],
        final_obs: &mut [f32],
        rewards: &mut [f32],
        terminated: &mut [bool],
        truncated: &mut [bool],
    ) -> Result<Vec<EpisodeStats>, String>;
    /// [`VecEnv::expert_actions`] of the group's agents.
    fn expert_actions(&mut self, actions: &mut [f32]) -> Result<bool, String>;
}

/// A whole environment is one group of itself.
impl<E: VecEnv + ?Sized> EnvGroup for &mut E {
    fn num_agents(&self) -> usize {
        E::num_agents(self)
    }

    fn step(
        &mut self,
        actions: &[f32],
        obs: &mut [f32],
        final_obs: &mut [f32],
        rewards: &mut [f32],
        terminated: &mut [bool],
        truncated: &mut [bool],
    ) -> Result<Vec<EpisodeStats>, String> {
        E::step(
            self, actions, obs, final_obs, rewards, terminated, truncated,
        )
    }

    fn expert_actions(&mut self, actions: &mut [f32]) -> Result<bool, String> {
        E::expert_actions(self, actions)
    }
}
