//! The file a policy download serves, in the format asked for: the stored
//! `policy.safetensors` itself, or its ONNX model, made from it on the first request and kept
//! beside it (so REST ranges, gRPC offsets and ETags work on it as on any artifact).

use std::path::{Path, PathBuf};

use sha2::Digest;

use crate::error::{Error, Result};
use crate::store::Checkpoint;

/// The formats a policy is served in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PolicyFormat {
    /// The exported `coalition-policy/1` safetensors file.
    Safetensors,
    /// The ONNX model of `coalition export --onnx`.
    Onnx,
}

impl PolicyFormat {
    /// Parses the `format` of a request; empty means safetensors.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "" | "safetensors" => Ok(Self::Safetensors),
            "onnx" => Ok(Self::Onnx),
            other => Err(Error::invalid(
                "format",
                format!("must be `safetensors` or `onnx` (got `{other}`)"),
            )),
        }
    }

    /// The file name extension.
    pub fn extension(self) -> &'static str {
        match self {
            Self::Safetensors => "safetensors",
            Self::Onnx => "onnx",
        }
    }
}

/// A file to send: where it is, its size and SHA-256.
#[derive(Debug)]
pub struct ServedFile {
    /// Absolute path.
    pub path: PathBuf,
    /// Bytes.
    pub size: u64,
    /// SHA-256, lowercase hex.
    pub sha256: String,
}

/// The file of the policy `p` (whose file is at `stored`) in `format`.
pub async fn served_file(
    p: &Checkpoint,
    stored: PathBuf,
    format: PolicyFormat,
) -> Result<ServedFile> {
    match format {
        PolicyFormat::Safetensors => Ok(ServedFile {
            path: stored,
            size: p.size_bytes as u64,
            sha256: p.sha256.clone(),
        }),
        PolicyFormat::Onnx => tokio::task::spawn_blocking(move || onnx_beside(&stored))
            .await
            .map_err(|e| Error::Internal(format!("ONNX conversion task: {e}")))?,
    }
}

/// The ONNX model beside the policy file at `stored` (same name, `.onnx`), written through a
/// temporary file and a rename the first time, so that concurrent first requests never see
/// a partial file.
fn onnx_beside(stored: &Path) -> Result<ServedFile> {
    let path = stored.with_extension("onnx");
    if !path.exists() {
        // Unique per process and request, in the same directory so the rename is atomic.
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let tmp = path.with_extension(format!("onnx.tmp-{}-{nanos}", std::process::id()));
        // The conversion `coalition export --onnx` runs.
        if let Err(e) = coalition_worker::lab::onnx_from_policy(stored, &tmp) {
            let _ = std::fs::remove_file(&tmp);
            return Err(Error::Internal(format!(
                "converting the policy to ONNX: {e:#}"
            )));
        }
        if let Err(e) = std::fs::rename(&tmp, &path) {
            let _ = std::fs::remove_file(&tmp);
            return Err(e.into());
        }
    }
    let bytes = std::fs::read(&path)?;
    Ok(ServedFile {
        size: bytes.len() as u64,
        sha256: hex::encode(sha2::Sha256::digest(&bytes)),
        path,
    })
}
