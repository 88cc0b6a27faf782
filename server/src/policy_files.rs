//! The file a policy download serves, in the format asked for: the stored
//! `policy.safetensors` itself, or its ONNX model, made from it on the first request and kept
//! beside it (so REST ranges, gRPC offsets and ETags work on it as on any artifact); or, for
//! an ended run, the policy of its latest checkpoint (a cancelled or failed run has no
//! exported policy), made the same way as `coalition export --checkpoint`.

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
        PolicyFormat::Onnx => blocking(move || onnx_beside(&stored)).await,
    }
}

/// The policy of the checkpoint at `checkpoint` in `format` (`dataset`: the run's τ_E file,
/// when it trained on an uploaded one), made beside it on the first request.
pub async fn from_checkpoint(
    checkpoint: PathBuf,
    dataset: Option<PathBuf>,
    format: PolicyFormat,
) -> Result<ServedFile> {
    blocking(move || {
        let policy = derived_beside(&checkpoint, "policy.safetensors", |tmp| {
            coalition_worker::lab::policy_from_checkpoint(&checkpoint, dataset.as_deref(), tmp)
        })?;
        match format {
            PolicyFormat::Safetensors => Ok(policy),
            PolicyFormat::Onnx => onnx_beside(&policy.path),
        }
    })
    .await
}

/// Runs a conversion off the async threads.
async fn blocking(f: impl FnOnce() -> Result<ServedFile> + Send + 'static) -> Result<ServedFile> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| Error::Internal(format!("policy conversion task: {e}")))?
}

/// The ONNX model beside the policy file at `stored` (same name, `.onnx`).
fn onnx_beside(stored: &Path) -> Result<ServedFile> {
    derived_beside(stored, "onnx", |tmp| {
        // The conversion `coalition export --onnx` runs.
        coalition_worker::lab::onnx_from_policy(stored, tmp).map(|_| ())
    })
}

/// The file `make` writes from `stored`, kept beside it with extension `ext`: written through
/// a temporary file and a rename the first time, so that concurrent first requests never see
/// a partial file.
fn derived_beside(
    stored: &Path,
    ext: &str,
    make: impl FnOnce(&Path) -> anyhow::Result<()>,
) -> Result<ServedFile> {
    let path = stored.with_extension(ext);
    if !path.exists() {
        // Unique per process and request, in the same directory so the rename is atomic.
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let tmp = path.with_extension(format!("{ext}.tmp-{}-{nanos}", std::process::id()));
        if let Err(e) = make(&tmp) {
            let _ = std::fs::remove_file(&tmp);
            return Err(Error::Internal(format!(
                "making the policy's {ext} file: {e:#}"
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
