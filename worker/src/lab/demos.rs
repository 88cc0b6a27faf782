//! `coalition demos record` and `coalition render`: τ_E recorded into a directory with its
//! summary and one episode per scenario, and a layout drawn with an episode's paths.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::demo::{self, Dataset, RecordConfig};
use crate::sim::render::render_svg;
use crate::sim::{EpisodeInfo, Layout, SimConfig, TargetSelection, Trajectory, Warehouse};
use crate::threads::Threads;

/// File name of the recorded dataset inside the output directory.
pub const DATASET_FILE: &str = "tau_e.coaldemo";

/// Records `rc` into `out`: [`DATASET_FILE`], `summary.json`, and the first episode of each
/// scenario with its trajectory (`episode_<scenario>.json`, for `coalition render`). The
/// dataset and its path. Episodes are played side by side on `threads`.
pub fn record_dir(
    out: &Path,
    rc: &RecordConfig,
    threads: &Threads,
) -> anyhow::Result<(Dataset, PathBuf)> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let ds = demo::record(rc, threads).context("recording demonstrations")?;
    let path = out.join(DATASET_FILE);
    ds.save(&path)
        .with_context(|| format!("writing {}", path.display()))?;
    let summary_path = out.join("summary.json");
    let summary = serde_json::json!({
        "dataset": DATASET_FILE,
        "seed": rc.seed,
        "episodes": ds.episodes().len(),
        "steps": ds.len(),
        "obs_dim": ds.obs_dim(),
        "act_dim": ds.act_dim(),
        "obs_layout": ds.header().obs_description,
        "config_hash": ds.header().config_hash,
        "scenarios": ds.summary(),
    });
    std::fs::write(
        &summary_path,
        serde_json::to_string_pretty(&summary)? + "\n",
    )
    .with_context(|| format!("writing {}", summary_path.display()))?;
    // The first episode of each scenario, with its trajectory, for `coalition render`.
    for s in &rc.scenarios {
        let Some(first) = ds
            .episodes()
            .iter()
            .find(|e| e.scenario.as_deref() == Some(s.name()))
        else {
            continue;
        };
        let cfg = SimConfig {
            targets: TargetSelection::Scenario { scenario: *s },
            record_trajectory: true,
            ..rc.sim.clone()
        };
        let ep = demo::run_episode(&cfg, first.seed)?;
        let p = out.join(format!("episode_{}.json", s.name()));
        std::fs::write(&p, serde_json::to_string(&ep.info)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok((ds, path))
}

/// The summary table of a recorded dataset, one row per scenario.
pub fn summary_table(ds: &Dataset, path: &Path) -> String {
    let mut s = format!(
        "recorded {} episodes, {} steps (obs_dim {}, act_dim {}) -> {}\n",
        ds.episodes().len(),
        ds.len(),
        ds.obs_dim(),
        ds.act_dim(),
        path.display()
    );
    s.push_str("scenario  completed/attempts  success  steps   mean return\n");
    for r in ds.summary() {
        s.push_str(&format!(
            "{:<9} {:>9}/{:<8} {:>7.1}%  {:>6}  {:>10.1}\n",
            r.scenario,
            r.successes,
            r.attempts,
            100.0 * r.successes as f64 / r.attempts.max(1) as f64,
            r.steps,
            r.mean_return
        ));
    }
    s
}

/// The `layout` drawn as SVG, with the paths of `episode` (an `EpisodeInfo` with its
/// trajectory, or a bare trajectory, as JSON) when given.
pub fn render_file(layout: Layout, episode: Option<&Path>) -> anyhow::Result<String> {
    let wh = Warehouse::new(layout);
    let mut episodes = Vec::new();
    let mut title = format!("{layout} layout");
    if let Some(p) = episode {
        let text =
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        let traj: Trajectory = match serde_json::from_str::<EpisodeInfo>(&text) {
            Ok(info) => info
                .trajectory
                .context("the episode has no trajectory (record it with record_trajectory)")?,
            Err(_) => serde_json::from_str(&text).with_context(|| {
                format!("{} is neither an episode nor a trajectory", p.display())
            })?,
        };
        anyhow::ensure!(
            traj.layout == layout,
            "the episode ran in the {} layout, not {layout}",
            traj.layout
        );
        title = format!(
            "{layout} layout, {} steps, {} targets",
            traj.points.len().saturating_sub(1),
            traj.targets.len()
        );
        episodes.push(traj);
    }
    Ok(render_svg(&wh, &episodes, &title))
}
