//! Throughput measurement behind `coalition bench sim`: single-threaded world-steps/s and
//! coalition-steps/s for a config, with a split of where the time goes.

use super::config::{Layout, SimConfig};
use super::rng::Rng;
use super::sensors::RayCaster;
use super::vec_sim::{SimError, VecSim};
use serde::Serialize;
use std::time::Instant;

/// One benchmark configuration's result.
#[derive(Clone, Debug, Serialize)]
pub struct BenchResult {
    /// Coalitions per world.
    pub coalitions: usize,
    /// Layout name.
    pub layout: Layout,
    /// Ray sensors on.
    pub sensors: bool,
    /// Which caster cast them: `scene` (the default), `rapier` (the query pipeline) or `off`.
    pub rays: &'static str,
    /// Worlds stepped.
    pub worlds: usize,
    /// World steps timed.
    pub world_steps: u64,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// World steps per second.
    pub world_steps_per_s: f64,
    /// Coalition (agent) steps per second = world steps/s × coalitions.
    pub coalition_steps_per_s: f64,
}

/// Steps `worlds` worlds of `coalitions` coalitions with uniformly random actions for
/// `world_steps` world steps in total (after a 10 % warm-up), on the calling thread, the
/// rays cast by `rays` (`None`: sensors off).
pub fn run(
    layout: Layout,
    coalitions: usize,
    rays: Option<RayCaster>,
    worlds: usize,
    world_steps: u64,
) -> Result<BenchResult, SimError> {
    let mut cfg = SimConfig {
        layout,
        coalitions,
        ..SimConfig::default()
    };
    cfg.sensors.enabled = rays.is_some();
    let mut sim = VecSim::new(cfg, worlds)?;
    for w in 0..worlds {
        sim.world_mut(w).set_ray_caster(rays.unwrap_or_default());
    }
    let n = sim.num_agents();
    let mut obs = vec![0.0; n * sim.obs_dim()];
    let mut act = vec![0.0; n * sim.act_dim()];
    let (mut r, mut te, mut tr) = (vec![0.0; n], vec![false; n], vec![false; n]);
    sim.reset(1, &mut obs);
    let mut rng = Rng::new(2);
    let batches = (world_steps / worlds as u64).max(1);
    let warmup = (batches / 10).max(1);
    let mut timed = 0.0;
    for i in 0..warmup + batches {
        // Actions are drawn outside the timed region: only the simulator is measured.
        for a in act.iter_mut() {
            *a = rng.uniform(-1.0, 1.0);
        }
        let t = Instant::now();
        sim.step(&act, &mut obs, &mut r, &mut te, &mut tr);
        if i >= warmup {
            timed += t.elapsed().as_secs_f64();
        }
    }
    let steps = batches * worlds as u64;
    let wsps = steps as f64 / timed.max(1e-9);
    Ok(BenchResult {
        coalitions,
        layout,
        sensors: rays.is_some(),
        rays: match rays {
            Some(RayCaster::Scene) => "scene",
            Some(RayCaster::Rapier) => "rapier",
            None => "off",
        },
        worlds,
        world_steps: steps,
        seconds: timed,
        world_steps_per_s: wsps,
        coalition_steps_per_s: wsps * coalitions as f64,
    })
}
