//! Experiments as stored: creation (idempotent per tenant `request_id`, queue quota), lookup
//! scoped to a tenant, and keyset-paged listing. State changes live in [`crate::queue`].

use std::fmt;
use std::str::FromStr;
use std::sync::LazyLock;

use sqlx::{FromRow, Row};

use super::TenantId;
use super::metrics::{Summary, summary_columns};
use super::sha256_hex;
use super::tenants::{Tenant, unknown_key};
use super::{Backend, Store, new_id};
use crate::error::{Error, Result};

/// An experiment's lifecycle state (the transition table is in [`crate::queue`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ExperimentState {
    /// Waiting for a worker.
    Queued,
    /// Leased by a worker.
    Running,
    /// Finished its budget; the policy is stored.
    Succeeded,
    /// Failed, or out of attempts.
    Failed,
    /// Cancelled by its tenant.
    Cancelled,
}

impl ExperimentState {
    /// Every state.
    pub const ALL: [ExperimentState; 5] = [
        ExperimentState::Queued,
        ExperimentState::Running,
        ExperimentState::Succeeded,
        ExperimentState::Failed,
        ExperimentState::Cancelled,
    ];

    /// The name stored in the database.
    pub fn as_str(self) -> &'static str {
        match self {
            ExperimentState::Queued => "queued",
            ExperimentState::Running => "running",
            ExperimentState::Succeeded => "succeeded",
            ExperimentState::Failed => "failed",
            ExperimentState::Cancelled => "cancelled",
        }
    }

    /// True for succeeded, failed and cancelled: no transition leaves them.
    pub fn is_terminal(self) -> bool {
        matches!(
            self,
            ExperimentState::Succeeded | ExperimentState::Failed | ExperimentState::Cancelled
        )
    }
}

impl fmt::Display for ExperimentState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for ExperimentState {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        ExperimentState::ALL
            .into_iter()
            .find(|x| x.as_str() == s)
            .ok_or_else(|| {
                Error::invalid(
                    "state",
                    format!(
                        "must be one of queued, running, succeeded, failed, cancelled (got `{s}`)"
                    ),
                )
            })
    }
}

/// What `create_experiment` needs: an already validated spec in its TOML form.
#[derive(Debug, Clone)]
pub struct NewExperiment {
    /// Idempotency key.
    pub request_id: String,
    /// Display name (the spec's).
    pub name: String,
    /// The effective spec, TOML.
    pub spec_toml: String,
    /// Uploaded dataset the spec names.
    pub dataset_id: Option<String>,
    /// Priority within the tenant.
    pub priority: i64,
    /// Labels.
    pub tags: Vec<String>,
    /// The spec's budget, env steps.
    pub budget_env_steps: u64,
    /// Attempts before failing.
    pub max_attempts: i64,
}

/// An experiment row.
#[derive(Debug, Clone, FromRow)]
pub struct Experiment {
    /// Id.
    pub id: String,
    /// Owning tenant.
    pub tenant_id: TenantId,
    /// Idempotency key.
    pub request_id: String,
    /// Display name.
    pub name: String,
    /// Effective spec, TOML.
    pub spec_toml: String,
    /// Uploaded dataset, if any.
    pub dataset_id: Option<String>,
    /// Priority.
    pub priority: i64,
    /// Labels as a JSON array.
    pub tags_json: String,
    /// State name.
    pub state: String,
    /// Attempts started.
    pub attempt: i64,
    /// Attempts allowed.
    pub max_attempts: i64,
    /// Current lease token (running only).
    pub lease_token: Option<String>,
    /// Lease expiry, ms.
    pub lease_expires_at: Option<i64>,
    /// The worker holding the lease.
    pub worker_id: Option<String>,
    /// A cancel was asked while running.
    #[sqlx(try_from = "Flag")]
    pub cancel_requested: bool,
    /// Progress, env steps.
    pub env_steps: i64,
    /// Budget, env steps.
    pub budget_env_steps: i64,
    /// Why it failed, or why the last attempt ended.
    pub error: Option<String>,
    /// Not claimed before this time, ms.
    pub scheduled_at: i64,
    /// Created, ms.
    pub created_at: i64,
    /// First leased, ms.
    pub started_at: Option<i64>,
    /// Ended, ms.
    pub finished_at: Option<i64>,
    /// Last change, ms.
    pub updated_at: i64,
}

/// A 0/1 flag column: both backends store flags as integers (the Any driver decodes no
/// integer as `bool`).
#[derive(sqlx::Type)]
#[sqlx(transparent)]
pub(crate) struct Flag(i64);

impl From<Flag> for bool {
    fn from(f: Flag) -> bool {
        f.0 != 0
    }
}

/// Every column, in [`Experiment`]'s order.
pub(crate) const COLUMNS: &str = "id, tenant_id, request_id, name, spec_toml, dataset_id, priority, tags_json, state, attempt, max_attempts, lease_token, lease_expires_at, worker_id, cancel_requested, env_steps, budget_env_steps, error, scheduled_at, created_at, started_at, finished_at, updated_at";

/// [`Store::experiment_with_summary`]'s statement, for SQLite then PostgreSQL. Binds: the
/// experiment id, the tenant.
static EXPERIMENT_WITH_SUMMARY_SQL: LazyLock<[String; 2]> = LazyLock::new(|| {
    Backend::ALL.map(|backend| {
        format!(
            "SELECT {COLUMNS}, {} FROM experiments e WHERE id = $1 AND tenant_id = $2",
            summary_columns(backend)
        )
    })
});

/// [`Store::authenticated_experiment`]'s statement, with the summary columns of `summary`'s
/// backend or without them. Binds: the key's hash, the experiment id.
fn authenticated_experiment_sql(summary: Option<Backend>) -> String {
    let experiment: Vec<String> = COLUMNS.split(", ").map(|c| format!("e.{c}")).collect();
    let summary = match summary {
        Some(backend) => format!(", {}", summary_columns(backend)),
        None => String::new(),
    };
    format!(
        "SELECT t.id AS t_id, t.name AS t_name, t.max_running AS t_max_running,
                t.max_queued AS t_max_queued, t.created_at AS t_created_at,
                {}{summary}
         FROM api_keys k JOIN tenants t ON t.id = k.tenant_id
         LEFT JOIN experiments e ON e.id = $2 AND e.tenant_id = t.id
         WHERE k.key_hash = $1 AND k.revoked_at IS NULL",
        experiment.join(", ")
    )
}
/// Per backend: without the summary, then with it.
static AUTHENTICATED_EXPERIMENT_SQL: LazyLock<[[String; 2]; 2]> =
    LazyLock::new(|| Backend::ALL.map(|b| [None, Some(b)].map(authenticated_experiment_sql)));

/// [`Store::list_experiments_named`]'s statement, for SQLite then PostgreSQL (their one
/// difference: the substring function). Keyset paging on (created_at, rowid): stable under
/// inserts, ties in insertion order. Binds: tenant, state or NULL, the position after which
/// the page starts (created_at, rowid), the page size + 1, the name filter or NULL.
static LIST_SQL: LazyLock<[String; 2]> = LazyLock::new(|| {
    Backend::ALL.map(|backend| {
        format!(
            "SELECT {COLUMNS}, {summary} FROM experiments e
             WHERE tenant_id = $1 AND ($2 IS NULL OR state = $2)
               AND (created_at < $3 OR (created_at = $3 AND rowid < $4))
               AND ($6 IS NULL OR {position}(lower(name), lower($6)) > 0)
             ORDER BY created_at DESC, rowid DESC LIMIT $5",
            position = backend.position(),
            summary = summary_columns(backend),
        )
    })
});

impl Experiment {
    /// The parsed state.
    pub fn state(&self) -> ExperimentState {
        self.state.parse().unwrap_or(ExperimentState::Failed)
    }

    /// The labels.
    pub fn tags(&self) -> Vec<String> {
        serde_json::from_str(&self.tags_json).unwrap_or_default()
    }
}

/// A page of experiments.
#[derive(Debug, Clone)]
pub struct Page {
    /// The experiments, newest first.
    pub experiments: Vec<Experiment>,
    /// Their summaries, in the same order.
    pub summaries: Vec<Summary>,
    /// Token of the next page, if there is one.
    pub next_page_token: Option<String>,
}

/// A page token names the last experiment of the page (its id, hex-encoded behind a version
/// tag). Its position is looked up within the caller's own experiments, so a token is bound to
/// its tenant (another tenant's is refused) and reveals nothing an id does not: the earlier
/// `hex(created_at:rowid)` gave away the service-wide row count.
fn encode_token(experiment_id: &str) -> String {
    format!("p1{}", hex::encode(experiment_id))
}

fn bad_token() -> Error {
    Error::invalid("page_token", "is not a token this server issued to you")
}

fn decode_token(t: &str) -> Result<String> {
    let raw = t.strip_prefix("p1").ok_or_else(bad_token)?;
    String::from_utf8(hex::decode(raw).map_err(|_| bad_token())?).map_err(|_| bad_token())
}

impl Store {
    /// Queues a new experiment, or returns the one created earlier with the same
    /// `request_id` (idempotency: a repeat returns the first result, whatever its spec).
    /// `ResourceExhausted` when the tenant already has `max_queued` experiments waiting.
    pub async fn create_experiment(
        &self,
        tenant_id: &TenantId,
        new: NewExperiment,
    ) -> Result<Experiment> {
        if let Some(e) = self
            .experiment_by_request(tenant_id, &new.request_id)
            .await?
        {
            return Ok(e);
        }
        let now = self.now_ms();
        // IMMEDIATE: the quota count and the insert see the same queue.
        let mut tx = self.begin_write().await?;
        // On PostgreSQL the tenant's row lock orders its creates.
        let max_queued: i64 = sqlx::query_scalar(sqlx::AssertSqlSafe(format!(
            "SELECT max_queued FROM tenants WHERE id = $1{}",
            self.backend.for_update()
        )))
        .bind(tenant_id)
        .fetch_one(&mut *tx)
        .await?;
        let queued: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM experiments WHERE tenant_id = $1 AND state = 'queued'",
        )
        .bind(tenant_id)
        .fetch_one(&mut *tx)
        .await?;
        if queued >= max_queued {
            // Rolled back here, not by dropping the transaction: the pool sends a dropped
            // transaction's ROLLBACK in the background after the connection's release, and
            // until then PostgreSQL's claim skipped this tenant's still-locked row (a store
            // test's claim right after a refused create found nothing, once in CI).
            tx.rollback().await?;
            return Err(Error::ResourceExhausted(format!(
                "quota: at most {max_queued} queued experiments per tenant ({queued} queued)"
            )));
        }
        let id = new_id("exp");
        let res = sqlx::query(
            "INSERT INTO experiments (id, tenant_id, request_id, name, spec_toml, dataset_id, priority,
                 tags_json, state, max_attempts, budget_env_steps, scheduled_at, created_at, updated_at)
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8, 'queued', $9, $10, $11, $12, $13)",
        )
        .bind(&id)
        .bind(tenant_id)
        .bind(&new.request_id)
        .bind(&new.name)
        .bind(&new.spec_toml)
        .bind(&new.dataset_id)
        .bind(new.priority)
        .bind(serde_json::to_string(&new.tags).unwrap_or_else(|_| "[]".into()))
        .bind(new.max_attempts)
        .bind(new.budget_env_steps as i64)
        .bind(now)
        .bind(now)
        .bind(now)
        .execute(&mut *tx)
        .await;
        match res {
            Ok(_) => {}
            Err(sqlx::Error::Database(e)) if e.is_unique_violation() => {
                tx.rollback().await?;
                return self
                    .experiment_by_request(tenant_id, &new.request_id)
                    .await?
                    .ok_or_else(|| Error::Internal("idempotent create lost its row".into()));
            }
            Err(e) => return Err(e.into()),
        }
        tx.commit().await?;
        self.experiment(tenant_id, &id).await
    }

    /// Whether the tenant already created an experiment with `request_id` (a repeat of that
    /// create returns it, whatever the quotas say now).
    pub async fn has_request(&self, tenant_id: &TenantId, request_id: &str) -> Result<bool> {
        Ok(self
            .experiment_by_request(tenant_id, request_id)
            .await?
            .is_some())
    }

    /// Bytes of the artifacts (checkpoints, policies, plots) of all the tenant's experiments.
    pub async fn artifact_bytes(&self, tenant_id: &TenantId) -> Result<u64> {
        let n: i64 = sqlx::query_scalar(
            "SELECT CAST(COALESCE(SUM(c.size_bytes), 0) AS BIGINT) FROM checkpoints c
             JOIN experiments e ON e.id = c.experiment_id WHERE e.tenant_id = $1",
        )
        .bind(tenant_id)
        .fetch_one(&self.pool)
        .await?;
        Ok(n.max(0) as u64)
    }

    /// Deletes one of the tenant's ended experiments with everything stored for it (its
    /// metric points and artifact rows cascade; the files go once the delete has committed);
    /// the bytes its artifacts held. `FailedPrecondition` while it is queued or running.
    pub async fn delete_experiment(&self, tenant_id: &TenantId, id: &str) -> Result<u64> {
        let mut tx = self.begin_write().await?;
        let state: Option<String> = sqlx::query_scalar(sqlx::AssertSqlSafe(format!(
            "SELECT state FROM experiments WHERE id = $1 AND tenant_id = $2{}",
            self.backend.for_update()
        )))
        .bind(id)
        .bind(tenant_id)
        .fetch_optional(&mut *tx)
        .await?;
        let state = state.ok_or_else(|| Error::NotFound(format!("experiment `{id}`")))?;
        if state == "queued" || state == "running" {
            return Err(Error::FailedPrecondition(format!(
                "experiment `{id}` is {state}; cancel it and let it end before deleting it"
            )));
        }
        let freed: i64 = sqlx::query_scalar(
            "SELECT CAST(COALESCE(SUM(size_bytes), 0) AS BIGINT) FROM checkpoints WHERE experiment_id = $1",
        )
        .bind(id)
        .fetch_one(&mut *tx)
        .await?;
        sqlx::query("DELETE FROM experiments WHERE id = $1")
            .bind(id)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        // The id came from the row just deleted, so it names this experiment's directory.
        let dir = self.artifact_root().join("artifacts").join(id);
        if let Err(e) = std::fs::remove_dir_all(&dir)
            && e.kind() != std::io::ErrorKind::NotFound
        {
            tracing::warn!(experiment_id = %id, error = %e, "artifact files left behind");
        }
        Ok(freed.max(0) as u64)
    }

    async fn experiment_by_request(
        &self,
        tenant_id: &TenantId,
        request_id: &str,
    ) -> Result<Option<Experiment>> {
        Ok(sqlx::query_as::<_, Experiment>(sqlx::AssertSqlSafe(format!(
            "SELECT {COLUMNS} FROM experiments WHERE tenant_id = $1 AND request_id = $2"
        )))
        .bind(tenant_id)
        .bind(request_id)
        .fetch_optional(&self.pool)
        .await?)
    }

    /// One of the tenant's experiments; `NotFound` also for another tenant's.
    pub async fn experiment(&self, tenant_id: &TenantId, id: &str) -> Result<Experiment> {
        sqlx::query_as::<_, Experiment>(sqlx::AssertSqlSafe(format!(
            "SELECT {COLUMNS} FROM experiments WHERE id = $1 AND tenant_id = $2"
        )))
        .bind(id)
        .bind(tenant_id)
        .fetch_optional(&self.pool)
        .await?
        .ok_or_else(|| Error::NotFound(format!("experiment `{id}`")))
    }

    /// [`experiment`](Self::experiment) with its summary, in one statement (GetExperiment).
    pub async fn experiment_with_summary(
        &self,
        tenant_id: &TenantId,
        id: &str,
    ) -> Result<(Experiment, Summary)> {
        let row = sqlx::query(sqlx::AssertSqlSafe(
            EXPERIMENT_WITH_SUMMARY_SQL[self.backend as usize].as_str(),
        ))
        .bind(id)
        .bind(tenant_id)
        .fetch_optional(&self.pool)
        .await?
        .ok_or_else(|| Error::NotFound(format!("experiment `{id}`")))?;
        Ok((Experiment::from_row(&row)?, Summary::from_row(&row)?))
    }

    /// The tenant of API key `key` and its experiment `id`, with the experiment's summary when
    /// `with_summary` (else the default), in one statement: [`authenticate`](Self::authenticate)
    /// then [`experiment_with_summary`](Self::experiment_with_summary), with their errors
    /// (Unauthenticated before NotFound), for the calls that name one experiment.
    pub async fn authenticated_experiment(
        &self,
        key: &str,
        id: &str,
        with_summary: bool,
    ) -> Result<(Tenant, Experiment, Summary)> {
        let sql = &AUTHENTICATED_EXPERIMENT_SQL[self.backend as usize][usize::from(with_summary)];
        let row = sqlx::query(sqlx::AssertSqlSafe(sql.as_str()))
            .bind(sha256_hex(key.as_bytes()))
            .bind(id)
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(unknown_key)?;
        let tenant = Tenant {
            id: row.try_get("t_id")?,
            name: row.try_get("t_name")?,
            max_running: row.try_get("t_max_running")?,
            max_queued: row.try_get("t_max_queued")?,
            created_at: row.try_get("t_created_at")?,
        };
        if row.try_get::<Option<String>, _>("id")?.is_none() {
            return Err(Error::NotFound(format!("experiment `{id}`")));
        }
        let summary = if with_summary {
            Summary::from_row(&row)?
        } else {
            Summary::default()
        };
        Ok((tenant, Experiment::from_row(&row)?, summary))
    }

    /// An experiment by id alone (the worker side, which is fenced by the lease instead).
    pub async fn experiment_any(&self, id: &str) -> Result<Experiment> {
        sqlx::query_as::<_, Experiment>(sqlx::AssertSqlSafe(format!(
            "SELECT {COLUMNS} FROM experiments WHERE id = $1"
        )))
        .bind(id)
        .fetch_optional(&self.pool)
        .await?
        .ok_or_else(|| Error::NotFound(format!("experiment `{id}`")))
    }

    /// A page of the tenant's experiments, newest first, optionally of one state.
    pub async fn list_experiments(
        &self,
        tenant_id: &TenantId,
        state: Option<ExperimentState>,
        page_size: u32,
        page_token: Option<&str>,
    ) -> Result<Page> {
        self.list_experiments_named(tenant_id, state, None, page_size, page_token)
            .await
    }

    /// [`list_experiments`](Self::list_experiments) of the experiments whose name contains
    /// `name_contains` (ASCII letters in either case; `None` or empty: all). The filter is in
    /// the statement, so pages hold matches only and reach back to the tenant's oldest run.
    pub async fn list_experiments_named(
        &self,
        tenant_id: &TenantId,
        state: Option<ExperimentState>,
        name_contains: Option<&str>,
        page_size: u32,
        page_token: Option<&str>,
    ) -> Result<Page> {
        let size = match page_size {
            0 => 20,
            1..=100 => page_size,
            _ => {
                return Err(Error::invalid(
                    "page_size",
                    format!("must be in [0, 100] (got {page_size})"),
                ));
            }
        };
        let (after_ts, after_row) = match page_token.filter(|t| !t.is_empty()) {
            Some(t) => {
                let last = decode_token(t)?;
                let pos: Option<(i64, i64)> = sqlx::query_as(
                    "SELECT created_at, rowid FROM experiments WHERE id = $1 AND tenant_id = $2",
                )
                .bind(&last)
                .bind(tenant_id)
                .fetch_optional(&self.pool)
                .await?;
                pos.ok_or_else(bad_token)?
            }
            None => (i64::MAX, i64::MAX),
        };
        let rows = sqlx::query(sqlx::AssertSqlSafe(
            LIST_SQL[self.backend as usize].as_str(),
        ))
        .bind(tenant_id)
        .bind(state.map(|s| s.as_str()))
        .bind(after_ts)
        .bind(after_row)
        .bind(size as i64 + 1)
        // Name and needle go through the same lower(): ASCII letters on SQLite, the
        // database's locale on PostgreSQL.
        .bind(name_contains.filter(|n| !n.is_empty()))
        .fetch_all(&self.pool)
        .await?;
        let mut experiments = Vec::with_capacity(rows.len());
        let mut summaries = Vec::with_capacity(rows.len());
        for row in rows.iter().take(size as usize) {
            experiments.push(Experiment::from_row(row)?);
            summaries.push(Summary::from_row(row)?);
        }
        let next_page_token = (rows.len() > size as usize)
            .then(|| experiments.last().map(|r| encode_token(&r.id)))
            .flatten();
        Ok(Page {
            experiments,
            summaries,
            next_page_token,
        })
    }

    /// Experiments per state, over all tenants (the Prometheus gauges).
    pub async fn count_by_state(&self) -> Result<Vec<(String, i64)>> {
        Ok(
            sqlx::query_as("SELECT state, COUNT(*) FROM experiments GROUP BY state")
                .fetch_all(&self.pool)
                .await?,
        )
    }
}
