//! Recording τ_E: the demonstrator drives the four Fig. 4 scenarios, each episode reset
//! from its own seed, and every completed episode's (o, a) steps go into a [`Dataset`].

use super::dataset::{Dataset, DatasetError, EpisodeMeta, ScenarioSummary};
use super::demonstrator::Demonstrator;
use crate::sim::{EpisodeInfo, Rng, Scenario, SimConfig, SimError, TargetSelection, VecSim};
use crate::threads::Threads;

/// What to record.
#[derive(Clone, Debug)]
pub struct RecordConfig {
    /// Completed episodes wanted per scenario. Default 10 (paper: 40 in all).
    pub episodes_per_scenario: usize,
    /// Master seed; episode seeds derive from it. Default 0.
    pub seed: u64,
    /// Scenarios to record. Default all four, a–d. Empty: record `episodes_per_scenario`
    /// episodes of `sim.targets` itself (demonstrations of the experiment's own task).
    pub scenarios: Vec<Scenario>,
    /// Simulator config (its `targets` is replaced by each scenario, if any). Default: the
    /// simulator defaults, simple layout, one coalition.
    pub sim: SimConfig,
    /// Attempts allowed per wanted episode before giving up on a scenario. Default 3.
    pub max_attempts_factor: usize,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            episodes_per_scenario: 10,
            seed: 0,
            scenarios: Scenario::ALL.to_vec(),
            sim: SimConfig::default(),
            max_attempts_factor: 3,
        }
    }
}

/// Errors while recording.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The simulator config is invalid.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// The rows did not form a valid dataset.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// `sim.coalitions` must be 1 (the demonstrator drives one coalition, as in the paper).
    #[error("demonstrations are recorded with one coalition (sim.coalitions = {0})")]
    Coalitions(usize),
    /// Stopped on [`crate::interrupt::requested`].
    #[error("{}", crate::interrupt::MESSAGE)]
    Interrupted,
}

/// One demonstrator episode with its (o, a) rows.
#[derive(Clone, Debug)]
pub struct DemoEpisode {
    /// Reset seed.
    pub seed: u64,
    /// Observations, `steps · obs_dim`.
    pub obs: Vec<f32>,
    /// Actions, `steps · 5`.
    pub act: Vec<f32>,
    /// Outcome (with the trajectory when `sim.record_trajectory` is on).
    pub info: EpisodeInfo,
}

/// Plays one episode of `cfg` (one world, one coalition) from `seed` with the demonstrator.
pub fn run_episode(cfg: &SimConfig, seed: u64) -> Result<DemoEpisode, SimError> {
    let mut sim = VecSim::new(cfg.clone(), 1)?;
    if sim.num_agents() != 1 {
        return Err(SimError::Config(crate::sim::ConfigError::new(
            "coalitions",
            "must be 1 for a demonstrator episode",
        )));
    }
    let d = sim.obs_dim();
    let mut obs = vec![0.0; d];
    sim.reset(seed, &mut obs);
    let mut demo = Demonstrator::new();
    let (mut r, mut te, mut tr) = ([0.0f32], [false], [false]);
    let mut rows_o = Vec::new();
    let mut rows_a = Vec::new();
    loop {
        let a = demo.act(sim.world(0), 0);
        rows_o.extend_from_slice(&obs);
        rows_a.extend_from_slice(&a);
        sim.step(&a, &mut obs, &mut r, &mut te, &mut tr);
        if let Some(info) = sim.finished().first() {
            return Ok(DemoEpisode {
                seed,
                obs: rows_o,
                act: rows_a,
                info: info.clone(),
            });
        }
    }
}

/// The seed of attempt `attempt` of scenario number `s` under master seed `seed`.
pub fn episode_seed(seed: u64, s: usize, attempt: usize) -> u64 {
    Rng::derive(seed, (s as u64) << 32 | attempt as u64).next_u64()
}

/// Records the configured scenarios. Only completed episodes are kept (τ_E in the paper is
/// 40 completed tasks); the summary reports attempts and successes per scenario.
///
/// Episodes are independent (each its own world from its own seed), so `threads` play a few
/// attempts side by side — as many as are still wanted, at most two per thread — and their
/// outcomes are taken in attempt order, stopping where one thread would have stopped: the
/// dataset is the same on any number of threads. (At the paper's spec recording took ≈ 10 %
/// of a short run's time, all of it on one thread.)
pub fn record(rc: &RecordConfig, threads: &Threads) -> Result<Dataset, RecordError> {
    if rc.sim.coalitions != 1 {
        return Err(RecordError::Coalitions(rc.sim.coalitions));
    }
    rc.sim.validate().map_err(SimError::from)?;
    let mut episodes = Vec::new();
    let mut summary = Vec::new();
    let (mut obs, mut act) = (Vec::new(), Vec::new());
    // (label in the dataset, target selection): the Fig. 4 scenarios, or the task as given.
    let passes: Vec<(Option<Scenario>, TargetSelection)> = if rc.scenarios.is_empty() {
        vec![(None, rc.sim.targets.clone())]
    } else {
        rc.scenarios
            .iter()
            .map(|&scenario| (Some(scenario), TargetSelection::Scenario { scenario }))
            .collect()
    };
    for (si, (scenario, targets)) in passes.into_iter().enumerate() {
        let cfg = SimConfig {
            targets,
            record_trajectory: false,
            ..rc.sim.clone()
        };
        let (mut attempts, mut ok, mut steps, mut ret) = (0usize, 0usize, 0u64, 0.0f32);
        let wanted = rc.episodes_per_scenario;
        let max_attempts = wanted * rc.max_attempts_factor.max(1);
        while ok < wanted && attempts < max_attempts {
            if crate::interrupt::requested() {
                return Err(RecordError::Interrupted);
            }
            let ahead = (wanted - ok)
                .min(2 * threads.count())
                .min(max_attempts - attempts);
            let played = threads.map((attempts..attempts + ahead).collect(), |k| {
                let seed = episode_seed(rc.seed, si, k);
                run_episode(&cfg, seed)
            });
            // At most as many attempts as episodes still wanted: none is played past the one
            // where a single thread would have stopped.
            for ep in played {
                attempts += 1;
                let ep = ep?;
                if !ep.info.success {
                    continue;
                }
                ok += 1;
                let len = ep.info.steps as u64;
                episodes.push(EpisodeMeta {
                    scenario: scenario.map(|s| s.name().to_string()),
                    seed: ep.seed,
                    start: (obs.len() / cfg_dim(&cfg)) as u64,
                    len,
                    success: true,
                    episode_return: ep.info.episode_return,
                    collisions: ep.info.collisions.total(),
                    bad_targets: ep.info.bad_targets,
                    uav_airborne_steps: ep.info.uav_airborne_steps,
                });
                steps += len;
                ret += ep.info.episode_return;
                obs.extend_from_slice(&ep.obs);
                act.extend_from_slice(&ep.act);
            }
        }
        let (attempts, ok) = (attempts as u32, ok as u32);
        summary.push(ScenarioSummary {
            scenario: scenario.map_or("task", Scenario::name).to_string(),
            attempts,
            successes: ok,
            steps,
            mean_return: if ok > 0 { ret / ok as f32 } else { 0.0 },
        });
    }
    Ok(Dataset::new(
        rc.sim.clone(),
        format!(
            "coalition-worker {} scripted demonstrator",
            env!("CARGO_PKG_VERSION")
        ),
        episodes,
        summary,
        obs,
        act,
    )?)
}

fn cfg_dim(cfg: &SimConfig) -> usize {
    crate::sim::ObsLayout::from_config(cfg).dim()
}

/// The default τ_E: 10 completed episodes of each scenario a–d (40 in all), simulator
/// defaults, from `seed`, on one thread.
pub fn record_default(seed: u64) -> Result<Dataset, RecordError> {
    record(
        &RecordConfig {
            seed,
            ..RecordConfig::default()
        },
        &Threads::single(),
    )
}
