//! The state every request handler shares: the store, the queue, a change signal for watchers,
//! telemetry, the worker credential and the upload limits.

use std::sync::Arc;

use tokio::sync::watch;

use crate::queue::Queue;
use crate::resources::JobLimits;
use crate::store::{Store, sha256_hex};
use crate::telemetry::Telemetry;

/// Size limits of uploads and of what one job may ask of a worker.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Largest dataset upload, bytes. Default 512 MiB.
    pub max_dataset_bytes: u64,
    /// Largest checkpoint or policy upload, bytes. Default 1 GiB.
    pub max_checkpoint_bytes: u64,
    /// What one experiment may ask of a worker (checked at CreateExperiment).
    pub job: JobLimits,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_dataset_bytes: 512 << 20,
            max_checkpoint_bytes: 1 << 30,
            job: JobLimits::default(),
        }
    }
}

/// Shared by the gRPC services and the REST router.
#[derive(Debug)]
pub struct AppState {
    /// The store.
    pub store: Store,
    /// The queue over it.
    pub queue: Queue,
    /// Bumped after every change a watcher may care about.
    pub changes: watch::Sender<u64>,
    /// Request metrics and worker roll-call.
    pub telemetry: Telemetry,
    /// SHA-256 of the worker token (the token itself is not kept).
    pub worker_token_hash: String,
    /// Upload limits.
    pub limits: Limits,
}

impl AppState {
    /// State over `queue` accepting workers that present `worker_token`.
    pub fn new(queue: Queue, worker_token: &str, limits: Limits) -> Arc<Self> {
        Arc::new(Self {
            store: queue.store().clone(),
            queue,
            changes: watch::channel(0).0,
            telemetry: Telemetry::default(),
            worker_token_hash: sha256_hex(worker_token.as_bytes()),
            limits,
        })
    }

    /// Wakes the watchers.
    pub fn changed(&self) {
        self.changes.send_modify(|v| *v = v.wrapping_add(1));
    }
}
