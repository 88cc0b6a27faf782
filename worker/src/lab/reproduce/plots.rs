//! The reproduction's figures (the paper's Figs. 5, 8–11) as SVG files.

use std::fs;
use std::path::Path;

use crate::lab::{Metrics, smooth};
use crate::rl::{self, keys, plot};

use super::{Run, TaskResult};

/// One learning curve per run for `key`, labelled by algorithm, smoothed over 5 iterations.
fn curves<'a>(
    runs: impl Iterator<Item = (rl::Algorithm, &'a Metrics)>,
    key: &str,
) -> Vec<plot::Series> {
    runs.filter_map(|(alg, m)| {
        m.get(key).map(|p| plot::Series {
            label: alg.name().to_uppercase(),
            points: smooth(p, 5),
        })
    })
    .collect()
}

/// Figures 5, 8, 9, 10, 11 (first seed's training curves, smoothed over 5 iterations) and the
/// Fig. 12 task's completion curves.
pub(super) fn write_plots(out: &Path, runs: &[Run], task: &[TaskResult]) -> anyhow::Result<()> {
    let first = runs.first().map_or(0, |r| r.seed);
    let curve = |key: &str| {
        curves(
            runs.iter()
                .filter(|r| r.seed == first)
                .map(|r| (r.alg, &r.out.metrics)),
            key,
        )
    };
    let figs: Vec<(&str, &str, &str, Vec<plot::Series>)> = vec![
        (
            "fig05_return.svg",
            "Fig. 5: accumulated (episode) reward",
            "return",
            curve(keys::EPISODIC_RETURN),
        ),
        (
            "fig08_completion.svg",
            "Fig. 8: task completion rate",
            "completion",
            curve(keys::COMPLETION_RATE),
        ),
        (
            "fig09_steps.svg",
            "Fig. 9: steps per episode",
            "steps",
            curve(keys::EPISODIC_LENGTH),
        ),
        (
            "fig10_collisions.svg",
            "Fig. 10: collisions per episode",
            "collisions",
            curve(keys::COLLISIONS_TOTAL),
        ),
        (
            "fig08_task_completion.svg",
            "Fig. 12 task, trained on it: completion rate",
            "completion",
            curves(
                task.iter().map(|r| (r.alg, &r.run.metrics)),
                keys::COMPLETION_RATE,
            ),
        ),
    ];
    for (f, t, y, s) in figs {
        fs::write(
            out.join("plots").join(f),
            plot::line_chart(t, "env steps", y, &s),
        )?;
    }
    if let Some(r) = runs
        .iter()
        .find(|r| r.alg == rl::Algorithm::Iadrl && r.seed == first)
    {
        let s: Vec<plot::Series> = [
            (keys::COLLISIONS_TOTAL, "total"),
            (keys::COLLISIONS_UGV, "UGV"),
            (keys::COLLISIONS_UAV, "UAV"),
        ]
        .iter()
        .filter_map(|(k, l)| {
            r.out.metrics.get(*k).map(|p| plot::Series {
                label: l.to_string(),
                points: smooth(p, 5),
            })
        })
        .collect();
        fs::write(
            out.join("plots").join("fig11_collisions_ugv_uav.svg"),
            plot::line_chart(
                "Fig. 11: IADRL collisions, UGV vs UAV",
                "env steps",
                "collisions",
                &s,
            ),
        )?;
    }
    Ok(())
}
