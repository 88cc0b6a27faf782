//! Which database the store runs on (SQLite, the embedded default, or PostgreSQL), how it is
//! opened, and the few places where the two dialects differ. Everything else is one SQL text
//! for both: `$N` placeholders (SQLite reads `$N` as the N-th argument too; only the metric
//! upsert's thousand parameters are anonymous `?` there, see `metrics::upsert_sql`), integers
//! 0/1 for flags, `rowid` (an identity column of that name on PostgreSQL).

use std::path::Path;
use std::time::Duration;

use sqlx::any::{AnyConnectOptions, AnyPoolOptions};
use sqlx::postgres::{PgPool, PgPoolOptions};
use sqlx::sqlite::SqliteConnectOptions;
use sqlx::{AnyPool, ConnectOptions, Executor};

use crate::error::{Error, Result};

/// The store's database. `backend as usize` indexes the statements kept per backend, in
/// [`Backend::ALL`]'s order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// One file, `coalition.db`, in the server's data directory; one server process.
    Sqlite = 0,
    /// A PostgreSQL database any number of servers share.
    Postgres = 1,
}

/// Readers and the writer of one database.
pub(crate) struct Pools {
    pub readers: AnyPool,
    pub writer: AnyPool,
    /// On PostgreSQL, the same database through sqlx's own PostgreSQL driver, for what the Any
    /// driver cannot carry: typed arrays bound in binary (the metric ingest).
    pub postgres: Option<PgPool>,
}

impl Backend {
    /// Every backend, in the order of their discriminants.
    pub const ALL: [Backend; 2] = [Backend::Sqlite, Backend::Postgres];

    /// The backend a `--database` URL names: `postgres://…` / `postgresql://…`, or
    /// `sqlite://…`.
    pub fn of_url(url: &str) -> Result<Self> {
        if url.starts_with("postgres://") || url.starts_with("postgresql://") {
            Ok(Backend::Postgres)
        } else if url.starts_with("sqlite:") {
            Ok(Backend::Sqlite)
        } else {
            Err(Error::invalid(
                "database",
                "must be a postgres:// (or postgresql://) or sqlite:// URL",
            ))
        }
    }

    /// The name shown to operators.
    pub fn as_str(self) -> &'static str {
        match self {
            Backend::Sqlite => "sqlite",
            Backend::Postgres => "postgres",
        }
    }

    /// The statement that opens a write transaction. SQLite's IMMEDIATE takes the database's
    /// write lock at once, so what the transaction reads stays true until it commits; on
    /// PostgreSQL the rows a transaction depends on are locked where it reads them
    /// ([`for_update`](Self::for_update), [`for_share`](Self::for_share)).
    pub fn begin_write(self) -> &'static str {
        match self {
            Backend::Sqlite => "BEGIN IMMEDIATE",
            Backend::Postgres => "BEGIN",
        }
    }

    /// The statement that opens a read transaction whose statements all see one snapshot
    /// (SQLite's deferred transaction holds its WAL snapshot from the first read; PostgreSQL's
    /// default isolation takes a new snapshot per statement).
    pub fn begin_read(self) -> &'static str {
        match self {
            Backend::Sqlite => "BEGIN",
            Backend::Postgres => "BEGIN ISOLATION LEVEL REPEATABLE READ READ ONLY",
        }
    }

    /// Appended to a SELECT whose rows the transaction then changes on their strength (empty on
    /// SQLite, whose write lock covers the whole database).
    pub fn for_update(self) -> &'static str {
        match self {
            Backend::Sqlite => "",
            Backend::Postgres => " FOR UPDATE",
        }
    }

    /// Appended to a SELECT whose rows must not change before the transaction commits (a lease
    /// check before writing under it).
    pub fn for_share(self) -> &'static str {
        match self {
            Backend::Sqlite => "",
            Backend::Postgres => " FOR SHARE",
        }
    }

    /// The two-argument minimum.
    pub fn least(self) -> &'static str {
        match self {
            Backend::Sqlite => "MIN",
            Backend::Postgres => "LEAST",
        }
    }

    /// `position(haystack, needle)`: 1-based position of the needle, 0 when absent.
    pub fn position(self) -> &'static str {
        match self {
            Backend::Sqlite => "instr",
            Backend::Postgres => "strpos",
        }
    }

    /// Opens SQLite's file `db` with WAL, a busy timeout and foreign keys: readers, and one
    /// writer connection (writes queue here, async, instead of spinning in SQLite's busy
    /// handler against each other).
    pub(crate) async fn open_sqlite_file(db: &Path) -> Result<Pools> {
        let url = SqliteConnectOptions::new()
            .filename(db)
            .create_if_missing(true)
            .to_url_lossy();
        Self::open_sqlite(url.as_str()).await
    }

    /// [`open_sqlite_file`](Self::open_sqlite_file) of a `sqlite://` URL.
    pub(crate) async fn open_sqlite(url: &str) -> Result<Pools> {
        sqlx::any::install_default_drivers();
        let opts = parse_url(url)?;
        // The Any driver opens SQLite from its URL alone, which carries no pragmas: every new
        // connection sets them.
        let pool = |max: u32| {
            AnyPoolOptions::new()
                .max_connections(max)
                .after_connect(|conn, _| {
                    Box::pin(async move {
                        conn.execute(
                            "PRAGMA journal_mode = WAL; PRAGMA synchronous = NORMAL;
                             PRAGMA busy_timeout = 10000; PRAGMA foreign_keys = ON;",
                        )
                        .await?;
                        Ok(())
                    })
                })
                .connect_with(opts.clone())
        };
        let writer = pool(1).await?;
        sqlx::migrate!("../migrations/sqlite").run(&writer).await?;
        let readers = pool(8).await?;
        Ok(Pools {
            readers,
            writer,
            postgres: None,
        })
    }

    /// Connects to PostgreSQL at `url` and applies its migrations (sqlx takes an advisory lock
    /// for them, so several servers starting at once apply each migration once). Readers and
    /// writers share one pool: PostgreSQL serialises conflicting writes by row locks.
    pub(crate) async fn open_postgres(url: &str) -> Result<Pools> {
        sqlx::any::install_default_drivers();
        let opts = parse_url(url)?;
        let pool = AnyPoolOptions::new()
            .max_connections(16)
            .acquire_timeout(Duration::from_secs(30))
            // Metric series are read as float8 text (`store::metrics`), exact only with this
            // at 1 or more: PostgreSQL's default, here whatever the server's configuration.
            .after_connect(|conn, _| {
                Box::pin(async move {
                    conn.execute("SET extra_float_digits = 1").await?;
                    Ok(())
                })
            })
            .connect_with(opts)
            .await?;
        sqlx::migrate!("../migrations/postgres").run(&pool).await?;
        let native = PgPoolOptions::new()
            .max_connections(8)
            .acquire_timeout(Duration::from_secs(30))
            // The ingest statement's plan, once per connection: a custom plan for each call's
            // arrays took ≈ 1 ms to make, more than a 40-key call's execution, and comes out
            // the same (index seeks per key, whatever the arrays hold).
            .after_connect(|conn, _| {
                Box::pin(async move {
                    conn.execute("SET plan_cache_mode = force_generic_plan")
                        .await?;
                    Ok(())
                })
            })
            .connect(url)
            .await?;
        Ok(Pools {
            readers: pool.clone(),
            writer: pool,
            postgres: Some(native),
        })
    }
}

fn parse_url(url: &str) -> Result<AnyConnectOptions> {
    url.parse().map_err(|e: sqlx::Error| {
        Error::invalid("database", format!("is not a URL sqlx can open: {e}"))
    })
}
