//! The SQLite store: one file `coalition.db` in the data directory, opened through sqlx with
//! WAL, a busy timeout and foreign keys, migrations embedded and applied at open. Artifacts are
//! files under the data directory; the database holds their path, size and SHA-256.
//!
//! The store has its own types (no protobuf here); every time comes from an injectable
//! [`Clock`] so the queue can be tested without waiting.

pub mod artifacts;
pub mod experiments;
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
pub use metrics::{Evaluation, MetricPoint, Series};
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

/// The database and the artifact directory.
#[derive(Debug, Clone)]
pub struct Store {
    /// Readers (several connections; WAL lets them read while one writes).
    pool: SqlitePool,
    /// The one writer connection: writes queue here (async) instead of spinning in SQLite's
    /// busy handler against each other.
    writer: SqlitePool,
    data_dir: PathBuf,
    clock: Arc<dyn Clock>,
}

impl Store {
    /// Opens (creating if needed) the store in `data_dir` and applies the migrations.
    pub async fn open(data_dir: &Path, clock: Arc<dyn Clock>) -> Result<Self> {
        std::fs::create_dir_all(data_dir)?;
        for sub in ["artifacts", "datasets", "tmp"] {
            std::fs::create_dir_all(data_dir.join(sub))?;
        }
        // Leftovers of uploads interrupted by a crash: never referenced by the database.
        if let Ok(rd) = std::fs::read_dir(data_dir.join("tmp")) {
            for e in rd.flatten() {
                let _ = std::fs::remove_file(e.path());
            }
        }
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
