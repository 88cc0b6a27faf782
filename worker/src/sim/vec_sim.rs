//! The batched interface the trainer uses: many independent worlds stepped together over
//! flat `f32` buffers, with auto-reset and per-episode infos.
//!
//! Agent `i` (one coalition) is world `i / coalitions`, coalition `i % coalitions`. Buffers:
//! `obs` and `final_obs` are `num_agents · obs_dim`, `actions` is `num_agents · 5`, rewards
//! and flags are `num_agents`.

use super::config::{ConfigError, SimConfig};
use super::episode::EpisodeInfo;
use super::obs::{ACT_DIM, ObsLayout};
use super::rng::Rng;
use super::warehouse::Warehouse;
use super::world::{StepOut, World};
use crate::threads::{Threads, split_ranges};
use std::sync::Arc;

/// Errors building a [`VecSim`].
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The config is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// `num_worlds` is 0.
    #[error("num_worlds must be at least 1 (got 0)")]
    NoWorlds,
}

/// `num_worlds` warehouses × `coalitions` coalitions, stepped in lock-step.
pub struct VecSim {
    cfg: Arc<SimConfig>,
    worlds: Vec<World>,
    layout: ObsLayout,
    final_obs: Vec<f32>,
    finished: Vec<EpisodeInfo>,
    /// Worlds are stepped and reset side by side on these (each world is independent, so
    /// the results are those of one thread).
    threads: Threads,
}

impl VecSim {
    /// Validates `cfg` and builds `num_worlds` worlds (reset with seed 0 until [`reset`]).
    ///
    /// [`reset`]: VecSim::reset
    pub fn new(cfg: SimConfig, num_worlds: usize) -> Result<Self, SimError> {
        cfg.validate()?;
        if num_worlds == 0 {
            return Err(SimError::NoWorlds);
        }
        let cfg = Arc::new(cfg);
        let wh = Arc::new(Warehouse::new(cfg.layout));
        let layout = ObsLayout::from_config(&cfg);
        let worlds = (0..num_worlds)
            .map(|w| World::new(cfg.clone(), wh.clone(), world_seed(0, w)))
            .collect();
        let n = num_worlds * cfg.coalitions;
        Ok(Self {
            final_obs: vec![0.0; n * layout.dim()],
            cfg,
            worlds,
            layout,
            finished: Vec::new(),
            threads: Threads::single(),
        })
    }

    /// Steps and resets the worlds on `threads` from now on.
    pub fn set_threads(&mut self, threads: Threads) {
        self.threads = threads;
    }

    /// Floats per agent observation (see `obs.rs` for the formula).
    pub fn obs_dim(&self) -> usize {
        self.layout.dim()
    }

    /// Floats per agent action: 5 (UGV a_x, a_y; UAV a_x, a_y, a_z; each in [−1, 1]).
    pub fn act_dim(&self) -> usize {
        ACT_DIM
    }

    /// Worlds × coalitions.
    pub fn num_agents(&self) -> usize {
        self.worlds.len() * self.cfg.coalitions
    }

    /// Number of worlds.
    pub fn num_worlds(&self) -> usize {
        self.worlds.len()
    }

    /// The (validated) config.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// The observation layout.
    pub fn obs_layout(&self) -> ObsLayout {
        self.layout
    }

    /// World `w` (privileged state for the demonstrator, tests and rendering).
    pub fn world(&self, w: usize) -> &World {
        &self.worlds[w]
    }

    /// World `w`, mutable (scripted set-ups in tests: teleports).
    pub fn world_mut(&mut self, w: usize) -> &mut World {
        &mut self.worlds[w]
    }

    /// Rebuilds every world (world `w` from a sub-seed of `seed`) and writes the first
    /// observations. Panics if `obs` is not `num_agents · obs_dim` long.
    pub fn reset(&mut self, seed: u64, obs: &mut [f32]) {
        let d = self.obs_dim();
        assert_eq!(obs.len(), self.num_agents() * d, "obs buffer size");
        let per = self.cfg.coalitions * d;
        let jobs: Vec<_> = self
            .worlds
            .iter_mut()
            .zip(obs.chunks_exact_mut(per))
            .enumerate()
            .collect();
        self.threads.map(jobs, |(w, (world, o))| {
            world.reset(world_seed(seed, w));
            world.observe(o);
        });
        self.finished.clear();
    }

    /// Steps every world once. Finished episodes are auto-reset: their `obs` rows hold the
    /// new episode's first observation, [`final_obs`](VecSim::final_obs) holds their last one,
    /// and [`finished`](VecSim::finished) lists their infos until the next step.
    /// Panics if a buffer has the wrong size.
    pub fn step(
        &mut self,
        actions: &[f32],
        obs: &mut [f32],
        rewards: &mut [f32],
        terminated: &mut [bool],
        truncated: &mut [bool],
    ) {
        let out = StepBuffers {
            actions,
            obs,
            rewards,
            terminated,
            truncated,
        };
        let (k, d) = (self.cfg.coalitions, self.obs_dim());
        self.finished = step_worlds(
            &mut self.worlds,
            0,
            (k, d),
            &mut self.final_obs,
            out,
            &self.threads,
        );
    }

    /// The worlds split into at most `parts` groups of contiguous worlds, in order, each
    /// stepped on its own (a rollout runs each group on its own thread for all its steps).
    pub fn groups(&mut self, parts: usize) -> Vec<WorldGroup<'_>> {
        let (k, d) = (self.cfg.coalitions, self.obs_dim());
        let mut worlds: &mut [World] = &mut self.worlds;
        let mut final_obs: &mut [f32] = &mut self.final_obs;
        split_ranges(worlds.len(), parts)
            .into_iter()
            .map(|r| {
                let (w, rest) = std::mem::take(&mut worlds).split_at_mut(r.len());
                let (f, rest_f) = std::mem::take(&mut final_obs).split_at_mut(r.len() * k * d);
                (worlds, final_obs) = (rest, rest_f);
                WorldGroup {
                    first_world: r.start,
                    worlds: w,
                    shape: (k, d),
                    final_obs: f,
                    finished: Vec::new(),
                }
            })
            .collect()
    }

    /// Episodes that ended in the last step.
    pub fn finished(&self) -> &[EpisodeInfo] {
        &self.finished
    }

    /// Last observations of the episodes that ended in the last step (`num_agents · obs_dim`;
    /// only rows with `terminated || truncated` are meaningful).
    pub fn final_obs(&self) -> &[f32] {
        &self.final_obs
    }
}

/// Some contiguous worlds of a [`VecSim`] ([`VecSim::groups`]), stepped on their own, on the
/// calling thread. Agent `i` of the group is agent `first_agent() + i` of the whole batch.
pub struct WorldGroup<'a> {
    first_world: usize,
    worlds: &'a mut [World],
    /// (coalitions per world, obs floats per agent).
    shape: (usize, usize),
    final_obs: &'a mut [f32],
    finished: Vec<EpisodeInfo>,
}

impl WorldGroup<'_> {
    /// Coalitions in the group's worlds.
    pub fn num_agents(&self) -> usize {
        self.worlds.len() * self.shape.0
    }

    /// Index of the group's first agent in the whole batch.
    pub fn first_agent(&self) -> usize {
        self.first_world * self.shape.0
    }

    /// Group world `w` (the batch's world `first_world + w`).
    pub fn world(&self, w: usize) -> &World {
        &self.worlds[w]
    }

    /// [`VecSim::step`] of the group's worlds; buffers are the group's rows.
    pub fn step(
        &mut self,
        actions: &[f32],
        obs: &mut [f32],
        rewards: &mut [f32],
        terminated: &mut [bool],
        truncated: &mut [bool],
    ) {
        let out = StepBuffers {
            actions,
            obs,
            rewards,
            terminated,
            truncated,
        };
        self.finished = step_worlds(
            self.worlds,
            self.first_world,
            self.shape,
            self.final_obs,
            out,
            &Threads::single(),
        );
    }

    /// Episodes that ended in the group's last step (agent indices of the whole batch).
    pub fn finished(&self) -> &[EpisodeInfo] {
        &self.finished
    }

    /// Last observations of the episodes that ended in the group's last step.
    pub fn final_obs(&self) -> &[f32] {
        self.final_obs
    }
}

/// The per-step buffers of some worlds' agents.
struct StepBuffers<'a> {
    actions: &'a [f32],
    obs: &'a mut [f32],
    rewards: &'a mut [f32],
    terminated: &'a mut [bool],
    truncated: &'a mut [bool],
}

/// Steps `worlds` (the first is world `first_world` of the batch; `shape` = coalitions per
/// world, obs floats per agent) side by side on `threads`; returns the finished episodes in
/// world order, as one thread would list them. Panics if a buffer has the wrong size.
fn step_worlds(
    worlds: &mut [World],
    first_world: usize,
    (k, d): (usize, usize),
    final_obs: &mut [f32],
    b: StepBuffers<'_>,
    threads: &Threads,
) -> Vec<EpisodeInfo> {
    let n = worlds.len() * k;
    assert_eq!(b.actions.len(), n * ACT_DIM, "actions buffer size");
    assert_eq!(b.obs.len(), n * d, "obs buffer size");
    assert_eq!(b.rewards.len(), n, "rewards buffer size");
    assert_eq!(b.terminated.len(), n, "terminated buffer size");
    assert_eq!(b.truncated.len(), n, "truncated buffer size");
    let (per_obs, per_act) = (k * d, k * ACT_DIM);
    let jobs: Vec<_> = worlds
        .iter_mut()
        .zip(b.actions.chunks_exact(per_act))
        .zip(b.obs.chunks_exact_mut(per_obs))
        .zip(final_obs.chunks_exact_mut(per_obs))
        .zip(b.rewards.chunks_exact_mut(k))
        .zip(b.terminated.chunks_exact_mut(k))
        .zip(b.truncated.chunks_exact_mut(k))
        .enumerate()
        .collect();
    let finished = threads.map(jobs, |(w, ((((((world, a), o), f), r), te), tr))| {
        let mut finished = Vec::new();
        world.step(
            a,
            StepOut {
                obs: o,
                final_obs: f,
                rewards: r,
                terminated: te,
                truncated: tr,
                finished: &mut finished,
            },
            first_world + w,
        );
        finished
    });
    finished.into_iter().flatten().collect()
}

/// The seed of world `w` under batch seed `seed`.
fn world_seed(seed: u64, w: usize) -> u64 {
    Rng::derive(seed, w as u64).next_u64()
}
