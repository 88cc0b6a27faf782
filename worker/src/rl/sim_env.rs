//! The adapter from the simulator's batched [`VecSim`] to the trainer's [`VecEnv`] — the only
//! place in `rl` that touches `sim`'s stepping types.

use super::env::{EnvGroup, EpisodeStats, VecEnv};
use crate::demo::Demonstrator;
use crate::sim::{
    EpisodeInfo, Layout, SimConfig, Target, Trajectory, TrajectoryPoint, VecSim, WorldGroup,
};
use crate::threads::Threads;

/// A [`VecSim`] seen as a [`VecEnv`].
pub struct SimEnv {
    sim: VecSim,
    cfg: SimConfig,
    worlds: usize,
    /// One scripted demonstrator shadowing each agent (made on the first `expert_actions`).
    shadows: Vec<Demonstrator>,
    threads: Threads,
}

impl std::fmt::Debug for SimEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimEnv")
            .field("worlds", &self.worlds)
            .field("agents", &self.sim.num_agents())
            .finish_non_exhaustive()
    }
}

impl SimEnv {
    /// `num_worlds` worlds of `cfg`.
    pub fn new(cfg: SimConfig, num_worlds: usize) -> Result<Self, String> {
        let sim = VecSim::new(cfg.clone(), num_worlds).map_err(|e| e.to_string())?;
        Ok(Self {
            sim,
            cfg,
            worlds: num_worlds,
            shadows: Vec::new(),
            threads: Threads::single(),
        })
    }

    /// The simulator.
    pub fn sim(&self) -> &VecSim {
        &self.sim
    }

    /// Makes the scripted demonstrators, one per agent, on first use.
    fn make_shadows(&mut self) {
        let n = self.sim.num_agents();
        if self.shadows.len() != n {
            self.shadows = vec![Demonstrator::new(); n];
        }
    }
}

/// Converts the simulator's episode record.
pub fn episode_stats(e: &EpisodeInfo) -> EpisodeStats {
    let (trajectory, targets) = match &e.trajectory {
        Some(t) => (
            Some(
                t.points
                    .iter()
                    .map(|p| {
                        [
                            p.ugv[0],
                            p.ugv[1],
                            p.ugv[2],
                            p.uav[0],
                            p.uav[1],
                            p.uav[2],
                            p.docked as u8 as f32,
                        ]
                    })
                    .collect(),
            ),
            t.targets
                .iter()
                .map(|g| [g.pos[0], g.pos[1], g.pos[2], g.high as u8 as f32])
                .collect(),
        ),
        None => (None, Vec::new()),
    };
    EpisodeStats {
        agent: e.agent,
        ret: e.episode_return as f64,
        steps: e.steps as u64,
        success: e.success,
        ugv_obstacle: e.collisions.ugv_obstacle as u64,
        ugv_agent: e.collisions.ugv_agent as u64,
        uav_obstacle: e.collisions.uav_obstacle as u64,
        uav_agent: e.collisions.uav_agent as u64,
        bad_targets: e.bad_targets as u64,
        airborne_steps: e.uav_airborne_steps as u64,
        battery_failure: e.battery_failure,
        targets_reached: e.targets_reached as u64,
        targets_total: e.targets_total as u64,
        trajectory,
        targets,
    }
}

/// The recorded path of an episode (if recorded) back as the simulator's [`Trajectory`] on
/// `layout`, for [`crate::sim::render::render_svg`]; targets are marked reached when the
/// episode succeeded.
pub fn trajectory(e: &EpisodeStats, layout: Layout) -> Option<Trajectory> {
    let points = e.trajectory.as_ref()?.iter().map(|p| TrajectoryPoint {
        ugv: [p[0], p[1], p[2]],
        uav: [p[3], p[4], p[5]],
        docked: p[6] > 0.5,
    });
    Some(Trajectory {
        layout,
        targets: e
            .targets
            .iter()
            .map(|t| Target {
                pos: [t[0], t[1], t[2]],
                high: t[3] > 0.5,
                reached: e.success,
            })
            .collect(),
        points: points.collect(),
    })
}

impl VecEnv for SimEnv {
    fn obs_dim(&self) -> usize {
        self.sim.obs_dim()
    }

    fn act_dim(&self) -> usize {
        self.sim.act_dim()
    }

    fn num_agents(&self) -> usize {
        self.sim.num_agents()
    }

    fn reset(&mut self, seed: u64, obs: &mut [f32]) -> Result<(), String> {
        self.sim.reset(seed, obs);
        Ok(())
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
        self.sim.step(actions, obs, rewards, terminated, truncated);
        Ok(step_outcome(
            (self.sim.final_obs(), self.sim.finished()),
            final_obs,
            terminated,
            truncated,
        ))
    }

    fn groups(&mut self, parts: usize) -> Vec<Box<dyn EnvGroup + '_>> {
        let (act_dim, k) = (self.sim.act_dim(), self.cfg.coalitions);
        self.make_shadows();
        let mut shadows: &mut [Demonstrator] = &mut self.shadows;
        self.sim
            .groups(parts)
            .into_iter()
            .map(|sim| {
                let (mine, rest) = std::mem::take(&mut shadows).split_at_mut(sim.num_agents());
                shadows = rest;
                Box::new(SimGroup {
                    sim,
                    shadows: mine,
                    act_dim,
                    coalitions: k,
                }) as Box<dyn EnvGroup + '_>
            })
            .collect()
    }

    fn set_record_trajectories(&mut self, on: bool) {
        if self.cfg.record_trajectory != on {
            self.cfg.record_trajectory = on;
            // Recording is a simulator config flag: rebuild (callers reset right after).
            if let Ok(mut sim) = VecSim::new(self.cfg.clone(), self.worlds) {
                sim.set_threads(self.threads.clone());
                self.sim = sim;
            }
        }
    }

    fn set_threads(&mut self, threads: &Threads) {
        self.threads = threads.clone();
        self.sim.set_threads(threads.clone());
    }

    fn expert_actions(&mut self, actions: &mut [f32]) -> Result<bool, String> {
        let (k, a) = (self.cfg.coalitions, self.sim.act_dim());
        self.make_shadows();
        // Side by side: each demonstrator only reads its own coalition's world.
        let sim = &self.sim;
        let jobs: Vec<_> = self
            .shadows
            .iter_mut()
            .zip(actions.chunks_exact_mut(a))
            .enumerate()
            .collect();
        self.threads.map(jobs, |(i, (shadow, out))| {
            out.copy_from_slice(&shadow.act(sim.world(i / k), i % k));
        });
        Ok(true)
    }
}

/// What a step of the simulator (or of a group of its worlds) hands the trainer: the last
/// observations of the agents whose episode ended copied into `final_obs`, and those episodes.
fn step_outcome(
    (fin, finished): (&[f32], &[EpisodeInfo]),
    final_obs: &mut [f32],
    terminated: &[bool],
    truncated: &[bool],
) -> Vec<EpisodeStats> {
    let d = fin.len() / terminated.len().max(1);
    for (i, (te, tr)) in terminated.iter().zip(truncated).enumerate() {
        if *te || *tr {
            final_obs[i * d..(i + 1) * d].copy_from_slice(&fin[i * d..(i + 1) * d]);
        }
    }
    finished.iter().map(episode_stats).collect()
}

/// Some worlds of a [`SimEnv`] with their agents' demonstrators: one group of a rollout.
struct SimGroup<'a> {
    sim: WorldGroup<'a>,
    shadows: &'a mut [Demonstrator],
    act_dim: usize,
    coalitions: usize,
}

impl EnvGroup for SimGroup<'_> {
    fn num_agents(&self) -> usize {
        self.sim.num_agents()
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
        self.sim.step(actions, obs, rewards, terminated, truncated);
        Ok(step_outcome(
            (self.sim.final_obs(), self.sim.finished()),
            final_obs,
            terminated,
            truncated,
        ))
    }

    fn expert_actions(&mut self, actions: &mut [f32]) -> Result<bool, String> {
        let k = self.coalitions;
        for (i, (shadow, out)) in self
            .shadows
            .iter_mut()
            .zip(actions.chunks_exact_mut(self.act_dim))
            .enumerate()
        {
            out.copy_from_slice(&shadow.act(self.sim.world(i / k), i % k));
        }
        Ok(true)
    }
}
