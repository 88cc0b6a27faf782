//! Checks an uploaded demonstration dataset before it is stored: the worker's own reader
//! (`coalition_worker::demo::Dataset`) must accept it whole — magic, version, length,
//! checksum, header, and the observation layout its header declares — and every number in it
//! must be finite (a NaN or ±inf would only surface as a diverged training run).

use std::path::Path;

use coalition_worker::demo::{Dataset, DatasetHeader};

use crate::error::{Error, Result};

/// Refuses a file that is not a complete, uncorrupted dataset; returns the description of the
/// observation layout it was recorded for.
pub fn validate(path: &Path) -> Result<String> {
    validate_bytes(&std::fs::read(path)?)
}

/// [`validate`] of a file's bytes.
pub fn validate_bytes(bytes: &[u8]) -> Result<String> {
    let bad =
        |why: String| Error::invalid("data", format!("not a usable demonstration dataset: {why}"));
    // The header says which layout the file claims; the full reader then checks everything
    // against it (a file whose header and body disagree is refused there).
    let hlen = bytes
        .get(12..20)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as usize)
        .ok_or_else(|| bad("shorter than its header".into()))?;
    let header: DatasetHeader = bytes
        .get(20..20usize.saturating_add(hlen))
        .ok_or_else(|| bad("truncated header".into()))
        .and_then(|h| serde_json::from_slice(h).map_err(|e| bad(format!("header: {e}"))))?;
    let d = Dataset::from_bytes(bytes, &header.obs_layout).map_err(|e| bad(e.to_string()))?;
    if d.is_empty() {
        return Err(bad("it holds no (observation, action) pairs".into()));
    }
    for (what, values, width) in [
        ("observation", d.observations(), d.obs_dim()),
        ("action", d.actions(), d.act_dim()),
    ] {
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(bad(format!(
                "{what} row {} column {} is {}; every value must be a finite number",
                i / width.max(1),
                i % width.max(1),
                values[i]
            )));
        }
    }
    Ok(d.obs_layout().describe())
}

#[cfg(test)]
mod tests {
    use coalition_worker::demo::{Dataset, EpisodeMeta};
    use coalition_worker::sim::SimConfig;

    use super::*;

    fn file_with(poison: Option<(bool, usize, f32)>) -> tempfile::NamedTempFile {
        let cfg = SimConfig::default();
        let d = coalition_worker::sim::ObsLayout::from_config(&cfg).dim();
        let rows = 3;
        let mut obs = vec![0.25f32; rows * d];
        let mut act = vec![0.5f32; rows * 5];
        if let Some((in_obs, i, v)) = poison {
            if in_obs { obs[i] = v } else { act[i] = v }
        }
        let ep = EpisodeMeta {
            scenario: None,
            seed: 1,
            start: 0,
            len: rows as u64,
            success: true,
            episode_return: 1.0,
            collisions: 0,
            bad_targets: 0,
            uav_airborne_steps: 0,
        };
        let ds = Dataset::new(cfg, "test", vec![ep], vec![], obs, act).unwrap();
        let f = tempfile::NamedTempFile::new().unwrap();
        std::fs::write(f.path(), ds.to_bytes()).unwrap();
        f
    }

    /// Issue 13 (5): NaN/±inf passed validation and failed only when a worker trained on
    /// them ("training diverged: losses/bc_loss is NaN at iteration 0").
    #[test]
    fn non_finite_values_are_refused_naming_row_and_column() {
        validate(file_with(None).path()).expect("a finite dataset passes");
        let d = SimConfig::default();
        let dim = coalition_worker::sim::ObsLayout::from_config(&d).dim();
        for (in_obs, i, v, want) in [
            (true, dim + 7, f32::NAN, "observation row 1 column 7 is NaN"),
            (true, 0, f32::INFINITY, "observation row 0 column 0 is inf"),
            (
                false,
                11,
                f32::NEG_INFINITY,
                "action row 2 column 1 is -inf",
            ),
        ] {
            match validate(file_with(Some((in_obs, i, v))).path()) {
                Err(Error::InvalidArgument { field, message }) => {
                    assert_eq!(field, "data");
                    assert!(message.contains(want), "{message}");
                }
                other => panic!("{want}: expected a refusal, got {other:?}"),
            }
        }
    }
}
