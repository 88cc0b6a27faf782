//! Evaluation: the deterministic policy `clip(μ(o))` on a fresh, seeded environment, reported
//! apart from training episodes, with trajectories when asked.

use super::env::{EpisodeStats, VecEnv};
use super::error::TrainError;
use super::metrics::EpisodeSummary;
use super::normalizer::ObsNormalizer;
use super::policy::Policy;

/// Evaluation episodes and their summary.
#[derive(Debug, Clone, Default)]
pub struct EvalReport {
    /// Aggregates.
    pub summary: EpisodeSummary,
    /// Every episode, in (round, agent) order.
    pub episodes: Vec<EpisodeStats>,
}

/// Runs `episodes` deterministic episodes on `env` (reset with `seed`). Every agent plays the
/// same number of consecutive episodes from the reset (`ceil(episodes / agents)`), so that
/// short (successful) episodes are not over-counted; the first `episodes` in round order are
/// kept. The normaliser is not updated.
pub fn run_deterministic(
    env: &mut dyn VecEnv,
    policy: &Policy,
    obs_norm: &ObsNormalizer,
    episodes: usize,
    seed: u64,
    record: bool,
) -> Result<EvalReport, TrainError> {
    let n = env.num_agents();
    let d = env.obs_dim();
    let a = env.act_dim();
    let quota = episodes.div_ceil(n.max(1));
    env.set_record_trajectories(record);
    let mut obs = vec![0f32; n * d];
    env.reset(seed, &mut obs).map_err(TrainError::Env)?;
    let mut fin = vec![0f32; n * d];
    let mut rew = vec![0f32; n];
    let mut term = vec![false; n];
    let mut trunc = vec![false; n];
    let mut per_agent: Vec<Vec<EpisodeStats>> = vec![Vec::new(); n];
    let mut xo = obs.clone();
    while per_agent.iter().any(|e| e.len() < quota) {
        xo.copy_from_slice(&obs);
        obs_norm.normalize(&mut xo);
        let act = policy.act_deterministic(&xo, n)?;
        debug_assert_eq!(act.len(), n * a);
        let eps = env
            .step(&act, &mut obs, &mut fin, &mut rew, &mut term, &mut trunc)
            .map_err(TrainError::Env)?;
        for e in eps {
            if e.agent < n && per_agent[e.agent].len() < quota {
                per_agent[e.agent].push(e);
            }
        }
    }
    env.set_record_trajectories(false);
    let mut out = Vec::with_capacity(episodes);
    'outer: for k in 0..quota {
        for agent in &per_agent {
            if out.len() == episodes {
                break 'outer;
            }
            out.push(agent[k].clone());
        }
    }
    Ok(EvalReport {
        summary: EpisodeSummary::from_episodes(&out),
        episodes: out,
    })
}
