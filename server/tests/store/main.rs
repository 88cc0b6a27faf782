//! Store and queue behaviour without processes: a real SQLite file in a temp dir per test and a
//! manual clock, so leases expire and backoffs pass without waiting.

mod metrics;
mod queue;
mod tmp;

use std::sync::Arc;

use coalition_server::error::Error;
use coalition_server::queue::{Queue, QueueConfig};
use coalition_server::store::tenants::Quotas;
use coalition_server::store::{ManualClock, NewExperiment, Store, TenantId};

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
