//! The job queue, modelled on River: experiments *are* the jobs; every state change is one SQL
//! statement fenced by the state and, for a worker, by its lease token
//! (`... WHERE id = ? AND lease_token = ? AND state = 'running'`), and times come from the
//! store's injectable clock.
//!
//! # States and transitions
//!
//! | from      | event                                        | to        | notes |
//! |-----------|----------------------------------------------|-----------|-------|
//! | —         | `CreateExperiment`                           | queued    | refused (RESOURCE_EXHAUSTED) when the tenant has `max_queued` queued |
//! | queued    | `Lease` (claim)                              | running   | `scheduled_at ≤ now`, tenant below `max_running`; `attempt + 1`, new lease token, expiry `now + ttl` |
//! | queued    | `CancelExperiment`                           | cancelled | at once |
//! | running   | `Heartbeat`                                  | running   | lease extended to `now + ttl`; answers `cancel_requested` |
//! | running   | `CancelExperiment`                           | running   | sets `cancel_requested` (and its time); the worker stops at its next heartbeat |
//! | running   | cancel asked one lease period ago (rescuer)  | cancelled | the worker did not stop (e.g. stuck in initialisation): lease revoked, slot freed |
//! | running   | `Finish`, no cancel asked                    | succeeded | the policy must be stored |
//! | running   | `Finish`, cancel asked                       | cancelled | the last checkpoint is kept |
//! | running   | `Fail` retryable, `attempt < max_attempts`    | queued    | `scheduled_at = now + backoff(attempt)` |
//! | running   | `Fail` not retryable, or attempts used up     | failed    | `error` keeps the reason |
//! | running   | lease expired (rescuer), cancel asked        | cancelled | |
//! | running   | lease expired, `attempt < max_attempts`       | queued    | with backoff; the next lease resumes from the latest checkpoint |
//! | running   | lease expired, attempts used up              | failed    | `error` says the lease expired on the last attempt |
//! | succeeded, failed, cancelled | `DeleteExperiment`    | (gone)    | the row, its metric points and artifacts deleted (`Store::delete_experiment`) |
//! | succeeded, failed, cancelled | anything else         | —         | FAILED_PRECONDITION (no transition leaves a terminal state) |
//!
//! **Fair share**: the claim picks, among tenants below their running quota that have a ready
//! job, the tenant with the fewest running jobs, then the job with the highest priority, then
//! the oldest. **Backoff**: `min(backoff_base · 2^(attempt−1), backoff_max)`.

use std::time::Duration;

use crate::error::{Error, Result};
use crate::store::experiments::COLUMNS;
use crate::store::{Backend, Experiment, ExperimentState, Store, random_hex};
use crate::store::{LeaseToken, TenantId};

/// Queue timing.
#[derive(Debug, Clone, Copy)]
pub struct QueueConfig {
    /// A lease lasts this long after the claim and after each heartbeat. Default 30 s.
    pub lease_ttl: Duration,
    /// First retry delay. Default 2 s.
    pub backoff_base: Duration,
    /// Longest retry delay. Default 5 min.
    pub backoff_max: Duration,
    /// Attempts per experiment. Default 3.
    pub max_attempts: u32,
}

impl Default for QueueConfig {
    fn default() -> Self {
        Self {
            lease_ttl: Duration::from_secs(30),
            backoff_base: Duration::from_secs(2),
            backoff_max: Duration::from_secs(300),
            max_attempts: 3,
        }
    }
}

/// The claim's change of the chosen job (binds: token, now, ttl, worker).
const CLAIM_SET: &str = "UPDATE experiments
    SET state = 'running', attempt = attempt + 1, lease_token = $1,
        lease_expires_at = $2 + $3, worker_id = $4, started_at = COALESCE(started_at, $2),
        updated_at = $2";

/// The job to claim on SQLite: each tenant's best ready job, then the tenant with the fewest
/// running (SQLite runs one writer at a time, so what this reads holds until the UPDATE).
const CLAIM_PICK_SQLITE: &str = "SELECT c.jid FROM (
        SELECT t.max_running AS maxrun, t.running AS nrun,
            (SELECT e.id FROM experiments e
               WHERE e.tenant_id = t.id AND e.state = 'queued' AND e.scheduled_at <= $2
               ORDER BY e.priority DESC, e.created_at, e.id LIMIT 1) AS jid
        FROM tenants t) c
    JOIN experiments j ON j.id = c.jid
    WHERE c.nrun < c.maxrun
    ORDER BY c.nrun, j.priority DESC, j.created_at, j.id
    LIMIT 1";

/// The same choice on PostgreSQL, where claims run side by side: the chosen tenant's row is
/// locked (`FOR UPDATE OF t`), so its running count cannot pass its cap between the choice
/// and the UPDATE. The first try skips a tenant another claim holds (`SKIP LOCKED`), so
/// claimers do not queue behind each other; see [`Queue::claim`] for when it waits instead.
const CLAIM_PICK_POSTGRES: &str = "SELECT j.id FROM tenants t
    CROSS JOIN LATERAL (
        SELECT e.id, e.priority, e.created_at FROM experiments e
        WHERE e.tenant_id = t.id AND e.state = 'queued' AND e.scheduled_at <= $2
        ORDER BY e.priority DESC, e.created_at, e.id LIMIT 1) j
    WHERE t.running < t.max_running
    ORDER BY t.running, j.priority DESC, j.created_at, j.id
    LIMIT 1
    FOR UPDATE OF t";

/// Whether any tenant under its cap has a ready job (binds: now), read without locks.
const CLAIMABLE_POSTGRES: &str = "SELECT EXISTS (SELECT 1 FROM tenants t
    JOIN experiments e ON e.tenant_id = t.id
    WHERE t.running < t.max_running AND e.state = 'queued' AND e.scheduled_at <= $1)";

/// How many times a PostgreSQL claim that lost its job to a concurrent one tries again.
const CLAIM_ROUNDS_POSTGRES: usize = 8;

/// A claimed job.
#[derive(Debug, Clone)]
pub struct Lease {
    /// The experiment, now running.
    pub experiment: Experiment,
    /// The token every later call must carry.
    pub token: LeaseToken,
}

/// What the rescuer did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Rescued {
    /// Re-queued for another attempt.
    pub requeued: u64,
    /// Failed: attempts used up.
    pub failed: u64,
    /// Cancelled: a cancel was pending (lease expired, or the cancel not honoured in time).
    pub cancelled: u64,
    /// Every experiment it changed (their watchers are woken).
    pub ids: Vec<String>,
}

/// The queue operations over a [`Store`].
#[derive(Debug, Clone)]
pub struct Queue {
    store: Store,
    cfg: QueueConfig,
}

impl Queue {
    /// A queue on `store`.
    pub fn new(store: Store, cfg: QueueConfig) -> Self {
        Self { store, cfg }
    }

    /// The store.
    pub fn store(&self) -> &Store {
        &self.store
    }

    /// The timing.
    pub fn config(&self) -> &QueueConfig {
        &self.cfg
    }

    fn ttl_ms(&self) -> i64 {
        self.cfg.lease_ttl.as_millis() as i64
    }

    /// Claims the next job for `worker_id`, each try one atomic statement, or `None` when no
    /// tenant under its cap has a ready job.
    ///
    /// On PostgreSQL a try comes back empty in two ways while jobs are queued: its skipping
    /// pick found every tenant with work held by other claims, or it lost a race — its
    /// statement's snapshot chose a job that a claim committing meanwhile took (the usual
    /// case when claimers contend for the same tenant). So an empty try is tried once more
    /// skipping (a fresh snapshot settles a lost race without queueing behind anyone); after
    /// that each empty try is checked against the queue, and while something is claimable the
    /// claim is tried again waiting for the locks. Every lost round means another claim
    /// succeeded, so a few rounds suffice. (`bench service` on PostgreSQL: 3,484–3,560
    /// claims/s against 3,419–3,593 with the skipping try alone, which came back empty then.)
    pub async fn claim(&self, worker_id: &str) -> Result<Option<Lease>> {
        let now = self.store.now_ms();
        match self.store.backend() {
            Backend::Sqlite => {
                let sql = format!(
                    "{CLAIM_SET} WHERE state = 'queued' AND id = ({CLAIM_PICK_SQLITE}) RETURNING {COLUMNS}"
                );
                self.claim_with(&sql, now, worker_id).await
            }
            Backend::Postgres => {
                let pick = |lock: &str| {
                    format!(
                        "WITH pick AS ({CLAIM_PICK_POSTGRES}{lock}) {CLAIM_SET} WHERE state = 'queued' AND id = (SELECT id FROM pick) RETURNING {COLUMNS}"
                    )
                };
                let (skipping, waiting) = (pick(" SKIP LOCKED"), pick(""));
                for round in 0..CLAIM_ROUNDS_POSTGRES {
                    let sql = if round < 2 { &skipping } else { &waiting };
                    if let Some(lease) = self.claim_with(sql, now, worker_id).await? {
                        return Ok(Some(lease));
                    }
                    if round == 0 {
                        // Most likely a lost race: try again before asking the queue.
                        continue;
                    }
                    let claimable: bool = sqlx::query_scalar(CLAIMABLE_POSTGRES)
                        .bind(now)
                        .fetch_one(self.store.writer())
                        .await?;
                    if !claimable {
                        return Ok(None);
                    }
                }
                Ok(None)
            }
        }
    }

    /// Runs one claim statement (binds: token, now, ttl, worker).
    async fn claim_with(&self, sql: &str, now: i64, worker_id: &str) -> Result<Option<Lease>> {
        let token = LeaseToken::from(format!("lease_{}", random_hex(16)));
        let row = sqlx::query_as::<_, Experiment>(sqlx::AssertSqlSafe(sql))
            .bind(&token)
            .bind(now)
            .bind(self.ttl_ms())
            .bind(worker_id)
            .fetch_optional(self.store.writer())
            .await?;
        Ok(row.map(|experiment| Lease { experiment, token }))
    }

    /// Extends a lease and records progress; returns whether a cancel was asked.
    pub async fn heartbeat(&self, id: &str, token: &LeaseToken, env_steps: u64) -> Result<bool> {
        let now = self.store.now_ms();
        let cancel: Option<i64> = sqlx::query_scalar(
            "UPDATE experiments SET lease_expires_at = $1 + $2, env_steps = $3, updated_at = $1
             WHERE id = $4 AND lease_token = $5 AND state = 'running'
             RETURNING cancel_requested",
        )
        .bind(now)
        .bind(self.ttl_ms())
        .bind(env_steps.min(i64::MAX as u64) as i64)
        .bind(id)
        .bind(token)
        .fetch_optional(self.store.writer())
        .await?;
        Ok(cancel.ok_or(Error::LeaseLost)? != 0)
    }

    /// Checks that `token` is the current lease of running experiment `id`.
    pub async fn check_lease(&self, id: &str, token: &LeaseToken) -> Result<Experiment> {
        let e = self
            .store
            .experiment_any(id)
            .await
            .map_err(|_| Error::LeaseLost)?;
        if e.state() == ExperimentState::Running && e.lease_token.as_deref() == Some(token.as_str())
        {
            Ok(e)
        } else {
            Err(Error::LeaseLost)
        }
    }

    /// Ends a job: succeeded (the policy must be stored), or cancelled if a cancel was asked.
    pub async fn finish(
        &self,
        id: &str,
        token: &LeaseToken,
        env_steps: u64,
    ) -> Result<ExperimentState> {
        let now = self.store.now_ms();
        let state: Option<String> = sqlx::query_scalar(
            "UPDATE experiments
             SET state = CASE WHEN cancel_requested <> 0 THEN 'cancelled' ELSE 'succeeded' END,
                 lease_token = NULL, lease_expires_at = NULL, env_steps = $1,
                 finished_at = $2, updated_at = $2, error = NULL
             WHERE id = $3 AND lease_token = $4 AND state = 'running'
               AND (cancel_requested <> 0 OR EXISTS
                    (SELECT 1 FROM checkpoints WHERE experiment_id = $3 AND kind = 'policy'))
             RETURNING state",
        )
        .bind(env_steps.min(i64::MAX as u64) as i64)
        .bind(now)
        .bind(id)
        .bind(token)
        .fetch_optional(self.store.writer())
        .await?;
        match state {
            Some(s) => s.parse(),
            None => {
                self.check_lease(id, token).await?;
                Err(Error::FailedPrecondition(
                    "cannot finish: no policy has been uploaded".into(),
                ))
            }
        }
    }

    /// Ends an attempt with `error`: re-queued with backoff if `retryable` and attempts
    /// remain, else failed.
    pub async fn fail(
        &self,
        id: &str,
        token: &LeaseToken,
        error: &str,
        retryable: bool,
    ) -> Result<ExperimentState> {
        let now = self.store.now_ms();
        let error: String = error.chars().take(2000).collect();
        let state: Option<String> = sqlx::query_scalar(sqlx::AssertSqlSafe(format!(
            "UPDATE experiments
             SET state = CASE
                   WHEN cancel_requested <> 0 THEN 'cancelled'
                   WHEN $1 AND attempt < max_attempts THEN 'queued'
                   ELSE 'failed' END,
                 scheduled_at = $2 + {least}($3 << CAST({least}(attempt - 1, 20) AS INTEGER), $4),
                 finished_at = CASE WHEN $1 AND attempt < max_attempts AND cancel_requested = 0
                                    THEN NULL ELSE $2 END,
                 lease_token = NULL, lease_expires_at = NULL, error = $5, updated_at = $2
             WHERE id = $6 AND lease_token = $7 AND state = 'running'
             RETURNING state",
            least = self.store.backend().least()
        )))
        .bind(retryable)
        .bind(now)
        .bind(self.cfg.backoff_base.as_millis() as i64)
        .bind(self.cfg.backoff_max.as_millis() as i64)
        .bind(&error)
        .bind(id)
        .bind(token)
        .fetch_optional(self.store.writer())
        .await?;
        state.ok_or(Error::LeaseLost)?.parse()
    }

    /// Cancels one of the tenant's experiments: queued ⇒ cancelled now; running ⇒ cancel
    /// requested (the worker learns it at its next heartbeat); ended ⇒ FAILED_PRECONDITION.
    pub async fn cancel(&self, tenant_id: &TenantId, id: &str) -> Result<Experiment> {
        let now = self.store.now_ms();
        // One of the two updates applies, whichever state the experiment is in.
        let update = async |sql: &'static str| -> Result<u64> {
            Ok(sqlx::query(sql)
                .bind(now)
                .bind(id)
                .bind(tenant_id)
                .execute(self.store.writer())
                .await?
                .rows_affected())
        };
        let done = update(
            "UPDATE experiments SET state = 'cancelled', finished_at = $1, updated_at = $1
             WHERE id = $2 AND tenant_id = $3 AND state = 'queued'",
        )
        .await?;
        if done == 0 {
            let asked = update(
                "UPDATE experiments SET cancel_requested = 1, updated_at = $1,
                     cancel_requested_at = COALESCE(cancel_requested_at, $1)
                 WHERE id = $2 AND tenant_id = $3 AND state = 'running'",
            )
            .await?;
            if asked == 0 {
                let e = self.store.experiment(tenant_id, id).await?;
                return Err(Error::FailedPrecondition(format!(
                    "experiment `{id}` has already ended ({})",
                    e.state()
                )));
            }
        }
        self.store.experiment(tenant_id, id).await
    }

    /// The rescuer: running jobs whose lease expired are cancelled (cancel pending), failed
    /// (attempts used up) or re-queued with backoff, in one transaction.
    pub async fn rescue(&self) -> Result<Rescued> {
        let now = self.store.now_ms();
        let mut tx = self.store.begin_write().await?;
        // A cancel not honoured within one lease period (the worker heartbeats but does not
        // stop): the lease is revoked, so the job and its tenant's running slot are free.
        let mut cancelled: Vec<String> = sqlx::query_scalar(
            "UPDATE experiments SET state = 'cancelled', lease_token = NULL, lease_expires_at = NULL,
                 finished_at = $1, updated_at = $1,
                 error = 'cancel not acknowledged by worker ' || COALESCE(worker_id, '?')
                         || ' within one lease period; lease revoked'
             WHERE state = 'running' AND cancel_requested <> 0 AND cancel_requested_at + $2 < $1
             RETURNING id",
        )
        .bind(now)
        .bind(self.ttl_ms())
        .fetch_all(&mut *tx)
        .await?;
        cancelled.extend(
            sqlx::query_scalar::<_, String>(
                "UPDATE experiments SET state = 'cancelled', lease_token = NULL, lease_expires_at = NULL,
                 finished_at = $1, updated_at = $1, error = 'lease expired while a cancel was pending'
             WHERE state = 'running' AND lease_expires_at < $1 AND cancel_requested <> 0
             RETURNING id",
            )
            .bind(now)
            .fetch_all(&mut *tx)
            .await?,
        );
        let failed: Vec<String> = sqlx::query_scalar(
            "UPDATE experiments SET state = 'failed', lease_token = NULL, lease_expires_at = NULL,
                 finished_at = $1, updated_at = $1,
                 error = 'lease expired on attempt ' || attempt || ' of ' || max_attempts
                         || ' (worker ' || COALESCE(worker_id, '?') || ' stopped heartbeating); no attempts left'
             WHERE state = 'running' AND lease_expires_at < $1 AND attempt >= max_attempts
             RETURNING id",
        )
        .bind(now)
        .fetch_all(&mut *tx)
        .await?;
        let requeued: Vec<String> = sqlx::query_scalar(sqlx::AssertSqlSafe(format!(
            "UPDATE experiments SET state = 'queued', lease_token = NULL, lease_expires_at = NULL,
                 scheduled_at = $1 + {least}($2 << CAST({least}(attempt - 1, 20) AS INTEGER), $3), updated_at = $1,
                 error = 'lease expired on attempt ' || attempt || ' (worker '
                         || COALESCE(worker_id, '?') || ' stopped heartbeating); re-queued'
             WHERE state = 'running' AND lease_expires_at < $1
             RETURNING id",
            least = self.store.backend().least()
        )))
        .bind(now)
        .bind(self.cfg.backoff_base.as_millis() as i64)
        .bind(self.cfg.backoff_max.as_millis() as i64)
        .fetch_all(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(Rescued {
            requeued: requeued.len() as u64,
            failed: failed.len() as u64,
            cancelled: cancelled.len() as u64,
            ids: [requeued, failed, cancelled].concat(),
        })
    }
}
