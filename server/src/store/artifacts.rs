//! Artifacts: checkpoints, policies and datasets as files under the data directory. Every
//! upload is written to this process's `tmp/p-…/` directory under a random name, size-limited, hashed while it arrives,
//! checked, and only then renamed into place and recorded (path, size, SHA-256) in the
//! database; an upload that fails or is dropped half-way removes its temporary file.

use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};

use sha2::Digest;
use sqlx::FromRow;

use super::{LeaseToken, TenantId};
use super::{Store, new_id, random_hex};
use crate::error::{Error, Result};

/// What a stored training artifact is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArtifactKind {
    /// Complete training state.
    Checkpoint,
    /// The exported policy.
    Policy,
    /// An evaluation episode's path plot (SVG).
    EvalPlot,
}

impl ArtifactKind {
    /// The name stored in the database.
    pub fn as_str(self) -> &'static str {
        match self {
            ArtifactKind::Checkpoint => "checkpoint",
            ArtifactKind::Policy => "policy",
            ArtifactKind::EvalPlot => "eval_plot",
        }
    }
}

impl fmt::Display for ArtifactKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A stored checkpoint or policy.
#[derive(Debug, Clone, FromRow)]
pub struct Checkpoint {
    /// Id.
    pub id: String,
    /// Owning experiment.
    pub experiment_id: String,
    /// `checkpoint` or `policy`.
    pub kind: String,
    /// Env step.
    pub step: i64,
    /// Path relative to the data directory.
    pub path: String,
    /// Bytes.
    pub size_bytes: i64,
    /// SHA-256, hex.
    pub sha256: String,
    /// Created, ms.
    pub created_at: i64,
}

/// A stored dataset.
#[derive(Debug, Clone, FromRow)]
pub struct Dataset {
    /// Id.
    pub id: String,
    /// Owning tenant.
    pub tenant_id: TenantId,
    /// Display name.
    pub name: String,
    /// Path relative to the data directory.
    pub path: String,
    /// Bytes.
    pub size_bytes: i64,
    /// SHA-256, hex.
    pub sha256: String,
    /// Observation layout it was recorded for.
    pub obs_layout: String,
    /// Created, ms.
    pub created_at: i64,
}

/// An upload in progress: a temporary file, its running size and hash. Dropping it without
/// [`Upload::finish`] deletes the file.
#[derive(Debug)]
pub struct Upload {
    tmp: PathBuf,
    file: Option<std::fs::File>,
    hasher: sha2::Sha256,
    written: u64,
    expected_size: u64,
    expected_sha: String,
}

/// A checked upload, ready to be moved into place.
#[derive(Debug)]
pub struct Verified {
    tmp: PathBuf,
    /// Bytes.
    pub size: u64,
    /// SHA-256, hex.
    pub sha256: String,
}

impl Drop for Verified {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.tmp);
    }
}

impl Verified {
    /// The temporary file (for format checks before it is stored).
    pub fn path(&self) -> &Path {
        &self.tmp
    }
}

impl Upload {
    /// Starts an upload of `size` bytes (at most `limit`) whose SHA-256 should be `sha256`.
    pub fn begin(store: &Store, size: u64, sha256: &str, limit: u64) -> Result<Self> {
        if size == 0 {
            return Err(Error::invalid("size_bytes", "must be at least 1"));
        }
        if size > limit {
            return Err(Error::ResourceExhausted(format!(
                "upload of {size} bytes is over the limit of {limit} bytes"
            )));
        }
        let sha = sha256.to_ascii_lowercase();
        if sha.len() != 64 || !sha.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(Error::invalid("sha256", "must be 64 hex digits"));
        }
        let tmp = store.tmp_dir().join(format!("upload-{}", random_hex(8)));
        let file = std::fs::File::create(&tmp)?;
        Ok(Self {
            tmp,
            file: Some(file),
            hasher: sha2::Sha256::new(),
            written: 0,
            expected_size: size,
            expected_sha: sha,
        })
    }

    /// Appends bytes; refuses anything beyond the announced size.
    pub fn write(&mut self, data: &[u8]) -> Result<()> {
        if self.written + data.len() as u64 > self.expected_size {
            return Err(Error::invalid(
                "data",
                format!("more bytes than the {} announced", self.expected_size),
            ));
        }
        if let Some(f) = self.file.as_mut() {
            f.write_all(data)?;
        }
        self.hasher.update(data);
        self.written += data.len() as u64;
        Ok(())
    }

    /// Checks size and hash and syncs the file.
    pub fn finish(mut self) -> Result<Verified> {
        if self.written != self.expected_size {
            return Err(Error::invalid(
                "data",
                format!(
                    "upload ended after {} of {} bytes",
                    self.written, self.expected_size
                ),
            ));
        }
        let sha = hex::encode(std::mem::take(&mut self.hasher).finalize());
        if sha != self.expected_sha {
            return Err(Error::invalid(
                "sha256",
                "does not match the bytes received",
            ));
        }
        if let Some(f) = self.file.take() {
            f.sync_all()?;
        }
        Ok(Verified {
            tmp: std::mem::take(&mut self.tmp),
            size: self.written,
            sha256: sha,
        })
    }
}

impl Drop for Upload {
    fn drop(&mut self) {
        if !self.tmp.as_os_str().is_empty() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Checks that a file is safetensors-shaped: an 8-byte little-endian header length and that
/// many bytes of JSON object, within the file.
pub fn check_safetensors(path: &Path) -> Result<()> {
    use std::io::Read;
    let bad = |why: &str| Error::invalid("data", format!("not a safetensors file: {why}"));
    let mut f = std::fs::File::open(path)?;
    let len = f.metadata()?.len();
    let mut n = [0u8; 8];
    f.read_exact(&mut n)
        .map_err(|_| bad("shorter than its header length"))?;
    let n = u64::from_le_bytes(n);
    if n == 0 || n > 100 << 20 || 8 + n > len {
        return Err(bad("header length out of range"));
    }
    let mut header = vec![0u8; n as usize];
    f.read_exact(&mut header)
        .map_err(|_| bad("truncated header"))?;
    match serde_json::from_slice::<serde_json::Value>(&header) {
        Ok(serde_json::Value::Object(_)) => Ok(()),
        _ => Err(bad("header is not a JSON object")),
    }
}

/// Checks that a file is a standalone SVG document (UTF-8, `<svg` first, `</svg>` last).
pub fn check_svg(path: &Path) -> Result<()> {
    let bad = |why: &str| Error::invalid("data", format!("not an SVG document: {why}"));
    let text = String::from_utf8(std::fs::read(path)?).map_err(|_| bad("not UTF-8"))?;
    let t = text.trim();
    let body = match t.strip_prefix("<?xml") {
        Some(rest) => rest
            .split_once("?>")
            .map(|x| x.1.trim_start())
            .unwrap_or(""),
        None => t,
    };
    if body.starts_with("<svg") && t.ends_with("</svg>") {
        Ok(())
    } else {
        Err(bad("it must start with <svg and end with </svg>"))
    }
}

/// Deletes the rows of all but the newest `keep` (at least one) checkpoints of the experiment
/// and returns their files' paths, to remove once the transaction has committed.
async fn prune_checkpoints(
    tx: &mut sqlx::AnyConnection,
    experiment_id: &str,
    keep: usize,
) -> Result<Vec<String>> {
    Ok(sqlx::query_scalar(
        "DELETE FROM checkpoints WHERE id IN (
             SELECT id FROM checkpoints WHERE experiment_id = $1 AND kind = 'checkpoint'
             ORDER BY step DESC LIMIT 9223372036854775807 OFFSET $2)
         RETURNING path",
    )
    .bind(experiment_id)
    .bind(keep.max(1) as i64)
    .fetch_all(&mut *tx)
    .await?)
}

const CHECKPOINT_COLUMNS: &str =
    "id, experiment_id, kind, step, path, size_bytes, sha256, created_at";

impl Store {
    /// Moves a verified upload into place as the experiment's `kind` artifact at `step` and
    /// records it, fenced by the lease; an artifact of the same kind and step is replaced.
    /// Of kind `checkpoint`, only the newest `keep_checkpoints` (at least one) are kept: the
    /// older ones' rows and files go in the same transaction, so that a long run's storage is
    /// bounded (a resume needs only the latest).
    pub async fn store_checkpoint(
        &self,
        experiment_id: &str,
        lease_token: &LeaseToken,
        kind: ArtifactKind,
        step: u64,
        file: Verified,
        keep_checkpoints: usize,
    ) -> Result<Checkpoint> {
        let id = new_id("ckpt");
        let ext = match kind {
            ArtifactKind::EvalPlot => "svg",
            ArtifactKind::Checkpoint | ArtifactKind::Policy => "safetensors",
        };
        let rel = format!(
            "artifacts/{experiment_id}/{kind}-{step:012}-{}.{ext}",
            &id[5..]
        );
        let abs = self.artifact_root().join(&rel);
        if let Some(dir) = abs.parent() {
            std::fs::create_dir_all(dir)?;
        }
        let now = self.now_ms();
        let mut tx = self.begin_write().await?;
        super::hold_lease(&mut tx, self.backend, experiment_id, lease_token).await?;
        let old: Option<String> = sqlx::query_scalar(
            "SELECT path FROM checkpoints WHERE experiment_id = $1 AND kind = $2 AND step = $3",
        )
        .bind(experiment_id)
        .bind(kind.as_str())
        .bind(step as i64)
        .fetch_optional(&mut *tx)
        .await?;
        std::fs::rename(&file.tmp, &abs)?;
        let res = sqlx::query(
            "INSERT INTO checkpoints (id, experiment_id, kind, step, path, size_bytes, sha256, created_at)
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8)
             ON CONFLICT (experiment_id, kind, step) DO UPDATE SET
               id = excluded.id, path = excluded.path, size_bytes = excluded.size_bytes,
               sha256 = excluded.sha256, created_at = excluded.created_at",
        )
        .bind(&id)
        .bind(experiment_id)
        .bind(kind.as_str())
        .bind(step as i64)
        .bind(&rel)
        .bind(file.size as i64)
        .bind(&file.sha256)
        .bind(now)
        .execute(&mut *tx)
        .await;
        let committed: Result<Vec<String>> = async {
            res?;
            let pruned = if kind == ArtifactKind::Checkpoint {
                prune_checkpoints(&mut tx, experiment_id, keep_checkpoints).await?
            } else {
                Vec::new()
            };
            tx.commit().await?;
            Ok(pruned)
        }
        .await;
        let pruned = committed.inspect_err(|_| {
            let _ = std::fs::remove_file(&abs);
        })?;
        for old in old.into_iter().chain(pruned) {
            let _ = std::fs::remove_file(self.artifact_root().join(old));
        }
        Ok(Checkpoint {
            id,
            experiment_id: experiment_id.to_string(),
            kind: kind.as_str().to_string(),
            step: step as i64,
            path: rel,
            size_bytes: file.size as i64,
            sha256: file.sha256.clone(),
            created_at: now,
        })
    }

    /// An experiment's checkpoints and policy, ascending step (no tenant check: callers
    /// have already fetched the experiment for the tenant).
    pub async fn checkpoints(&self, experiment_id: &str) -> Result<Vec<Checkpoint>> {
        Ok(sqlx::query_as::<_, Checkpoint>(sqlx::AssertSqlSafe(format!(
            "SELECT {CHECKPOINT_COLUMNS} FROM checkpoints WHERE experiment_id = $1 ORDER BY step, kind"
        )))
        .bind(experiment_id)
        .fetch_all(&self.pool)
        .await?)
    }

    /// The latest artifact of `kind`, if any.
    pub async fn latest_checkpoint(
        &self,
        experiment_id: &str,
        kind: ArtifactKind,
    ) -> Result<Option<Checkpoint>> {
        Ok(sqlx::query_as::<_, Checkpoint>(sqlx::AssertSqlSafe(format!(
            "SELECT {CHECKPOINT_COLUMNS} FROM checkpoints WHERE experiment_id = $1 AND kind = $2
             ORDER BY step DESC LIMIT 1"
        )))
        .bind(experiment_id)
        .bind(kind.as_str())
        .fetch_optional(&self.pool)
        .await?)
    }

    /// One checkpoint of an experiment.
    pub async fn checkpoint(&self, experiment_id: &str, id: &str) -> Result<Checkpoint> {
        sqlx::query_as::<_, Checkpoint>(sqlx::AssertSqlSafe(format!(
            "SELECT {CHECKPOINT_COLUMNS} FROM checkpoints WHERE experiment_id = $1 AND id = $2"
        )))
        .bind(experiment_id)
        .bind(id)
        .fetch_optional(&self.pool)
        .await?
        .ok_or_else(|| Error::NotFound(format!("checkpoint `{id}`")))
    }

    /// Moves a verified dataset upload into place and records it for the tenant.
    pub async fn store_dataset(
        &self,
        tenant_id: &TenantId,
        name: &str,
        obs_layout: &str,
        file: Verified,
        quota: u64,
    ) -> Result<Dataset> {
        crate::error::check_chars("name", name, 128)?;
        let id = new_id("ds");
        let rel = format!("datasets/{id}.bin");
        let abs = self.artifact_root().join(&rel);
        std::fs::rename(&file.tmp, &abs)?;
        let now = self.now_ms();
        // The quota is checked in the insert itself, under the tenant's row lock on
        // PostgreSQL: two uploads finishing together cannot both fit under it.
        let insert = async {
            let mut tx = self.begin_write().await?;
            sqlx::query(sqlx::AssertSqlSafe(format!(
                "SELECT 1 FROM tenants WHERE id = $1{}",
                self.backend.for_update()
            )))
            .bind(tenant_id)
            .execute(&mut *tx)
            .await?;
            let done = sqlx::query(
                "INSERT INTO datasets (id, tenant_id, name, path, size_bytes, sha256, obs_layout, created_at)
                 SELECT $1, $2, $3, $4, $5, $6, $7, $8
                 WHERE (SELECT CAST(COALESCE(SUM(size_bytes), 0) AS BIGINT) FROM datasets
                        WHERE tenant_id = $2) + $5 <= $9",
            )
            .bind(&id)
            .bind(tenant_id)
            .bind(name)
            .bind(&rel)
            .bind(file.size as i64)
            .bind(&file.sha256)
            .bind(obs_layout)
            .bind(now)
            .bind(i64::try_from(quota).unwrap_or(i64::MAX))
            .execute(&mut *tx)
            .await?;
            tx.commit().await?;
            Ok::<_, Error>(done)
        };
        let res = insert.await;
        let refused = match res {
            Ok(r) if r.rows_affected() == 1 => None,
            Ok(_) => Some(Error::ResourceExhausted(format!(
                "the tenant's datasets would hold more than its quota of {quota} bytes; delete one or ask for a larger quota"
            ))),
            Err(e) => Some(e),
        };
        if let Some(e) = refused {
            let _ = std::fs::remove_file(&abs);
            return Err(e);
        }
        Ok(Dataset {
            id,
            tenant_id: tenant_id.clone(),
            name: name.to_string(),
            path: rel,
            size_bytes: file.size as i64,
            sha256: file.sha256.clone(),
            obs_layout: obs_layout.to_string(),
            created_at: now,
        })
    }

    /// One of the tenant's datasets; `NotFound` also for another tenant's.
    pub async fn dataset(&self, tenant_id: &TenantId, id: &str) -> Result<Dataset> {
        sqlx::query_as::<_, Dataset>(
            "SELECT id, tenant_id, name, path, size_bytes, sha256, obs_layout, created_at FROM datasets
             WHERE id = $1 AND tenant_id = $2",
        )
        .bind(id)
        .bind(tenant_id)
        .fetch_optional(&self.pool)
        .await?
        .ok_or_else(|| Error::NotFound(format!("dataset `{id}`")))
    }

    /// Bytes of the datasets `tenant_id` stores.
    pub async fn dataset_bytes(&self, tenant_id: &TenantId) -> Result<u64> {
        let n: i64 = sqlx::query_scalar(
            "SELECT CAST(COALESCE(SUM(size_bytes), 0) AS BIGINT) FROM datasets WHERE tenant_id = $1",
        )
        .bind(tenant_id)
        .fetch_one(&self.pool)
        .await?;
        Ok(n.max(0) as u64)
    }

    /// The tenant's datasets, newest first.
    pub async fn datasets(&self, tenant_id: &TenantId) -> Result<Vec<Dataset>> {
        Ok(sqlx::query_as::<_, Dataset>(
            "SELECT id, tenant_id, name, path, size_bytes, sha256, obs_layout, created_at FROM datasets
             WHERE tenant_id = $1 ORDER BY created_at DESC, id DESC",
        )
        .bind(tenant_id)
        .fetch_all(&self.pool)
        .await?)
    }

    /// Absolute path of a stored artifact.
    pub fn artifact_path(&self, rel: &str) -> PathBuf {
        self.artifact_root().join(rel)
    }
}
