//! The SQLite store: one file `coalition.db` in the data directory, opened through sqlx with
//! WAL, a busy timeout and foreign keys, migrations embedded and applied at open. Artifacts are
//! files under the data directory; the database holds their path, size and SHA-256.
//!
//! The store has its own types (no protobuf here); every time comes from an injectable
//! [`Clock`] so the queue can be tested without waiting.

pub mod artifacts;
pub mod experiments;
pub mod ids;
pub mod metrics;
pub mod tenants;

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Arc;
use std::sync::atomic::{AtomicI64, Ordering};
use std::time::Duration;

use sqlx::SqlitePool;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};

use crate::error::{Error, Result};

pub use artifacts::{ArtifactKind, Checkpoint, Dataset};
pub use experiments::{Experiment, ExperimentState, NewExperiment, Page};
pub use ids::{LeaseToken, TenantId};
pub use metrics::{Evaluation, MetricPoint, Series, Summary};
pub use tenants::{ApiKey, Tenant};

/// Milliseconds since the Unix epoch, from a source tests can control.
pub trait Clock: Send + Sync + std::fmt::Debug {
    /// Now, ms since the Unix epoch.
    fn now_ms(&self) -> i64;
}

/// The system clock.
#[derive(Debug, Default, Clone, Copy)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now_ms(&self) -> i64 {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_millis() as i64)
            .unwrap_or(0)
    }
}

/// A clock that moves only when told to (tests).
#[derive(Debug, Default)]
pub struct ManualClock(AtomicI64);

impl ManualClock {
    /// A clock reading `ms`.
    pub fn new(ms: i64) -> Self {
        Self(AtomicI64::new(ms))
    }

    /// Moves the clock forward by `ms`.
    pub fn advance(&self, ms: i64) {
        self.0.fetch_add(ms, Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now_ms(&self) -> i64 {
        self.0.load(Ordering::SeqCst)
    }
}

/// A random id with a readable prefix, e.g. `exp_3f9c…` (96 random bits, hex).
pub fn new_id(prefix: &str) -> String {
    format!("{prefix}_{}", random_hex(12))
}

/// `n` random bytes from the OS, as lowercase hex.
pub fn random_hex(n: usize) -> String {
    let mut b = vec![0u8; n];
    // The OS generator failing is not recoverable; nothing sensible can run without it.
    getrandom::fill(&mut b).expect("the operating system's random number generator failed");
    hex::encode(b)
}

/// SHA-256 of `bytes`, lowercase hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    hex::encode(sha2::Sha256::digest(bytes))
}

/// A lock file younger than this is never swept: its owner may be between creating and
/// locking it.
const LOCK_GRACE: Duration = Duration::from_secs(60);

/// A loose file directly in `tmp/` (the layout before per-process directories) is removed only
/// when it has not been written for this long, so an older server still running beside this
/// one keeps its uploads.
const LOOSE_FILE_AGE: Duration = Duration::from_secs(3600);

/// One process's upload directory `tmp/p-<id>/`, owned through an exclusive lock on
/// `tmp/p-<id>.lock` held for the process's life. The OS drops the lock when the process dies
/// however it dies, so "the lock can be taken" means "no live process owns this directory".
#[derive(Debug)]
struct TmpDir {
    path: PathBuf,
    lock_path: PathBuf,
    _lock: std::fs::File,
}

impl TmpDir {
    /// Sweeps the directories of dead owners in `root`, then creates and locks our own.
    fn create(root: &Path) -> Result<Self> {
        sweep_tmp(root);
        let id = format!("p-{}-{}", std::process::id(), random_hex(6));
        let lock_path = root.join(format!("{id}.lock"));
        let lock = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&lock_path)?;
        lock.lock()?;
        let path = root.join(&id);
        std::fs::create_dir(&path)?;
        Ok(Self {
            path,
            lock_path,
            _lock: lock,
        })
    }
}

impl Drop for TmpDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.path);
        let _ = std::fs::remove_file(&self.lock_path);
    }
}

/// Inside a write transaction: `LeaseLost` unless `token` is the current lease of running
/// experiment `id`. Writes a worker makes for its job (metrics, artifacts) check this in the
/// same transaction as the write, so a re-leased job never takes a stale worker's rows.
pub(crate) async fn hold_lease(
    tx: &mut sqlx::SqliteConnection,
    id: &str,
    token: &LeaseToken,
) -> Result<()> {
    let held: Option<i64> = sqlx::query_scalar(
        "SELECT 1 FROM experiments WHERE id = ? AND lease_token = ? AND state = 'running'",
    )
    .bind(id)
    .bind(token)
    .fetch_optional(tx)
    .await?;
    held.map(|_| ()).ok_or(Error::LeaseLost)
}

fn older_than(meta: &std::fs::Metadata, age: Duration) -> bool {
    meta.modified()
        .ok()
        .and_then(|m| m.elapsed().ok())
        .is_some_and(|e| e > age)
}

/// Removes what crashed processes left in `tmp/`: directories whose lock nobody holds (and
/// their lock files), old loose files, and directories with no lock file at all once old.
/// Best effort: a failure leaves the leftover for the next sweep.
fn sweep_tmp(root: &Path) {
    let Ok(rd) = std::fs::read_dir(root) else {
        return;
    };
    for e in rd.flatten() {
        let path = e.path();
        let Ok(meta) = e.metadata() else { continue };
        let name = e.file_name().to_string_lossy().into_owned();
        if let Some(id) = name.strip_suffix(".lock") {
            if !older_than(&meta, LOCK_GRACE) {
                continue;
            }
            let Ok(f) = std::fs::OpenOptions::new().write(true).open(&path) else {
                continue;
            };
            if f.try_lock().is_ok() {
                // Nobody owns it: the directory first, so a crash here leaves a lock file
                // (swept next time) rather than an unowned directory.
                let _ = std::fs::remove_dir_all(root.join(id));
                let _ = std::fs::remove_file(&path);
            }
        } else if meta.is_dir() {
            let owned = root.join(format!("{name}.lock")).exists();
            if !owned && older_than(&meta, LOCK_GRACE) {
                let _ = std::fs::remove_dir_all(&path);
            }
        } else if older_than(&meta, LOOSE_FILE_AGE) {
            let _ = std::fs::remove_file(&path);
        }
    }
}

/// The database and the artifact directory.
#[derive(Debug, Clone)]
pub struct Store {
    /// Readers (several connections; WAL lets them read while one writes).
    pool: SqlitePool,
    /// The one writer connection: writes queue here (async) instead of spinning in SQLite's
    /// busy handler against each other.
    writer: SqlitePool,
    data_dir: PathBuf,
    tmp: Arc<TmpDir>,
    clock: Arc<dyn Clock>,
}

impl Store {
    /// Opens (creating if needed) the store in `data_dir` and applies the migrations.
    pub async fn open(data_dir: &Path, clock: Arc<dyn Clock>) -> Result<Self> {
        std::fs::create_dir_all(data_dir)?;
        for sub in ["artifacts", "datasets", "tmp"] {
            std::fs::create_dir_all(data_dir.join(sub))?;
        }
        // Uploads go to a temp directory of this process only, and only directories whose
        // owner is gone are swept: an admin command (`tenant create --data`) opening the store
        // beside a running server must not delete that server's uploads in flight.
        let tmp = Arc::new(TmpDir::create(&data_dir.join("tmp"))?);
        let db = data_dir.join("coalition.db");
        let opts = SqliteConnectOptions::from_str("sqlite:")
            .map_err(Error::Db)?
            .filename(&db)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(Duration::from_secs(10))
            .foreign_keys(true);
        let writer = SqlitePoolOptions::new()
            .max_connections(1)
            .connect_with(opts.clone())
            .await?;
        sqlx::migrate!("../migrations").run(&writer).await?;
        let pool = SqlitePoolOptions::new()
            .max_connections(8)
            .connect_with(opts)
            .await?;
        Ok(Self {
            pool,
            writer,
            data_dir: data_dir.to_path_buf(),
            tmp,
            clock,
        })
    }

    /// The reader pool.
    pub fn pool(&self) -> &SqlitePool {
        &self.pool
    }

    /// The single-connection writer pool (every INSERT/UPDATE goes here).
    pub fn writer(&self) -> &SqlitePool {
        &self.writer
    }

    /// The data directory.
    pub fn data_dir(&self) -> &Path {
        &self.data_dir
    }

    /// This process's directory for uploads in progress (under `DATA/tmp/`).
    pub fn tmp_dir(&self) -> &Path {
        &self.tmp.path
    }

    /// Removes what dead processes left in `DATA/tmp/` (also done at open; the rescuer repeats
    /// it now and then, for leftovers of a crash younger than the lock grace at start).
    pub fn sweep_tmp(&self) {
        sweep_tmp(&self.data_dir.join("tmp"));
    }

    /// Now, from the store's clock.
    pub fn now_ms(&self) -> i64 {
        self.clock.now_ms()
    }

    /// Closes both pools (checkpointing the WAL).
    pub async fn close(&self) {
        self.pool.close().await;
        self.writer.close().await;
    }
}
