//! `coalition plot`: a training directory's learning curves and Fig. 12 path plot as SVG.

use std::fs;
use std::path::{Path, PathBuf};

use crate::rl::{keys, plot};

use super::{METRICS, POLICY, path_test_svg, read_metrics, smooth};

/// The learning-curve figures: (file stem, title, y label, keys).
const FIGURES: &[(&str, &str, &str, &[&str])] = &[
    (
        "return",
        "Episode return (extrinsic)",
        "return",
        &[keys::EPISODIC_RETURN],
    ),
    (
        "completion",
        "Task completion rate",
        "completion",
        &[keys::COMPLETION_RATE, keys::EVAL_COMPLETION_RATE],
    ),
    (
        "steps",
        "Steps per episode",
        "steps",
        &[keys::EPISODIC_LENGTH],
    ),
    (
        "collisions",
        "Collisions per episode",
        "collisions",
        &[
            keys::COLLISIONS_TOTAL,
            keys::COLLISIONS_UGV,
            keys::COLLISIONS_UAV,
        ],
    ),
    (
        "losses",
        "Losses",
        "loss",
        &[
            keys::POLICY_LOSS,
            keys::VALUE_LOSS,
            keys::DISC_LOSS,
            keys::BC_LOSS,
        ],
    ),
];

/// Writes `dir/plots/*.svg` (the curves of [`FIGURES`] that `dir`'s metrics hold, and the
/// path test when `dir` holds a policy); the files written, in order.
pub fn plot_dir(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let m = read_metrics(&dir.join(METRICS))?;
    let pdir = dir.join("plots");
    fs::create_dir_all(&pdir)?;
    for (stem, title, yl, ks) in FIGURES {
        let series: Vec<plot::Series> = ks
            .iter()
            .filter_map(|k| {
                m.get(*k).map(|p| plot::Series {
                    label: k.to_string(),
                    points: smooth(p, 5),
                })
            })
            .collect();
        if series.is_empty() {
            continue;
        }
        let svg = plot::line_chart(title, "env steps", yl, &series);
        let path = pdir.join(format!("{stem}.svg"));
        fs::write(&path, svg)?;
        written.push(path);
    }
    let policy = dir.join(POLICY);
    if policy.exists() {
        let path = pdir.join("paths.svg");
        fs::write(&path, path_test_svg(&policy, "Fig. 12 path test")?.0)?;
        written.push(path);
    }
    Ok(written)
}
