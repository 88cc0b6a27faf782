//! Checks an uploaded demonstration dataset before it is stored: the worker's own reader
//! (`coalition_worker::demo::Dataset`) must accept it whole — magic, version, length,
//! checksum, header, and the observation layout its header declares.

use std::path::Path;

use coalition_worker::demo::{Dataset, DatasetHeader};

use crate::error::{Error, Result};

/// Refuses a file that is not a complete, uncorrupted dataset; returns the description of the
/// observation layout it was recorded for.
pub fn validate(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path)?;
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
    let d = Dataset::from_bytes(&bytes, &header.obs_layout).map_err(|e| bad(e.to_string()))?;
    if d.is_empty() {
        return Err(bad("it holds no (observation, action) pairs".into()));
    }
    Ok(d.obs_layout().describe())
}
