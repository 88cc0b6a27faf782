//! The state every request handler shares: the store, the queue, the change signals of watched
//! experiments, telemetry, the worker credential and the limits.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard};

use tokio::sync::watch;

use crate::error::{Error, Result};
use crate::store::TenantId;

use crate::changes::ChangeFeed;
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
    /// WatchExperiment streams one tenant may hold open at once. Default 128.
    pub max_watch_streams: usize,
    /// Bytes of datasets one tenant may store in all. Default 8 GiB.
    pub max_tenant_dataset_bytes: u64,
    /// Dataset uploads one tenant may have in flight at once. Default 2.
    pub max_uploads_per_tenant: usize,
    /// Checkpoints kept per experiment, the newest (policy and plots are all kept). Default 3.
    pub keep_checkpoints: usize,
    /// Bytes of artifacts (checkpoints, policies, plots) one tenant's experiments may store
    /// before CreateExperiment refuses new ones. Default 64 GiB.
    pub max_tenant_artifact_bytes: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_dataset_bytes: 512 << 20,
            max_checkpoint_bytes: 1 << 30,
            job: JobLimits::default(),
            max_watch_streams: 128,
            max_tenant_dataset_bytes: 8 << 30,
            max_uploads_per_tenant: 2,
            keep_checkpoints: 3,
            max_tenant_artifact_bytes: 64 << 30,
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
    /// The change signal of every watched experiment, and the streams per tenant.
    pub watchers: Watchers,
    /// Request metrics and worker roll-call.
    pub telemetry: Telemetry,
    /// SHA-256 of the worker token (the token itself is not kept).
    pub worker_token_hash: String,
    /// Upload limits.
    pub limits: Limits,
    /// Dataset uploads in flight, per tenant.
    pub uploads: TenantSlots,
    /// Changes to and from the other servers of the database.
    pub feed: ChangeFeed,
}

impl AppState {
    /// State over `queue` accepting workers that present `worker_token`.
    pub fn new(queue: Queue, worker_token: &str, limits: Limits) -> Arc<Self> {
        Arc::new(Self {
            store: queue.store().clone(),
            queue,
            watchers: Watchers::new(limits.max_watch_streams),
            telemetry: Telemetry::default(),
            worker_token_hash: sha256_hex(worker_token.as_bytes()),
            uploads: TenantSlots::new(
                limits.max_uploads_per_tenant,
                "dataset uploads",
                "wait for one to finish",
            ),
            limits,
            feed: ChangeFeed::default(),
        })
    }

    /// Wakes the watchers of experiment `id` (and no others), on every server of the database.
    pub fn changed(&self, id: &str) {
        self.watchers.notify(id);
        self.feed.publish(self, id);
    }
}

/// A per-tenant count of something held open (watch streams, uploads in flight), at most
/// `max` per tenant: one tenant cannot take a shared resource from the others.
#[derive(Debug)]
pub struct TenantSlots {
    held: Arc<Mutex<HashMap<TenantId, usize>>>,
    max: usize,
    /// What is counted, and what to do when refused: for the error message.
    what: &'static str,
    advice: &'static str,
}

/// One held slot, given back when it is dropped (however what it stands for ended).
#[derive(Debug)]
pub struct TenantSlot {
    held: Arc<Mutex<HashMap<TenantId, usize>>>,
    tenant_id: TenantId,
}

impl TenantSlots {
    /// `max` slots per tenant of `what`; a refusal says `advice`.
    pub fn new(max: usize, what: &'static str, advice: &'static str) -> Self {
        Self {
            held: Arc::default(),
            max,
            what,
            advice,
        }
    }

    /// A slot of `tenant_id`; RESOURCE_EXHAUSTED when it holds `max` already.
    pub fn take(&self, tenant_id: &TenantId) -> Result<TenantSlot> {
        let mut held = lock(&self.held);
        let n = held.entry(tenant_id.clone()).or_insert(0);
        if *n >= self.max {
            return Err(Error::ResourceExhausted(format!(
                "at most {} {} per tenant at once; {}",
                self.max, self.what, self.advice
            )));
        }
        *n += 1;
        Ok(TenantSlot {
            held: self.held.clone(),
            tenant_id: tenant_id.clone(),
        })
    }

    /// Slots `tenant_id` holds.
    pub fn held_by(&self, tenant_id: &TenantId) -> usize {
        lock(&self.held).get(tenant_id).copied().unwrap_or(0)
    }
}

impl Drop for TenantSlot {
    fn drop(&mut self) {
        let mut held = lock(&self.held);
        if let Some(n) = held.get_mut(&self.tenant_id) {
            *n -= 1;
            if *n == 0 {
                held.remove(&self.tenant_id);
            }
        }
    }
}

/// Per-experiment change signals: a stream watching experiment X sleeps until X changes,
/// instead of every change anywhere waking every stream to re-query the store (100 streams on
/// one tenant's experiment cut another tenant's throughput tenfold). Signals exist only while
/// someone watches; the per-tenant count bounds how many streams one tenant can hold.
#[derive(Debug)]
pub struct Watchers(Arc<Signals>);

#[derive(Debug)]
struct Signals {
    signals: Mutex<HashMap<String, watch::Sender<u64>>>,
    streams: TenantSlots,
}

/// One open watch stream: its experiment's change signal and its tenant's slot, both given
/// back when it is dropped.
#[derive(Debug)]
pub struct WatchTicket {
    watchers: Arc<Signals>,
    _slot: TenantSlot,
    experiment_id: String,
    /// Changes when the experiment does.
    pub changes: Option<watch::Receiver<u64>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic while holding these locks leaves plain counters behind; keep serving.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Watchers {
    /// Signals allowing `max_per_tenant` streams per tenant.
    pub fn new(max_per_tenant: usize) -> Self {
        Self(Arc::new(Signals {
            signals: Mutex::new(HashMap::new()),
            streams: TenantSlots::new(max_per_tenant, "WatchExperiment streams", "close one first"),
        }))
    }

    /// Opens a stream of `tenant_id` on `experiment_id`; RESOURCE_EXHAUSTED when the tenant
    /// already holds its maximum.
    pub fn open(&self, tenant_id: &TenantId, experiment_id: &str) -> Result<WatchTicket> {
        let slot = self.0.streams.take(tenant_id)?;
        let rx = lock(&self.0.signals)
            .entry(experiment_id.to_string())
            .or_insert_with(|| watch::channel(0).0)
            .subscribe();
        Ok(WatchTicket {
            watchers: self.0.clone(),
            _slot: slot,
            experiment_id: experiment_id.to_string(),
            changes: Some(rx),
        })
    }

    /// Wakes the streams watching `experiment_id`; nothing when nobody watches it.
    pub fn notify(&self, experiment_id: &str) {
        if let Some(tx) = lock(&self.0.signals).get(experiment_id) {
            tx.send_modify(|v| *v = v.wrapping_add(1));
        }
    }

    /// Wakes every open stream (after changes may have been missed).
    pub fn notify_all(&self) {
        for tx in lock(&self.0.signals).values() {
            tx.send_modify(|v| *v = v.wrapping_add(1));
        }
    }

    /// Experiments with at least one open stream.
    pub fn watched(&self) -> usize {
        lock(&self.0.signals).len()
    }

    /// Streams `tenant_id` holds open.
    pub fn streams_of(&self, tenant_id: &TenantId) -> usize {
        self.0.streams.held_by(tenant_id)
    }
}

impl Drop for WatchTicket {
    fn drop(&mut self) {
        drop(self.changes.take());
        let mut signals = lock(&self.watchers.signals);
        if signals
            .get(&self.experiment_id)
            .is_some_and(|tx| tx.receiver_count() == 0)
        {
            signals.remove(&self.experiment_id);
        }
        // The tenant's slot goes back as `_slot` drops.
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_change_wakes_only_the_streams_of_that_experiment() {
        let w = Watchers::new(10);
        let mut a1 = w.open(&"t1".into(), "exp_a").unwrap();
        let mut a2 = w.open(&"t2".into(), "exp_a").unwrap();
        let mut b = w.open(&"t1".into(), "exp_b").unwrap();
        let rx = |t: &mut WatchTicket| t.changes.as_mut().unwrap().has_changed().unwrap();
        w.notify("exp_b");
        assert!(!rx(&mut a1) && !rx(&mut a2), "exp_a's streams stay asleep");
        assert!(rx(&mut b));
        w.notify("exp_a");
        assert!(rx(&mut a1) && rx(&mut a2));
        // Nobody watches exp_c: nothing is created for it.
        w.notify("exp_c");
        assert_eq!(w.watched(), 2);
        drop(a1);
        assert_eq!(w.watched(), 2, "exp_a still has a stream");
        drop(a2);
        drop(b);
        assert_eq!(w.watched(), 0, "signals go with their last stream");
        assert_eq!(w.streams_of(&"t1".into()), 0);
    }

    #[test]
    fn a_tenant_has_at_most_its_limit_of_uploads_in_flight() {
        let slots = TenantSlots::new(2, "dataset uploads", "wait");
        let (a, b) = (TenantId::from("t1"), TenantId::from("t2"));
        let first = slots.take(&a).unwrap();
        let _second = slots.take(&a).unwrap();
        match slots.take(&a) {
            Err(Error::ResourceExhausted(m)) => {
                assert!(m.contains("at most 2 dataset uploads per tenant"), "{m}")
            }
            other => panic!("expected RESOURCE_EXHAUSTED, got {other:?}"),
        }
        let _other = slots.take(&b).expect("another tenant is not affected");
        drop(first);
        let _third = slots.take(&a).expect("an ended upload gives its slot back");
        assert_eq!(slots.held_by(&a), 2);
    }

    #[test]
    fn a_tenant_holds_at_most_its_limit_of_streams() {
        let w = Watchers::new(2);
        let s1 = w.open(&"t1".into(), "exp_a").unwrap();
        let _s2 = w.open(&"t1".into(), "exp_b").unwrap();
        assert!(matches!(
            w.open(&"t1".into(), "exp_a"),
            Err(Error::ResourceExhausted(_))
        ));
        // Another tenant is not affected.
        let _o = w.open(&"t2".into(), "exp_a").unwrap();
        drop(s1);
        w.open(&"t1".into(), "exp_a")
            .expect("a closed stream gives its slot back");
    }
}
