//! The dashboard's charts of metric series, drawn by the project's one chart module
//! (`coalition_worker::rl::plot`, also behind `coalition plot` and the reproduction report):
//! a title, a y-axis title and a range per metric key, several runs overlaid, smoothing.

use coalition_worker::rl::metrics::keys;
use coalition_worker::rl::plot::{Chart, Series, smooth};

/// Keys the dashboard names in words: (key, chart title, y-axis title).
const NAMED: [(&str, &str, &str); 16] = [
    (
        keys::EPISODIC_RETURN,
        "Episode return",
        "return per episode",
    ),
    (
        keys::COMPLETION_RATE,
        "Task completion rate",
        "fraction of episodes",
    ),
    (keys::EPISODIC_LENGTH, "Steps per episode", "steps"),
    (
        keys::COLLISIONS_TOTAL,
        "Collisions per episode",
        "collisions",
    ),
    (
        keys::EVAL_COMPLETION_RATE,
        "Evaluation completion rate",
        "fraction of episodes",
    ),
    (keys::EVAL_RETURN, "Evaluation return", "return per episode"),
    (keys::EVAL_LENGTH, "Evaluation steps per episode", "steps"),
    (keys::SPS, "Training throughput", "env steps/s"),
    (
        keys::REWARD_EXTRINSIC,
        "Extrinsic reward r_ex",
        "reward per step",
    ),
    (
        keys::REWARD_IMITATION,
        "Imitation reward r_im",
        "reward per step",
    ),
    (keys::DISC_EXPERT_SCORE, "D on expert rows", "D(s, a)"),
    (keys::DISC_POLICY_SCORE, "D on policy rows", "D(s, a)"),
    (keys::DISC_LOSS, "Discriminator loss", "loss"),
    (keys::POLICY_LOSS, "Policy loss", "loss"),
    (keys::VALUE_LOSS, "Value loss", "loss"),
    (
        keys::TARGETS_REACHED,
        "Targets reached",
        "fraction of targets",
    ),
];

/// The six charts an experiment page opens with (and a comparison, unless keys are picked).
pub const DEFAULT_KEYS: [&str; 6] = [
    keys::EPISODIC_RETURN,
    keys::COMPLETION_RATE,
    keys::EPISODIC_LENGTH,
    keys::COLLISIONS_TOTAL,
    keys::EVAL_COMPLETION_RATE,
    keys::EVAL_RETURN,
];

/// One run's series of a key, for the legend.
pub struct Line {
    /// Legend label (empty: no legend, one run).
    pub label: String,
    /// (env step, value).
    pub points: Vec<(u64, f64)>,
}

/// The chart of `key` with one line per run, smoothed with TensorBoard's `smoothing`
/// (0: none); `width` × `height` pixels. Fractions keep a [0, 1] axis.
pub fn metric_chart(
    key: &str,
    lines: &[Line],
    smoothing: f64,
    (width, height): (f64, f64),
) -> String {
    let (title, y_label) = NAMED
        .iter()
        .find(|n| n.0 == key)
        .map_or((key, key.rsplit('/').next().unwrap_or(key)), |n| (n.1, n.2));
    let series: Vec<Series> = lines
        .iter()
        .map(|l| {
            let raw: Vec<(f64, f64)> = l.points.iter().map(|&(s, v)| (s as f64, v)).collect();
            Series {
                label: l.label.clone(),
                points: smooth(&raw, smoothing),
            }
        })
        .collect();
    let chart = Chart::new(title, "env steps", y_label).sized(width, height);
    let fraction = key.ends_with("completion_rate") || key == keys::TARGETS_REACHED;
    let chart = if fraction {
        chart.y_range(0.0, 1.0)
    } else {
        chart
    };
    chart.render(&series)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rate_keeps_its_unit_axis_and_a_named_key_its_title() {
        let svg = metric_chart(
            keys::COMPLETION_RATE,
            &[Line {
                label: String::new(),
                points: vec![(0, 0.0), (1000, 0.0)],
            }],
            0.0,
            (400.0, 200.0),
        );
        assert!(svg.contains("Task completion rate") && svg.contains(">fraction of episodes<"));
        // The axis runs 0 … 1, not −0.5 … 0.5 around a constant 0.
        assert!(
            svg.contains(">1</text>") && !svg.contains(">-0.5<"),
            "{svg}"
        );
        let other = metric_chart("losses/odd_key", &[], 0.0, (400.0, 200.0));
        assert!(other.contains("losses/odd_key") && other.contains("no data yet"));
    }
}
