//! The store: the database (SQLite, one file `coalition.db` in the data directory, by default;
//! or PostgreSQL, shared by several servers; see [`backend`]), migrations embedded and applied
//! at open, and the artifact files under the artifact root (the data directory, or a directory
//! every server shares); the database holds their path, size and SHA-256.
//!
//! The store has its own types (no protobuf here); every time comes from an injectable
//! [`Clock`] so the queue can be tested without waiting.

pub mod artifacts;
pub mod backend;
pub mod experiments;
pub mod ids;
pub mod metrics;
pub mod tenants;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicI64, Ordering};
use std::time::Duration;

use sqlx::AnyPool;

use crate::error::{Error, Result};

pub use artifacts::{ArtifactKind, Checkpoint, Dataset};
pub use backend::Backend;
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
    tx: &mut sqlx::AnyConnection,
    backend: Backend,
    id: &str,
    token: &LeaseToken,
) -> Result<()> {
    let held: Option<i64> = sqlx::query_scalar(sqlx::AssertSqlSafe(format!(
        "SELECT 1 FROM experiments WHERE id = $1 AND lease_token = $2 AND state = 'running'{}",
        backend.for_share()
    )))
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

/// Where a store keeps what: its local data directory, the database, the artifact root.
#[derive(Debug, Clone, Default)]
pub struct StoreLocation {
    /// This process's data directory (`--data`): the SQLite file when no `database` is given,
    /// and the artifacts when no `artifacts` is given.
    pub data_dir: PathBuf,
    /// A database URL (`--database postgres://…`); `None`: SQLite in `data_dir`.
    pub database: Option<String>,
    /// The artifact root every server of one database shares (`--artifacts`); `None`:
    /// `data_dir`.
    pub artifacts: Option<PathBuf>,
}

impl StoreLocation {
    /// The embedded default: SQLite and artifacts in `data_dir`.
    pub fn local(data_dir: &Path) -> Self {
        Self {
            data_dir: data_dir.to_path_buf(),
            ..Self::default()
        }
    }
}

impl std::fmt::Display for StoreLocation {
    /// The database without its password, and the artifact root.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let root = self.artifacts.as_ref().unwrap_or(&self.data_dir);
        match &self.database {
            None => write!(f, "{}", self.data_dir.join("coalition.db").display())?,
            Some(url) => match url::Url::parse(url) {
                Ok(mut u) => {
                    if u.password().is_some() {
                        let _ = u.set_password(Some("***"));
                    }
                    write!(f, "{u}")?
                }
                Err(_) => f.write_str("the --database URL")?,
            },
        }
        write!(f, " (artifacts in {})", root.display())
    }
}

/// The database and the artifact directory.
#[derive(Debug, Clone)]
pub struct Store {
    /// Readers (on SQLite several connections; WAL lets them read while one writes).
    pool: AnyPool,
    /// Writes go here: on SQLite the one writer connection, on PostgreSQL the same pool as
    /// the readers.
    writer: AnyPool,
    /// On PostgreSQL, the native pool beside the Any pools (see `backend::Pools::postgres`).
    postgres: Option<sqlx::PgPool>,
    backend: Backend,
    /// The PostgreSQL URL (the change listener opens its own connection); `None` on SQLite.
    database_url: Option<Arc<str>>,
    /// The artifact root: `artifacts/`, `datasets/` and `tmp/` live here, and every stored
    /// artifact path is relative to it.
    root: PathBuf,
    tmp: Arc<TmpDir>,
    clock: Arc<dyn Clock>,
}

impl Store {
    /// Opens (creating if needed) the embedded store in `data_dir` and applies the migrations.
    pub async fn open(data_dir: &Path, clock: Arc<dyn Clock>) -> Result<Self> {
        Self::open_at(&StoreLocation::local(data_dir), clock).await
    }

    /// Opens the store `at` names: its database (migrations applied) and its artifact root.
    pub async fn open_at(at: &StoreLocation, clock: Arc<dyn Clock>) -> Result<Self> {
        std::fs::create_dir_all(&at.data_dir)?;
        let root = at.artifacts.clone().unwrap_or_else(|| at.data_dir.clone());
        for sub in ["artifacts", "datasets", "tmp"] {
            std::fs::create_dir_all(root.join(sub))?;
        }
        // Uploads go to a temp directory of this process only, and only directories whose
        // owner is gone are swept: an admin command (`tenant create --data`) opening the store
        // beside a running server, or another server sharing the artifact root, must not
        // delete this server's uploads in flight.
        let tmp = Arc::new(TmpDir::create(&root.join("tmp"))?);
        let (backend, pools) = match &at.database {
            None => (
                Backend::Sqlite,
                Backend::open_sqlite_file(&at.data_dir.join("coalition.db")).await?,
            ),
            Some(url) => match Backend::of_url(url)? {
                Backend::Sqlite => (Backend::Sqlite, Backend::open_sqlite(url).await?),
                Backend::Postgres => (Backend::Postgres, Backend::open_postgres(url).await?),
            },
        };
        let database_url = at
            .database
            .as_deref()
            .filter(|_| backend == Backend::Postgres)
            .map(Arc::from);
        Ok(Self {
            pool: pools.readers,
            writer: pools.writer,
            postgres: pools.postgres,
            backend,
            database_url,
            root,
            tmp,
            clock,
        })
    }

    /// The reader pool.
    pub fn pool(&self) -> &AnyPool {
        &self.pool
    }

    /// The pool every INSERT/UPDATE goes to (on SQLite its single connection).
    pub fn writer(&self) -> &AnyPool {
        &self.writer
    }

    /// The database this store runs on.
    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// The PostgreSQL URL this store runs on; `None` on SQLite.
    pub fn database_url(&self) -> Option<&str> {
        self.database_url.as_deref()
    }

    /// A write transaction (see [`Backend::begin_write`]).
    pub async fn begin_write(&self) -> Result<sqlx::Transaction<'static, sqlx::Any>> {
        Ok(self.writer.begin_with(self.backend.begin_write()).await?)
    }

    /// A read transaction on one snapshot (see [`Backend::begin_read`]).
    pub async fn begin_read(&self) -> Result<sqlx::Transaction<'static, sqlx::Any>> {
        Ok(self.pool.begin_with(self.backend.begin_read()).await?)
    }

    /// The artifact root (stored artifact paths are relative to it).
    pub fn artifact_root(&self) -> &Path {
        &self.root
    }
    /// This process's directory for uploads in progress (under `DATA/tmp/`).
    pub fn tmp_dir(&self) -> &Path {
        &self.tmp.path
    }

    /// Removes what dead processes left in `DATA/tmp/` (also done at open; the rescuer repeats
    /// it now and then, for leftovers of a crash younger than the lock grace at start).
    pub fn sweep_tmp(&self) {
        sweep_tmp(&self.root.join("tmp"));
    }

    /// Now, from the store's clock.
    pub fn now_ms(&self) -> i64 {
        self.clock.now_ms()
    }

    /// Closes the pools (on SQLite checkpointing the WAL).
    pub async fn close(&self) {
        self.pool.close().await;
        self.writer.close().await;
        if let Some(pg) = &self.postgres {
            pg.close().await;
        }
    }
}
