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

/// One simulator under measurement: its worlds, buffers, action stream and timed seconds.
struct Timed {
    rays: Option<RayCaster>,
    sim: VecSim,
    obs: Vec<f32>,
    act: Vec<f32>,
    reward: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    rng: Rng,
    seconds: f64,
}

impl Timed {
    fn new(
        layout: Layout,
        coalitions: usize,
        rays: Option<RayCaster>,
        worlds: usize,
    ) -> Result<Self, SimError> {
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
        sim.reset(1, &mut obs);
        Ok(Self {
            rays,
            act: vec![0.0; n * sim.act_dim()],
            sim,
            obs,
            reward: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            rng: Rng::new(2),
            seconds: 0.0,
        })
    }

    /// One step of every world, timed into `seconds` when `timed`.
    fn step(&mut self, timed: bool) {
        // Actions are drawn outside the timed region: only the simulator is measured.
        for a in self.act.iter_mut() {
            *a = self.rng.uniform(-1.0, 1.0);
        }
        let t = Instant::now();
        let (r, te, tr) = (&mut self.reward, &mut self.terminated, &mut self.truncated);
        self.sim.step(&self.act, &mut self.obs, r, te, tr);
        if timed {
            self.seconds += t.elapsed().as_secs_f64();
        }
    }
}

/// Steps `worlds` worlds of `coalitions` coalitions with uniformly random actions for
/// `world_steps` world steps in total (after a 10 % warm-up), on the calling thread, once for
/// each of `casters` (`None`: sensors off). The simulators take their steps in turn, one
/// batch each, so that a host that slows down for a while slows all of them alike and their
/// ratios hold.
pub fn run(
    layout: Layout,
    coalitions: usize,
    casters: &[Option<RayCaster>],
    worlds: usize,
    world_steps: u64,
) -> Result<Vec<BenchResult>, SimError> {
    let mut sims = casters
        .iter()
        .map(|&rays| Timed::new(layout, coalitions, rays, worlds))
        .collect::<Result<Vec<_>, _>>()?;
    let batches = (world_steps / worlds as u64).max(1);
    let warmup = (batches / 10).max(1);
    for i in 0..warmup + batches {
        for s in &mut sims {
            s.step(i >= warmup);
        }
    }
    let steps = batches * worlds as u64;
    Ok(sims
        .iter()
        .map(|s| {
            let wsps = steps as f64 / s.seconds.max(1e-9);
            BenchResult {
                coalitions,
                layout,
                sensors: s.rays.is_some(),
                rays: match s.rays {
                    Some(RayCaster::Scene) => "scene",
                    Some(RayCaster::Rapier) => "rapier",
                    None => "off",
                },
                worlds,
                world_steps: steps,
                seconds: s.seconds,
                world_steps_per_s: wsps,
                coalition_steps_per_s: wsps * coalitions as f64,
            }
        })
        .collect())
}
