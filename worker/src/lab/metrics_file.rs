//! A training directory's `metrics.jsonl`: reading it back into series, and smoothing them.

use std::collections::BTreeMap;
use std::fs;
use std::io::BufRead;
use std::path::Path;

use anyhow::Context;

/// Metrics of one run by key, `(env step, value)` in order.
pub type Metrics = BTreeMap<String, Vec<(f64, f64)>>;

/// Reads `metrics.jsonl` into `key → [(step, value)]`.
pub fn read_metrics(
    path: &Path,
) -> anyhow::Result<std::collections::BTreeMap<String, Vec<(f64, f64)>>> {
    let f = fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut m: std::collections::BTreeMap<String, Vec<(f64, f64)>> = Default::default();
    for line in std::io::BufReader::new(f).lines() {
        let v: serde_json::Value = match serde_json::from_str(&line?) {
            Ok(v) => v,
            Err(_) => continue,
        };
        if let (Some(s), Some(k), Some(x)) =
            (v["step"].as_f64(), v["key"].as_str(), v["value"].as_f64())
        {
            m.entry(k.to_string()).or_default().push((s, x));
        }
    }
    Ok(m)
}

/// Trailing moving average over `w` points (curves of noisy per-iteration means).
pub fn smooth(points: &[(f64, f64)], w: usize) -> Vec<(f64, f64)> {
    (0..points.len())
        .map(|i| {
            let lo = i.saturating_sub(w.saturating_sub(1));
            let n = (i + 1 - lo) as f64;
            (
                points[i].0,
                points[lo..=i].iter().map(|p| p.1).sum::<f64>() / n,
            )
        })
        .collect()
}
