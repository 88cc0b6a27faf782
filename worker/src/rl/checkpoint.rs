//! safetensors files with a JSON header: the writer and reader shared by training checkpoints
//! and exported policies. Writes go to a sibling temporary file that is then renamed, so a
//! crash never leaves a half-written checkpoint under the real name.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};

use super::error::TrainError;

/// Writes `tensors` and string `metadata` (safetensors' `__metadata__`) to `path` atomically.
pub fn write(
    path: &Path,
    tensors: Vec<(String, Tensor)>,
    metadata: HashMap<String, String>,
) -> Result<(), TrainError> {
    let mut bytes = safetensors::serialize(tensors, Some(metadata))
        .map_err(|e| TrainError::Checkpoint(format!("serialising {}: {e}", path.display())))?;
    sort_header(&mut bytes);
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(|e| TrainError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| TrainError::io(path, e))?;
    Ok(())
}

/// Rewrites the JSON header of serialised safetensors `bytes` with its keys sorted, so that
/// identical tensors and metadata give identical bytes: safetensors writes the metadata map in
/// hash-map order, which differs from run to run. serde_json's map is ordered by key, and the
/// sorted header is exactly as long as the written one (same keys and values), so it is padded
/// to the same length and no tensor offset moves.
fn sort_header(bytes: &mut [u8]) {
    let Some(len) = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap()) as usize)
    else {
        return;
    };
    let Some(header) = bytes.get(8..8 + len) else {
        return;
    };
    let Ok(value) = serde_json::from_slice::<serde_json::Value>(header) else {
        return;
    };
    let Ok(sorted) = serde_json::to_vec(&value) else {
        return;
    };
    if sorted.len() <= len {
        bytes[8..8 + sorted.len()].copy_from_slice(&sorted);
        bytes[8 + sorted.len()..8 + len].fill(b' ');
    }
}

/// Tensors by name and the string metadata of a safetensors file.
pub type Contents = (HashMap<String, Tensor>, HashMap<String, String>);

/// Reads the tensors and metadata of a safetensors file; a truncated or corrupt file is an
/// error, never half-loaded.
pub fn read(path: &Path) -> Result<Contents, TrainError> {
    let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| TrainError::Checkpoint(format!("{}: {e}", path.display())))?;
    let metadata = meta.metadata().clone().unwrap_or_default();
    let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
        .map_err(|e| TrainError::Checkpoint(format!("{}: {e}", path.display())))?;
    Ok((tensors, metadata))
}

/// The tensor `name`, or an error naming it.
pub fn take(tensors: &HashMap<String, Tensor>, name: &str) -> Result<Tensor, TrainError> {
    tensors
        .get(name)
        .cloned()
        .ok_or_else(|| TrainError::Checkpoint(format!("missing tensor `{name}`")))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 13 (9): two runs of the same spec and seed gave identical tensors but policy files
    /// with different SHA-256 — the metadata was written in hash-map order.
    #[test]
    fn the_same_tensors_and_metadata_give_the_same_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let file = |name: &str| {
            let t = Tensor::from_slice(&[1f32, 2., 3.], 3, &Device::Cpu).unwrap();
            let u = Tensor::from_slice(&[4f32], 1, &Device::Cpu).unwrap();
            // A fresh map each time: a new random hash order.
            let meta: HashMap<String, String> = (0..20)
                .map(|i| (format!("key{i}"), format!("value {i}")))
                .collect();
            let path = dir.path().join(name);
            write(&path, vec![("b".into(), u), ("a".into(), t)], meta).unwrap();
            path
        };
        let (first, second) = (file("1.safetensors"), file("2.safetensors"));
        assert_eq!(
            std::fs::read(&first).unwrap(),
            std::fs::read(&second).unwrap()
        );
        let (tensors, meta) = read(&first).unwrap();
        assert_eq!(meta.len(), 20);
        assert_eq!(meta["key7"], "value 7");
        assert_eq!(tensors["a"].to_vec1::<f32>().unwrap(), [1., 2., 3.]);
        assert_eq!(tensors["b"].to_vec1::<f32>().unwrap(), [4.]);
    }
}
