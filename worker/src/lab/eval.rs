//! Deterministic evaluation of an exported policy, its path drawings, and the Fig. 12 path
//! test (two fixed targets, one coalition, 5 trials).

use std::path::Path;

use anyhow::bail;

use crate::rl::{self, EpisodeSummary, VecEnv, sim_env::SimEnv};
use crate::sim::{Layout, TargetSelection};

/// Evaluates a policy file on `layout` (or its own), `episodes` deterministic episodes.
pub fn eval_policy(
    policy: &Path,
    layout: Option<Layout>,
    targets: Option<TargetSelection>,
    coalitions: Option<usize>,
    episodes: usize,
    seed: u64,
    record: bool,
) -> anyhow::Result<(rl::EvalReport, String)> {
    let pf = rl::policy::load(policy)?;
    let mut env_cfg = pf.env.clone();
    if let Some(l) = layout {
        env_cfg.layout = l;
    }
    if let Some(t) = targets {
        env_cfg.targets = t;
    }
    if let Some(c) = coalitions {
        env_cfg.coalitions = c;
    }
    let lname = env_cfg.layout.name().to_string();
    let mut env = SimEnv::new(env_cfg, 1).map_err(anyhow::Error::msg)?;
    if env.obs_dim() != pf.policy.net.in_dim() {
        bail!(
            "the policy expects {} observation floats, this environment gives {}",
            pf.policy.net.in_dim(),
            env.obs_dim()
        );
    }
    let rep =
        rl::eval::run_deterministic(&mut env, &pf.policy, &pf.obs_norm, episodes, seed, record)?;
    Ok((rep, lname))
}

/// A deterministic evaluation's summary on layout `lname`, as the lines `coalition eval` prints.
pub fn eval_text(s: &EpisodeSummary, lname: &str) -> String {
    format!(
        "layout {lname}, {} episodes (deterministic policy)\n  completion rate  {:.3}\n  mean return      {:.2}\n  mean steps       {:.1} (completed episodes: {})\n  collisions/ep    UGV {:.2} (obstacle {:.2}, agent {:.2}); UAV {:.2} (obstacle {:.2}, agent {:.2})\n  bad targets {:.2}, UAV airborne steps {:.1}, battery failures {:.2}\n",
        s.episodes,
        s.completion_rate,
        s.mean_return,
        s.mean_steps,
        s.mean_steps_completed
            .map_or("none".to_string(), |m| format!("{m:.1}")),
        s.collisions_ugv,
        s.collisions_ugv_obstacle,
        s.collisions_ugv_agent,
        s.collisions_uav,
        s.collisions_uav_obstacle,
        s.collisions_uav_agent,
        s.bad_targets,
        s.airborne_steps,
        s.battery_failures
    )
}

/// The first (up to 8) evaluation episodes of `rep` drawn over the layout `lname`, as SVG.
pub fn paths_svg(rep: &rl::EvalReport, lname: &str) -> anyhow::Result<String> {
    let done = rep.episodes.iter().take(8).filter(|e| e.success).count();
    let drawn = rep.episodes.len().min(8);
    let title = format!("{lname} layout, {drawn} evaluation episodes, {done} completed");
    render_episodes(rep, lname, 8, &title)
}

/// The first `n` recorded episodes of `rep` over the layout `lname` (`sim::render`: the plan
/// zoomed to the paths, and the UAV's altitude along its path).
fn render_episodes(
    rep: &rl::EvalReport,
    lname: &str,
    n: usize,
    title: &str,
) -> anyhow::Result<String> {
    let layout: Layout = lname.parse()?;
    let trajectories: Vec<_> = rep
        .episodes
        .iter()
        .take(n)
        .filter_map(|e| rl::sim_env::trajectory(e, layout))
        .collect();
    Ok(crate::sim::render::render_svg(
        &crate::sim::Warehouse::new(layout),
        &trajectories,
        title,
    ))
}

/// The Fig. 12 test with trajectories: targets (−5, −5, 5) and (−5, −5, 1), one coalition,
/// 5 trials of the deterministic policy, on `layout` (or the policy's own); the layout's name.
pub fn path_test_trials(
    policy: &Path,
    layout: Option<Layout>,
) -> anyhow::Result<(rl::EvalReport, String)> {
    eval_policy(
        policy,
        layout,
        Some(TargetSelection::PathTest),
        Some(1),
        5,
        2020,
        true,
    )
}

/// What a path test's trials show of the paper's Fig. 12 pattern.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PathTestCounts {
    /// Trials run.
    pub trials: usize,
    /// Trials that reached both targets.
    pub both: usize,
    /// Trials whose UAV first rode ≥ 2 m docked on its UGV and later flew (carried towards
    /// the targets, then launched).
    pub rode_then_flew: usize,
}

impl PathTestCounts {
    /// The counts of the recorded episodes of `rep`.
    pub fn of(rep: &rl::EvalReport) -> Self {
        let rode_then_flew = rep
            .episodes
            .iter()
            .filter(|e| {
                let pts = e.trajectory.as_deref().unwrap_or_default();
                // Point layout: UGV x, y, z, UAV x, y, z, docked.
                pts.iter()
                    .position(|p| p[6] < 0.5)
                    .is_some_and(|first_air| {
                        let (a, b) = (pts[0], pts[first_air]);
                        (b[0] - a[0]).hypot(b[1] - a[1]) >= 2.0
                    })
            })
            .count();
        Self {
            trials: rep.episodes.len(),
            both: rep.episodes.iter().filter(|e| e.success).count(),
            rode_then_flew,
        }
    }
}

/// The Fig. 12 path plot of [`path_test_trials`], and what its trials show.
pub fn path_test_svg(policy: &Path, title: &str) -> anyhow::Result<(String, PathTestCounts)> {
    let (rep, lname) = path_test_trials(policy, None)?;
    let counts = PathTestCounts::of(&rep);
    let title = format!(
        "{title}: {}/{} trials reached both targets",
        counts.both, counts.trials
    );
    let svg = render_episodes(&rep, &lname, rep.episodes.len(), &title)?;
    Ok((svg, counts))
}
