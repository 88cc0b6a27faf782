//! Store and queue behaviour without processes, on both backends: a real SQLite file in a temp
//! dir per test, and a fresh database per test on the PostgreSQL server that
//! `COALITION_TEST_POSTGRES` names (CI starts one, see `.ci/postgres`); a manual clock, so
//! leases expire and backoffs pass without waiting.

/// `store_test! { async fn name(t) { … } }`: the body runs as two tests, `name::sqlite` and
/// `name::postgres`, each on a fresh [`TestStore`] `t` of that backend. Without
/// `COALITION_TEST_POSTGRES` the PostgreSQL one is skipped, except under CI, where it fails.
macro_rules! store_test {
    (async fn $name:ident($t:ident) $body:block) => {
        mod $name {
            #[allow(unused_imports)]
            use super::*;

            async fn body($t: crate::TestStore) $body

            #[tokio::test]
            async fn sqlite() {
                body(crate::spawn_store().await).await
            }

            #[tokio::test]
            async fn postgres() {
                if let Some(t) = crate::spawn_postgres_store().await {
                    body(t).await
                }
            }
        }
    };
}

mod metrics;
mod queue;
mod sqlite_build;
mod tmp;

use std::sync::Arc;

use coalition_server::error::Error;
use coalition_server::queue::{Queue, QueueConfig};
use coalition_server::store::tenants::Quotas;
use coalition_server::store::{ManualClock, NewExperiment, Store, StoreLocation, TenantId};
use sqlx::{Connection, Executor};

/// A store on a fresh temp dir with a manual clock.
pub struct TestStore {
    pub queue: Queue,
    pub clock: Arc<ManualClock>,
    pub _dir: tempfile::TempDir,
}

impl TestStore {
    pub fn store(&self) -> &Store {
        self.queue.store()
    }
}

pub async fn spawn_store() -> TestStore {
    let dir = tempfile::tempdir().unwrap();
    let clock = Arc::new(ManualClock::new(1_000_000));
    let store = Store::open(dir.path(), clock.clone()).await.unwrap();
    test_store(store, clock, dir)
}

/// A store on a new database of the `COALITION_TEST_POSTGRES` server (its URL names a database
/// to connect to for `CREATE DATABASE`); `None` when the variable is unset outside CI.
pub async fn spawn_postgres_store() -> Option<TestStore> {
    let Some(admin) = postgres_admin_url() else {
        eprintln!("skipped: COALITION_TEST_POSTGRES is not set");
        return None;
    };
    let url = fresh_postgres_database(&admin).await;
    let dir = tempfile::tempdir().unwrap();
    let clock = Arc::new(ManualClock::new(1_000_000));
    let at = StoreLocation {
        data_dir: dir.path().to_path_buf(),
        database: Some(url),
        artifacts: None,
    };
    let store = Store::open_at(&at, clock.clone()).await.unwrap();
    Some(test_store(store, clock, dir))
}

/// `COALITION_TEST_POSTGRES`; under CI its absence is a failure, not a skip.
pub fn postgres_admin_url() -> Option<String> {
    let url = std::env::var("COALITION_TEST_POSTGRES").ok();
    assert!(
        url.is_some() || std::env::var_os("CI").is_none(),
        "CI runs the store tests on PostgreSQL too: set COALITION_TEST_POSTGRES (.ci/run does)"
    );
    url
}

/// Creates an empty database on the server of `admin` and returns its URL.
pub async fn fresh_postgres_database(admin: &str) -> String {
    sqlx::any::install_default_drivers();
    let name = format!("t_{}", coalition_server::store::random_hex(8));
    let mut conn = sqlx::AnyConnection::connect(admin).await.unwrap();
    conn.execute(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}")))
        .await
        .unwrap();
    conn.close().await.unwrap();
    let (base, _db) = admin.rsplit_once('/').expect("a URL ending in /DATABASE");
    format!("{base}/{name}")
}

fn test_store(store: Store, clock: Arc<ManualClock>, dir: tempfile::TempDir) -> TestStore {
    let cfg = QueueConfig {
        lease_ttl: std::time::Duration::from_secs(10),
        backoff_base: std::time::Duration::from_secs(2),
        backoff_max: std::time::Duration::from_secs(60),
        max_attempts: 3,
    };
    TestStore {
        queue: Queue::new(store, cfg),
        clock,
        _dir: dir,
    }
}

pub async fn tenant(t: &TestStore, name: &str, max_running: i64, max_queued: i64) -> TenantId {
    t.store()
        .create_tenant(
            name,
            Quotas {
                max_running,
                max_queued,
            },
        )
        .await
        .unwrap()
        .tenant
        .id
}

pub fn new_exp(request_id: &str, priority: i64) -> NewExperiment {
    NewExperiment {
        request_id: request_id.into(),
        name: format!("exp-{request_id}"),
        spec_toml: "name = \"x\"\n".into(),
        dataset_id: None,
        priority,
        tags: vec![],
        budget_env_steps: 100,
        max_attempts: 3,
    }
}

pub async fn submit(t: &TestStore, tenant: &TenantId, request_id: &str, priority: i64) -> String {
    let e = t
        .store()
        .create_experiment(tenant, new_exp(request_id, priority))
        .await
        .unwrap();
    t.clock.advance(1);
    e.id
}

pub fn assert_lease_lost<T: std::fmt::Debug>(r: Result<T, Error>) {
    match r {
        Err(Error::LeaseLost) => {}
        other => panic!("expected LeaseLost, got {other:?}"),
    }
}
