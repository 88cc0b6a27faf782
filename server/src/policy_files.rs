//! The file a policy download serves, in the format asked for: the stored
//! `policy.safetensors` itself, or its ONNX model, made from it on the first request and kept
//! beside it (so REST ranges, gRPC offsets and ETags work on it as on any artifact); or, for
//! an ended run, the policy of its latest checkpoint (a cancelled or failed run has no
//! exported policy), made the same way as `coalition export --checkpoint`.

use std::path::{Path, PathBuf};

use sha2::Digest;

use crate::error::{Error, Result};
use crate::store::{ArtifactKind, Checkpoint, Experiment, Store};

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

/// Where a downloaded policy comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PolicySource {
    /// The policy the run exported (at its end, and at evaluations).
    Exported,
    /// The policy of the run's latest checkpoint, for a run that ended without one (cancelled,
    /// failed).
    Checkpoint,
}

impl PolicySource {
    /// Parses request field `field`; empty means the exported policy.
    pub fn parse(field: &str, s: &str) -> Result<Self> {
        match s {
            "" | "policy" => Ok(Self::Exported),
            "checkpoint" => Ok(Self::Checkpoint),
            other => Err(Error::invalid(
                field,
                format!("must be `policy` or `checkpoint` (got `{other}`)"),
            )),
        }
    }
}

/// The file a download of `e`'s policy from `source` in `format` sends, and the env step it
/// is of. A checkpoint's policy only for an ended run (`field` names the source in the
/// refusal), whose checkpoints no longer change.
pub async fn policy_file(
    store: &Store,
    e: &Experiment,
    (source, field): (PolicySource, &str),
    format: PolicyFormat,
) -> Result<(ServedFile, u64)> {
    let kind = match source {
        PolicySource::Exported => ArtifactKind::Policy,
        PolicySource::Checkpoint => ArtifactKind::Checkpoint,
    };
    if source == PolicySource::Checkpoint && !e.state().is_terminal() {
        return Err(Error::invalid(
            field,
            format!(
                "`checkpoint` needs an ended experiment (this one is {}); its policy is exported when it ends",
                e.state
            ),
        ));
    }
    let c = store
        .latest_checkpoint(&e.id, kind)
        .await?
        .ok_or_else(|| Error::NotFound(format!("{} of experiment `{}`", kind.as_str(), e.id)))?;
    let stored = store.artifact_path(&c.path);
    let file = match source {
        PolicySource::Exported => served_file(&c, stored, format).await?,
        PolicySource::Checkpoint => {
            let dataset = match &e.dataset_id {
                Some(d) => Some(store.artifact_path(&store.dataset(&e.tenant_id, d).await?.path)),
                None => None,
            };
            from_checkpoint(stored, dataset, format).await?
        }
    };
    Ok((file, c.step as u64))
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
async fn served_file(p: &Checkpoint, stored: PathBuf, format: PolicyFormat) -> Result<ServedFile> {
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
async fn from_checkpoint(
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
