//! Metric points: batched, lease-fenced ingest, a resumed run overwriting a (key, step)
//! instead of duplicating it (on SQLite one transaction of multi-row upserts into a row per
//! point; on PostgreSQL one statement storing each key's points of a call as one chunk), and
//! series queries, raw or down-sampled in SQL keeping each bucket's extremes.

use std::collections::HashMap;
use std::sync::LazyLock;

use sqlx::Row;
use sqlx::any::AnyRow;

use coalition_worker::rl::keys;

use super::{Backend, LeaseToken, Store};
use crate::error::{Error, Result};

/// One `(key, step, value)`.
#[derive(Debug, Clone, PartialEq)]
pub struct MetricPoint {
    /// Metric key, e.g. `charts/episodic_return`.
    pub key: String,
    /// Env step.
    pub step: u64,
    /// Value.
    pub value: f64,
}

/// One key's history, ascending step.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Series {
    /// Metric key.
    pub key: String,
    /// `(step, value)`, ascending step.
    pub points: Vec<(u64, f64)>,
}

/// An experiment's latest deterministic evaluation, read from its `eval/*` metric points (the
/// trainer records one every `eval_interval` iterations and at the end of the budget, so on a
/// finished run it is the final evaluation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evaluation {
    /// Env step of the evaluation.
    pub step: u64,
    /// Episodes that reached every target / episodes.
    pub completion_rate: f64,
    /// Mean episode return.
    pub mean_return: f64,
    /// Mean episode length, steps.
    pub mean_steps: f64,
}

/// An experiment's artifact and evaluation summary (list views).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Summary {
    /// Step of the latest checkpoint.
    pub checkpoint_step: Option<i64>,
    /// A policy is stored.
    pub has_policy: bool,
    /// The latest complete evaluation.
    pub latest_eval: Option<Evaluation>,
    /// Env steps of the latest training iteration reported (its `charts/SPS` point): ahead
    /// of the row's `env_steps`, which moves at heartbeats.
    pub reported_steps: Option<i64>,
}

/// The keys [`Evaluation`] is read from, in its field order.
const EVAL_KEYS: [&str; 3] = [
    keys::EVAL_COMPLETION_RATE,
    keys::EVAL_RETURN,
    keys::EVAL_LENGTH,
];

/// An experiment's [`Summary`] as columns of a SELECT over `experiments e` (named `s_…`; the
/// keys are our own constants, written into the text), for SQLite then PostgreSQL: one
/// primary-key seek each, so a GetExperiment or a list page reads its summaries in the
/// statement that reads its rows. On PostgreSQL a key's latest point is the last of its latest
/// chunk.
///
/// Every first or last step here and below is `ORDER BY … LIMIT 1`, not `MIN`/`MAX`: on a
/// PostgreSQL table not yet analysed (points just written) the planner estimated one matching
/// row and kept `MAX(step)` as an aggregate over every point of the series (100,000 heap
/// fetches, 25 ms each for MIN and MAX) instead of one index seek.
static SUMMARY_COLUMNS: LazyLock<[String; 2]> = LazyLock::new(|| {
    Backend::ALL.map(|backend| {
        let (table, step, value) = match backend {
            Backend::Sqlite => ("metric_points", "step", "value"),
            Backend::Postgres => ("metric_chunks", "last_step", "vals[cardinality(vals)]"),
        };
        let latest = |column: &str, key: &str, name: &str| {
            debug_assert!(
                key.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "/_".contains(c))
            );
            format!(
                "(SELECT {column} FROM {table} WHERE experiment_id = e.id AND key = '{key}'
                   ORDER BY {step} DESC LIMIT 1) AS {name}"
            )
        };
        let evals: Vec<String> = EVAL_KEYS
            .iter()
            .zip(EVAL_COLUMNS)
            .map(|(key, (s, v))| format!("{}, {}", latest(step, key, s), latest(value, key, v)))
            .collect();
        format!(
            "(SELECT MAX(step) FROM checkpoints
                WHERE experiment_id = e.id AND kind = 'checkpoint') AS s_checkpoint,
             CASE WHEN EXISTS (SELECT 1 FROM checkpoints
                               WHERE experiment_id = e.id AND kind = 'policy')
                  THEN 1 ELSE 0 END AS s_policy,
             {}, {}",
            evals.join(", "),
            latest(step, keys::SPS, "s_reported")
        )
    })
});

/// [`SUMMARY_COLUMNS`] on `backend`.
pub(crate) fn summary_columns(backend: Backend) -> &'static str {
    &SUMMARY_COLUMNS[backend as usize]
}

/// The step and value columns of each evaluation key in [`SUMMARY_COLUMNS`].
const EVAL_COLUMNS: [(&str, &str); 3] = [
    ("s_eval0_step", "s_eval0_value"),
    ("s_eval1_step", "s_eval1_value"),
    ("s_eval2_step", "s_eval2_value"),
];

impl Summary {
    /// The [`SUMMARY_COLUMNS`] of a row.
    pub(crate) fn from_row(row: &AnyRow) -> Result<Summary> {
        let eval = |i: usize| -> Result<(Option<i64>, Option<f64>)> {
            let (step, value) = EVAL_COLUMNS[i];
            Ok((row.try_get(step)?, row.try_get(value)?))
        };
        // The trainer writes the three keys at one step; anything else is not one evaluation
        // (a half-written one, or keys of different evaluations).
        let latest_eval = match (eval(0)?, eval(1)?, eval(2)?) {
            ((Some(s0), Some(c)), (Some(s1), Some(r)), (Some(s2), Some(l)))
                if s0 == s1 && s0 == s2 =>
            {
                Some(Evaluation {
                    step: s0 as u64,
                    completion_rate: c,
                    mean_return: r,
                    mean_steps: l,
                })
            }
            _ => None,
        };
        Ok(Summary {
            checkpoint_step: row.try_get("s_checkpoint")?,
            has_policy: row.try_get::<i64, _>("s_policy")? != 0,
            latest_eval,
            reported_steps: row.try_get("s_reported")?,
        })
    }
}

/// Most points one `ReportMetrics` call may carry.
pub const MAX_POINTS_PER_BATCH: usize = 10_000;
/// Longest metric key.
pub const MAX_KEY_LEN: usize = 128;
/// Rows per multi-row INSERT statement (4 parameters each, well under SQLite's limit).
const ROWS_PER_STATEMENT: usize = 250;

/// The multi-row upsert of `rows` points on SQLite. Its placeholders are anonymous `?`: SQLite
/// finds a named one (`$N`) by a linear search of the statement's names for every bind, which
/// made this 1,000-parameter statement 4–5× slower than the rest of the ingest.
fn upsert_sql(rows: usize) -> String {
    let mut s = String::from("INSERT INTO metric_points (experiment_id, key, step, value) VALUES ");
    for i in 0..rows {
        if i > 0 {
            s.push(',');
        }
        s.push_str("(?,?,?,?)");
    }
    s.push_str(" ON CONFLICT (experiment_id, key, step) DO UPDATE SET value = excluded.value");
    s
}

/// The lease check and the batch as one chunk per key, on PostgreSQL: the start of both ingest
/// statements. The experiment's row is share-locked until the statement commits; the batch
/// comes as [`KeyChunks`], arrays bound in binary through the native driver (±inf and every
/// f64 bit travel exactly). The lease check is also what keeps points of unknown experiments
/// out: `metric_chunks` has no foreign key (its per-row check cost 5× the insert;
/// `20261218000001_…`). Binds: experiment, lease token, then [`KeyChunks`]' keys, firsts,
/// lasts, steps, values.
macro_rules! lease_and_new {
    () => {
        "WITH lease AS (
            SELECT id FROM experiments
            WHERE id = $1 AND lease_token = $2 AND state = 'running' FOR SHARE),
        new AS (
            SELECT k.key, ($6::int8[])[k.a] AS lo, ($6::int8[])[k.b] AS hi,
                   ($6::int8[])[k.a:k.b] AS steps, ($7::float8[])[k.a:k.b] AS vals
            FROM lease, unnest($3::text[], $4::int4[], $5::int4[]) AS k(key, a, b))"
    };
}

/// A batch on PostgreSQL, committed on its own, when no key's steps reach into its stored
/// chunks (`migrations/postgres/20261224000001_metric_chunks.sql`): each key's chunk inserted
/// as it comes. Returns whether the lease is held (else nothing is written) and whether some
/// key's steps reach into a stored chunk, in which case nothing is written either and the
/// batch goes as [`MERGE_POSTGRES`]. Each key's look is one index seek (its `LIMIT` keeps it a
/// seek per key: flattened into a join it could be planned as a scan of the whole table).
const INSERT_POSTGRES: &str = concat!(
    lease_and_new!(),
    ",
    reach AS (
        SELECT 1 FROM new, LATERAL (
            SELECT 1 FROM metric_chunks
            WHERE experiment_id = $1 AND key = new.key
              AND last_step >= new.lo AND first_step <= new.hi LIMIT 1) AS h
        LIMIT 1),
    ins AS (
        INSERT INTO metric_chunks (experiment_id, key, first_step, last_step, steps, vals)
        SELECT $1, key, lo, hi, steps, vals FROM new WHERE NOT EXISTS (SELECT 1 FROM reach))
    SELECT (SELECT count(*) FROM lease), (SELECT count(*) FROM reach)"
);

/// A batch on PostgreSQL whose steps reach into stored chunks (a resumed run replaying the
/// steps after its checkpoint): the chunks each key's steps reach are deleted and merged into
/// its new chunk, the new values winning, so a series' chunks stay disjoint and a step is
/// stored once. The delete finds them by index from the batch's lowest step, each key's own
/// range checked after. Returns whether the lease is held. Binds as [`INSERT_POSTGRES`].
const MERGE_POSTGRES: &str = concat!(
    lease_and_new!(),
    ",
    old AS (
        DELETE FROM metric_chunks c
        WHERE c.experiment_id = $1 AND c.key = ANY ($3::text[])
          AND c.last_step >= (SELECT min(lo) FROM new)
          AND EXISTS (SELECT 1 FROM new
                      WHERE new.key = c.key AND c.last_step >= new.lo AND c.first_step <= new.hi)
        RETURNING c.key, c.steps, c.vals),
    merged AS (
        SELECT n.key, u.step, u.value FROM new n, unnest(n.steps, n.vals) AS u(step, value)
        UNION ALL
        SELECT o.key, u.step, u.value FROM old o, unnest(o.steps, o.vals) AS u(step, value)
        WHERE NOT EXISTS (SELECT 1 FROM new n WHERE n.key = o.key AND u.step = ANY (n.steps))),
    ins AS (
        INSERT INTO metric_chunks (experiment_id, key, first_step, last_step, steps, vals)
        SELECT $1, key, min(step), max(step),
               array_agg(step ORDER BY step), array_agg(value ORDER BY step)
        FROM merged GROUP BY key)
    SELECT count(*) FROM lease"
);

/// PostgreSQL's `unique_violation`: a chunk with the same last step committed meanwhile (a
/// retried call's first try); the batch then goes as [`MERGE_POSTGRES`].
const UNIQUE_VIOLATION: &str = "23505";

/// A batch grouped by key, as [`INSERT_POSTGRES`] takes it: the keys, each once; all steps
/// and values, each key's in ascending step, a step repeated in the batch kept once with its
/// last value (what SQLite's upsert, taking the points one by one, leaves; PostgreSQL refuses
/// to touch a row twice in a statement); and each key's 1-based slice `firsts[i]..=lasts[i]`
/// of them.
#[derive(Debug, Default, PartialEq)]
struct KeyChunks<'a> {
    keys: Vec<&'a str>,
    firsts: Vec<i32>,
    lasts: Vec<i32>,
    steps: Vec<i64>,
    values: Vec<f64>,
}

impl<'a> KeyChunks<'a> {
    fn of(points: &'a [MetricPoint]) -> Self {
        let at = |i: usize| (points[i].key.as_str(), points[i].step);
        let mut order: Vec<usize> = (0..points.len()).collect();
        // Stable, so of a repeated (key, step) the batch's last comes last.
        order.sort_by(|&a, &b| at(a).cmp(&at(b)));
        let mut c = KeyChunks::default();
        for (n, &i) in order.iter().enumerate() {
            if order.get(n + 1).is_some_and(|&next| at(next) == at(i)) {
                continue;
            }
            let (key, step) = at(i);
            if c.keys.last() != Some(&key) {
                c.keys.push(key);
                c.firsts.push(c.steps.len() as i32 + 1);
                c.lasts.push(0);
            }
            c.steps.push(step as i64);
            c.values.push(points[i].value);
            *c.lasts.last_mut().expect("a key was pushed") = c.steps.len() as i32;
        }
        c
    }
}

/// Stores `points` on PostgreSQL under the lease: [`INSERT_POSTGRES`], or [`MERGE_POSTGRES`]
/// when that finds stored chunks in the way.
async fn report_postgres(
    pg: &sqlx::PgPool,
    experiment_id: &str,
    lease_token: &LeaseToken,
    points: &[MetricPoint],
) -> Result<()> {
    let c = KeyChunks::of(points);
    macro_rules! bound {
        ($query:expr) => {
            $query
                .bind(experiment_id)
                .bind(lease_token.as_str())
                .bind(&c.keys)
                .bind(&c.firsts)
                .bind(&c.lasts)
                .bind(&c.steps)
                .bind(&c.values)
        };
    }
    let merge = || bound!(sqlx::query_scalar::<_, i64>(MERGE_POSTGRES)).fetch_one(pg);
    let held = match bound!(sqlx::query_as::<_, (i64, i64)>(INSERT_POSTGRES))
        .fetch_one(pg)
        .await
    {
        Ok((held, 0)) => held,
        Ok(_) => merge().await?,
        Err(sqlx::Error::Database(e)) if e.code().as_deref() == Some(UNIQUE_VIOLATION) => {
            merge().await?
        }
        Err(e) => return Err(e.into()),
    };
    if held == 0 {
        return Err(Error::LeaseLost);
    }
    Ok(())
}

/// An experiment's distinct keys by skip-scan over the primary key of `$table` (one seek per
/// key), as the table `k(key)` ending in one NULL row; bind 1: the experiment.
macro_rules! keys_cte {
    ($table:literal) => {
        concat!(
            "RECURSIVE k(key) AS (
                SELECT (SELECT key FROM ",
            $table,
            " WHERE experiment_id = $1
                        ORDER BY key LIMIT 1)
                UNION ALL
                SELECT (SELECT key FROM ",
            $table,
            " WHERE experiment_id = $1 AND key > k.key
                        ORDER BY key LIMIT 1)
                FROM k WHERE k.key IS NOT NULL)"
        )
    };
}

/// The experiment's distinct keys in `$table`, sorted; bind 1: the experiment.
macro_rules! keys_sql {
    ($table:literal) => {
        concat!(
            "WITH ",
            keys_cte!($table),
            " SELECT key FROM k WHERE key IS NOT NULL"
        )
    };
}

/// [`keys_sql!`] on SQLite then PostgreSQL.
const KEYS_SQL: [&str; 2] = [keys_sql!("metric_points"), keys_sql!("metric_chunks")];

/// Each bucket `[lo + i·w, lo + (i+1)·w)` keeps the step of its minimum and of its maximum
/// (SQLite's bare column of a lone `MIN`/`MAX` aggregate is taken from that row); the points
/// are then read back by primary key. Binds: experiment, key, lo, w, hi.
const DOWNSAMPLE_SQLITE: &str = "WITH RECURSIVE b(lo) AS (
        SELECT $3 UNION ALL SELECT lo + $4 FROM b WHERE lo + $4 <= $5),
    ext(s) AS (
        SELECT (SELECT step FROM (SELECT step, MIN(value) FROM metric_points
                WHERE experiment_id = $1 AND key = $2 AND step >= b.lo AND step < b.lo + $4)) FROM b
        UNION
        SELECT (SELECT step FROM (SELECT step, MAX(value) FROM metric_points
                WHERE experiment_id = $1 AND key = $2 AND step >= b.lo AND step < b.lo + $4)) FROM b)
    SELECT m.step, m.value FROM ext CROSS JOIN metric_points m
    WHERE m.experiment_id = $1 AND m.key = $2 AND m.step = ext.s ORDER BY m.step";

/// [`DOWNSAMPLE_SQLITE`] on PostgreSQL, which has no bare columns: one range scan of the
/// chunks' points grouped by bucket, each keeping `min`/`max` of `[value, ±step]` — the
/// extreme's value and step together (ties: the lowest step, the row SQLite's `MIN`/`MAX`
/// keep; steps are exact in a float8 below 2^53). No per-bucket subquery and no join back to
/// the table: with the generic plan of a prepared statement, or before the table's first
/// ANALYZE, PostgreSQL planned those as a scan each (5–20 s instead of 0.15 s for 100k
/// points). Binds as there.
const DOWNSAMPLE_POSTGRES: &str = "WITH ext AS (
        SELECT min(ARRAY[u.value, u.step::float8]) AS lo, max(ARRAY[u.value, -u.step::float8]) AS hi
        FROM metric_chunks c, unnest(c.steps, c.vals) AS u(step, value)
        WHERE c.experiment_id = $1 AND c.key = $2 AND c.last_step >= $3 AND c.first_step <= $5
          AND u.step >= $3 AND u.step <= $5
        GROUP BY (u.step - $3) / $4)
    SELECT lo[2]::bigint AS step, lo[1] AS value FROM ext
    UNION SELECT (-hi[2])::bigint, hi[1] FROM ext
    ORDER BY 1";

/// A key's points from a step: how many (counting at most a limit), the first step and the
/// last, on SQLite then PostgreSQL — index seeks for the steps (on PostgreSQL the first chunk
/// that reaches the step and the last chunk). Binds: experiment, key, from, limit.
const SPAN_SQL: [&str; 2] = [
    "SELECT (SELECT COUNT(*) FROM (SELECT 1 FROM metric_points
               WHERE experiment_id = $1 AND key = $2 AND step >= $3 LIMIT $4) AS p),
            (SELECT step FROM metric_points
               WHERE experiment_id = $1 AND key = $2 AND step >= $3 ORDER BY step LIMIT 1),
            (SELECT step FROM metric_points
               WHERE experiment_id = $1 AND key = $2 AND step >= $3 ORDER BY step DESC LIMIT 1)",
    "SELECT (SELECT COUNT(*) FROM (SELECT 1 FROM metric_chunks c, unnest(c.steps) AS u(step)
               WHERE c.experiment_id = $1 AND c.key = $2 AND c.last_step >= $3
                 AND u.step >= $3 LIMIT $4) AS p),
            (SELECT min(u.step) FROM (SELECT steps FROM metric_chunks
                 WHERE experiment_id = $1 AND key = $2 AND last_step >= $3
                 ORDER BY last_step LIMIT 1) AS c, unnest(c.steps) AS u(step)
               WHERE u.step >= $3),
            (SELECT last_step FROM metric_chunks
               WHERE experiment_id = $1 AND key = $2 AND last_step >= $3
               ORDER BY last_step DESC LIMIT 1)",
];

/// The points of the key `k.key` in `[$2, $3]` as one text, `step:value` pairs joined by
/// commas in the scan's order, step order on the primary key ([`parse_points`] makes sure;
/// NULL when there is none), so a series is one row, not a row per
/// point: sqlx passes every row from its SQLite thread to the caller's (≈ 3 µs each; 40 % of
/// `bench load`'s time went to GetMetrics' 1,000-point histories). The values read back to
/// the same f64 bits: `%!.17g` is SQLite's shortest round-trip form (`Inf`/`-Inf` for ±inf),
/// and PostgreSQL's float8 text is the shortest round-trip one since 12 (`extra_float_digits`
/// ≥ 1, which the pool sets). Bind 1: the experiment.
macro_rules! points_sqlite {
    () => {
        "(SELECT group_concat(step || ':' || printf('%!.17g', value), ',')
          FROM metric_points WHERE experiment_id = $1 AND key = k.key AND step >= $2 AND step <= $3)"
    };
}
macro_rules! points_postgres {
    () => {
        "(SELECT string_agg(u.step::text || ':' || u.value::text, ',')
          FROM metric_chunks c, unnest(c.steps, c.vals) AS u(step, value)
          WHERE c.experiment_id = $1 AND c.key = k.key AND c.last_step >= $2
            AND c.first_step <= $3 AND u.step >= $2 AND u.step <= $3)"
    };
}

/// Every key's points in one statement (one snapshot): `(key, points)` rows, one per key, the
/// keys from `$table` and the points from `$points`.
macro_rules! all_series_sql {
    ($table:literal, $points:expr) => {
        concat!(
            "WITH ",
            keys_cte!($table),
            " SELECT k.key, ",
            $points,
            " FROM k WHERE k.key IS NOT NULL"
        )
    };
}

/// [`all_series_sql!`] on SQLite then PostgreSQL.
const ALL_SERIES_SQL: [&str; 2] = [
    all_series_sql!("metric_points", points_sqlite!()),
    all_series_sql!("metric_chunks", points_postgres!()),
];

/// Named keys per statement (binds 4…): a request naming more reads them in one transaction.
const KEYS_PER_STATEMENT: usize = 200;

/// The points of a `points_*!` text, in step order.
///
/// The aggregate has no `ORDER BY step`: SQLite sorts for one even when the primary-key scan
/// already yields the steps in order (a 250-point series took 109 µs with it, 63 without), so
/// the order is checked here and restored if a plan ever delivers another.
fn parse_points(text: Option<String>) -> Result<Vec<(u64, f64)>> {
    let Some(text) = text else {
        return Ok(Vec::new());
    };
    let bad = || Error::Internal("a stored metric point does not parse".into());
    let mut points = text
        .split(',')
        .map(|pair| {
            let (step, value) = pair.split_once(':').ok_or_else(bad)?;
            Ok((
                step.parse::<u64>().map_err(|_| bad())?,
                value.parse::<f64>().map_err(|_| bad())?,
            ))
        })
        .collect::<Result<Vec<_>>>()?;
    if !points.is_sorted_by_key(|p| p.0) {
        points.sort_unstable_by_key(|p| p.0);
    }
    Ok(points)
}

static FULL_UPSERT: LazyLock<String> = LazyLock::new(|| upsert_sql(ROWS_PER_STATEMENT));

impl Store {
    /// Stores a batch for a running experiment whose lease is `lease_token`, in one
    /// transaction; `LeaseLost` if the lease is not current. Returns the points stored.
    pub async fn report_metrics(
        &self,
        experiment_id: &str,
        lease_token: &LeaseToken,
        points: &[MetricPoint],
    ) -> Result<usize> {
        if points.len() > MAX_POINTS_PER_BATCH {
            return Err(Error::invalid(
                "points",
                format!(
                    "at most {MAX_POINTS_PER_BATCH} points per call (got {})",
                    points.len()
                ),
            ));
        }
        for (i, p) in points.iter().enumerate() {
            if p.key.is_empty() || p.key.len() > MAX_KEY_LEN {
                return Err(Error::invalid(
                    format!("points[{i}].key"),
                    format!("must be 1 to {MAX_KEY_LEN} bytes"),
                ));
            }
            // SQLite stores NaN as NULL; the trainer stops on divergence, so NaN is a bug.
            if p.value.is_nan() {
                return Err(Error::invalid(
                    format!("points[{i}].value"),
                    "must not be NaN",
                ));
            }
            if p.step > i64::MAX as u64 {
                return Err(Error::invalid(
                    format!("points[{i}].step"),
                    "must fit in 63 bits",
                ));
            }
        }
        if let Some(pg) = &self.postgres {
            report_postgres(pg, experiment_id, lease_token, points).await?;
            return Ok(points.len());
        }
        let mut tx = self.begin_write().await?;
        super::hold_lease(&mut tx, self.backend, experiment_id, lease_token).await?;
        for chunk in points.chunks(ROWS_PER_STATEMENT) {
            let sql = if chunk.len() == ROWS_PER_STATEMENT {
                FULL_UPSERT.clone()
            } else {
                upsert_sql(chunk.len())
            };
            let mut q = sqlx::query(sqlx::AssertSqlSafe(sql));
            for p in chunk {
                q = q
                    .bind(experiment_id)
                    .bind(&p.key)
                    .bind(p.step as i64)
                    .bind(p.value);
            }
            q.execute(&mut *tx).await?;
        }
        tx.commit().await?;
        Ok(points.len())
    }

    /// What list views show of each experiment besides its row — latest checkpoint step,
    /// whether a policy is stored, latest evaluation — for many experiments in one statement
    /// (index seeks per experiment), instead of two queries per listed item.
    pub async fn summaries(&self, ids: &[String]) -> Result<HashMap<String, Summary>> {
        let mut out = HashMap::with_capacity(ids.len());
        // SQLite allows 32766 parameters; pages are at most 100 ids, GetExperiment one.
        for chunk in ids.chunks(500) {
            let marks = (1..=chunk.len())
                .map(|i| format!("${i}"))
                .collect::<Vec<_>>()
                .join(", ");
            let sql = format!(
                "SELECT e.id, {} FROM experiments e WHERE e.id IN ({marks})",
                summary_columns(self.backend)
            );
            let mut q = sqlx::query(sqlx::AssertSqlSafe(sql));
            for id in chunk {
                q = q.bind(id);
            }
            for row in q.fetch_all(&self.pool).await? {
                out.insert(row.try_get("id")?, Summary::from_row(&row)?);
            }
        }
        Ok(out)
    }

    /// The metric keys an experiment has, sorted.
    pub async fn metric_keys(&self, experiment_id: &str) -> Result<Vec<String>> {
        Ok(sqlx::query_scalar(KEYS_SQL[self.backend as usize])
            .bind(experiment_id)
            .fetch_all(&self.pool)
            .await?)
    }

    /// Full history of `keys` (all keys when empty, sorted) over `[from_step, to_step]`, one
    /// series per key even when it has none there; every key seen at the same commit (one
    /// statement, or one transaction when more than [`KEYS_PER_STATEMENT`] are named).
    pub async fn series(
        &self,
        experiment_id: &str,
        keys: &[String],
        from_step: u64,
        to_step: Option<u64>,
    ) -> Result<Vec<Series>> {
        let (from, to) = (clamp(from_step), to_step.map(clamp).unwrap_or(i64::MAX));
        if keys.is_empty() {
            let rows: Vec<(String, Option<String>)> =
                sqlx::query_as(ALL_SERIES_SQL[self.backend as usize])
                    .bind(experiment_id)
                    .bind(from)
                    .bind(to)
                    .fetch_all(&self.pool)
                    .await?;
            let mut out = rows
                .into_iter()
                .map(|(key, points)| {
                    Ok(Series {
                        key,
                        points: parse_points(points)?,
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            out.sort_by(|a, b| a.key.cmp(&b.key));
            return Ok(out);
        }
        let mut distinct: Vec<&str> = keys.iter().map(String::as_str).collect();
        distinct.sort_unstable();
        distinct.dedup();
        let mut found = HashMap::with_capacity(distinct.len());
        if distinct.len() <= KEYS_PER_STATEMENT {
            self.named_series(
                &mut *self.pool.acquire().await?,
                experiment_id,
                &distinct,
                from,
                to,
                &mut found,
            )
            .await?;
        } else {
            let mut tx = self.begin_read().await?;
            for chunk in distinct.chunks(KEYS_PER_STATEMENT) {
                self.named_series(&mut tx, experiment_id, chunk, from, to, &mut found)
                    .await?;
            }
            tx.commit().await?;
        }
        // The caller's order and repeats.
        Ok(keys
            .iter()
            .map(|key| Series {
                key: key.clone(),
                points: found.get(key.as_str()).cloned().unwrap_or_default(),
            })
            .collect())
    }

    /// The points of `keys` in `[from, to]` into `found`, in one statement on `conn`.
    async fn named_series(
        &self,
        conn: &mut sqlx::AnyConnection,
        experiment_id: &str,
        keys: &[&str],
        from: i64,
        to: i64,
        found: &mut HashMap<String, Vec<(u64, f64)>>,
    ) -> Result<()> {
        let values: Vec<String> = (0..keys.len()).map(|i| format!("(${})", i + 4)).collect();
        let points = match self.backend {
            Backend::Sqlite => points_sqlite!(),
            Backend::Postgres => points_postgres!(),
        };
        let sql = format!(
            "WITH k(key) AS (VALUES {}) SELECT k.key, {points} FROM k",
            values.join(", ")
        );
        let mut q = sqlx::query_as::<_, (String, Option<String>)>(sqlx::AssertSqlSafe(sql))
            .bind(experiment_id)
            .bind(from)
            .bind(to);
        for key in keys {
            q = q.bind(*key);
        }
        for (key, points) in q.fetch_all(conn).await? {
            found.insert(key, parse_points(points)?);
        }
        Ok(())
    }

    /// History of `keys` from `since_step`, at most `max_points` points per key: longer series
    /// are cut into `max_points / 2` equal step buckets and each bucket keeps its minimum and
    /// its maximum (at their own steps), so spikes survive the down-sampling.
    pub async fn series_downsampled(
        &self,
        experiment_id: &str,
        keys: &[String],
        since_step: u64,
        max_points: usize,
    ) -> Result<Vec<Series>> {
        if max_points < 2 {
            return Err(Error::invalid(
                "max_points",
                format!("must be at least 2 (got {max_points})"),
            ));
        }
        let keys = self.resolve_keys(experiment_id, keys).await?;
        let mut out = Vec::with_capacity(keys.len());
        for key in keys {
            // The first and last steps are index seeks; the count stops at max_points + 1.
            let (n, lo, hi): (i64, Option<i64>, Option<i64>) =
                sqlx::query_as(SPAN_SQL[self.backend as usize])
                    .bind(experiment_id)
                    .bind(&key)
                    .bind(clamp(since_step))
                    .bind(max_points as i64 + 1)
                    .fetch_one(&self.pool)
                    .await?;
            let points: Vec<(u64, f64)> = match (lo, hi) {
                (Some(lo), Some(hi)) if n as usize > max_points => {
                    let buckets = (max_points / 2).max(1) as i64;
                    let width = ((hi - lo) / buckets + 1).max(1);
                    // On SQLite one range scan per bucket and extreme, in step order (a GROUP BY
                    // on the bucket expression would sort every point in a temporary B-tree
                    // first); on PostgreSQL one hash-grouped scan.
                    sqlx::query_as(match self.backend {
                        Backend::Sqlite => DOWNSAMPLE_SQLITE,
                        Backend::Postgres => DOWNSAMPLE_POSTGRES,
                    })
                    .bind(experiment_id)
                    .bind(&key)
                    .bind(lo)
                    .bind(width)
                    .bind(hi)
                    .fetch_all(&self.pool)
                    .await?
                    .into_iter()
                    .map(|(s, v): (i64, f64)| (s as u64, v))
                    .collect()
                }
                _ => {
                    let mut found = HashMap::with_capacity(1);
                    let conn = &mut *self.pool.acquire().await?;
                    self.named_series(
                        conn,
                        experiment_id,
                        &[&key],
                        clamp(since_step),
                        i64::MAX,
                        &mut found,
                    )
                    .await?;
                    found.remove(&key).unwrap_or_default()
                }
            };
            out.push(Series { key, points });
        }
        Ok(out)
    }

    async fn resolve_keys(&self, experiment_id: &str, keys: &[String]) -> Result<Vec<String>> {
        if keys.is_empty() {
            self.metric_keys(experiment_id).await
        } else {
            Ok(keys.to_vec())
        }
    }
}

fn clamp(step: u64) -> i64 {
    step.min(i64::MAX as u64) as i64
}

#[cfg(test)]
mod tests {
    use super::{KeyChunks, MetricPoint, parse_points};

    #[test]
    fn a_batch_groups_by_key_in_step_order_keeping_the_last_of_a_repeat() {
        let p = |key: &str, step: u64, value: f64| MetricPoint {
            key: key.into(),
            step,
            value,
        };
        let batch = [
            p("b", 7, 1.0),
            p("a", 3, 2.0),
            p("b", 2, 3.0),
            p("b", 7, 4.0),
            p("a", 1, 5.0),
        ];
        assert_eq!(
            KeyChunks::of(&batch),
            KeyChunks {
                keys: vec!["a", "b"],
                firsts: vec![1, 3],
                lasts: vec![2, 4],
                steps: vec![1, 3, 2, 7],
                values: vec![5.0, 2.0, 3.0, 4.0],
            }
        );
        assert_eq!(KeyChunks::of(&[]), KeyChunks::default());
    }

    #[test]
    fn points_come_back_in_step_order_whatever_the_text_order() {
        let text = Some("64:0.5,0:-1,128:Inf,32:1e-300".to_string());
        assert_eq!(
            parse_points(text).unwrap(),
            vec![(0, -1.0), (32, 1e-300), (64, 0.5), (128, f64::INFINITY)]
        );
        assert_eq!(parse_points(None).unwrap(), vec![]);
        assert!(parse_points(Some("1:x".into())).is_err());
    }
}
