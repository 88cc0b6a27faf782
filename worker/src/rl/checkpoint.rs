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
    let bytes = safetensors::serialize(tensors, Some(metadata))
        .map_err(|e| TrainError::Checkpoint(format!("serialising {}: {e}", path.display())))?;
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(|e| TrainError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| TrainError::io(path, e))?;
    Ok(())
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
