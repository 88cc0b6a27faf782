//! Behaviour tests of `worker::sim` and `worker::demo`, through their public API.

mod config;
mod dataset;
mod demo;
mod determinism;
mod geometry;
mod physics;
mod render;
mod reset;
mod rewards;
mod sensors;

use coalition_worker::sim::{EpisodeInfo, SimConfig, TargetSelection, VecSim};

/// A one-world sim for `cfg` reset with `seed`, and its observation buffer.
pub fn sim(cfg: SimConfig, seed: u64) -> (VecSim, Vec<f32>) {
    let mut s = VecSim::new(cfg, 1).expect("valid config");
    let mut obs = vec![0.0; s.num_agents() * s.obs_dim()];
    s.reset(seed, &mut obs);
    (s, obs)
}

/// Result of one step of a one-world sim.
pub struct Stepped {
    pub rewards: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    pub finished: Vec<EpisodeInfo>,
}

/// Steps with `actions` (5 per coalition).
pub fn step(s: &mut VecSim, obs: &mut [f32], actions: &[f32]) -> Stepped {
    let n = s.num_agents();
    let mut r = Stepped {
        rewards: vec![0.0; n],
        terminated: vec![false; n],
        truncated: vec![false; n],
        finished: Vec::new(),
    };
    s.step(
        actions,
        obs,
        &mut r.rewards,
        &mut r.terminated,
        &mut r.truncated,
    );
    r.finished = s.finished().to_vec();
    r
}

/// A config with targets far from where the tests act, so they never fire by accident.
pub fn quiet_cfg() -> SimConfig {
    SimConfig {
        targets: TargetSelection::Fixed {
            positions: vec![[20.0, -19.0, 0.8]],
        },
        ..SimConfig::default()
    }
}
