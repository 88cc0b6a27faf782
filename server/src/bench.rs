//! `coalition bench service`: the service figures of BENCHMARKS.md, measured in-process over
//! real loopback sockets, on SQLite in a fresh data directory or on scratch databases of a
//! PostgreSQL server (`--database`) — queue claims/s with 4 concurrent claimers,
//! `ReportMetrics` ingest points/s (one worker's sequential calls, and 4 workers reporting at
//! once), REST series query latency over 100k points with
//! down-sampling, and policy download MB/s over gRPC and HTTP.

use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use coalition_proto::v1 as pb;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

use crate::app::{Application, ServerConfig};
use crate::client::Client;
use crate::queue::{Queue, QueueConfig};
use crate::state::Limits;
use crate::store::tenants::Quotas;
use crate::store::{Store, StoreLocation, SystemClock, random_hex, sha256_hex};
use sqlx::{Connection, Executor};

/// One figure.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Figure {
    /// What was measured.
    pub name: &'static str,
    /// The value.
    pub value: f64,
    /// Its unit.
    pub unit: &'static str,
    /// The target from the issue, same unit (`None`: no target).
    pub target: Option<f64>,
    /// How it was measured.
    pub detail: String,
    /// The store's database: `sqlite` or `postgres`.
    pub backend: &'static str,
}

impl std::fmt::Display for Figure {
    /// `name value unit (target …) — detail`, aligned for a column of figures.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let target = self
            .target
            .map(|t| format!(" (target {t} {})", self.unit))
            .unwrap_or_default();
        write!(
            f,
            "{:<32} {:>12.1} {}{target}  — {} [{}]",
            self.name, self.value, self.unit, self.detail, self.backend
        )
    }
}

/// Runs every service benchmark: on SQLite in a temporary directory, or, given `database` (a
/// PostgreSQL URL whose user may create databases), on scratch databases created on that
/// server for the run and dropped after it.
pub async fn run(database: Option<&str>) -> anyhow::Result<Vec<Figure>> {
    let root = std::env::temp_dir().join(format!("coalition-bench-{}", random_hex(4)));
    let mut scratch = vec![];
    let out = async {
        let queue = location(&root.join("queue"), database, &mut scratch).await?;
        let mut figs = claims(&queue).await?;
        let server = location(&root.join("server"), database, &mut scratch).await?;
        figs.extend(server_figures(&server).await?);
        anyhow::Ok(figs)
    }
    .await;
    if let Some(url) = database {
        drop_databases(url, &scratch).await;
    }
    let _ = std::fs::remove_dir_all(&root);
    out
}

/// Where one part of the run keeps its store: `dir` alone (SQLite), or `dir` and a new
/// database on the server of `database`, whose name is pushed to `scratch`.
async fn location(
    dir: &std::path::Path,
    database: Option<&str>,
    scratch: &mut Vec<String>,
) -> anyhow::Result<StoreLocation> {
    let Some(url) = database else {
        return Ok(StoreLocation::local(dir));
    };
    let name = format!("coalition_bench_{}", random_hex(6));
    let mut conn = connect(url).await?;
    conn.execute(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}")))
        .await
        .with_context(|| {
            format!("creating the scratch database {name} (the user needs CREATEDB)")
        })?;
    let _ = conn.close().await;
    scratch.push(name.clone());
    let mut scratch_url = url::Url::parse(url).context("parsing --database")?;
    scratch_url.set_path(&name);
    Ok(StoreLocation {
        data_dir: dir.to_path_buf(),
        database: Some(scratch_url.to_string()),
        artifacts: None,
    })
}

async fn connect(url: &str) -> anyhow::Result<sqlx::AnyConnection> {
    use sqlx::Connection;
    crate::store::Backend::of_url(url)?;
    sqlx::any::install_default_drivers();
    sqlx::AnyConnection::connect(url)
        .await
        .with_context(|| format!("connecting to {url}"))
}

/// Best effort: a database left behind is named in a warning.
async fn drop_databases(url: &str, names: &[String]) {
    let Ok(mut conn) = connect(url).await else {
        eprintln!("coalition: could not drop the scratch databases {names:?}");
        return;
    };
    for name in names {
        let sql = format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)");
        if let Err(e) = conn.execute(sqlx::AssertSqlSafe(sql)).await {
            eprintln!("coalition: scratch database {name} left behind: {e}");
        }
    }
}

async fn claims(at: &StoreLocation) -> anyhow::Result<Vec<Figure>> {
    const JOBS: usize = 20_000;
    const TENANTS: usize = 8;
    let store = Store::open_at(at, Arc::new(SystemClock)).await?;
    let backend = store.backend().as_str();
    let mut tenants = vec![];
    for i in 0..TENANTS {
        let k = store
            .create_tenant(
                &format!("t{i}"),
                Quotas {
                    max_running: 1_000_000,
                    max_queued: 1_000_000,
                },
            )
            .await?;
        tenants.push(k.tenant.id);
    }
    // Fill the queue in one transaction (the fill is not what is measured).
    let mut tx = store.pool().begin().await?;
    let now = store.now_ms();
    for i in 0..JOBS {
        sqlx::query(
            "INSERT INTO experiments (id, tenant_id, request_id, name, spec_toml, priority, state,
                 max_attempts, budget_env_steps, scheduled_at, created_at, updated_at)
             VALUES ($1, $2, $3, 'bench', '', $4, 'queued', 3, 1, $5, $6, $7)",
        )
        .bind(format!("exp_bench_{i:06}"))
        .bind(&tenants[i % TENANTS])
        .bind(format!("r{i}"))
        .bind((i % 3) as i64)
        .bind(now)
        .bind(now + i as i64)
        .bind(now)
        .execute(&mut *tx)
        .await?;
    }
    tx.commit().await?;
    let queue = Queue::new(store.clone(), QueueConfig::default());
    let started = Instant::now();
    let mut handles = vec![];
    for w in 0..4 {
        let q = queue.clone();
        handles.push(tokio::spawn(async move {
            let mut n = 0u64;
            // A claim is empty only when nothing is claimable (on PostgreSQL too, where it
            // tries again after a lost race), so the first empty one ends this claimer.
            while q.claim(&format!("bench-{w}")).await?.is_some() {
                n += 1;
            }
            anyhow::Ok(n)
        }));
    }
    let mut total = 0;
    for h in handles {
        total += h.await??;
    }
    let secs = started.elapsed().as_secs_f64();
    anyhow::ensure!(total as usize == JOBS, "claimed {total} of {JOBS}");
    store.close().await;
    Ok(vec![Figure {
        name: "queue_claims_per_s",
        backend,
        value: total as f64 / secs,
        unit: "claims/s",
        target: Some(5_000.0),
        detail: format!(
            "{JOBS} queued jobs over {TENANTS} tenants, 4 concurrent claimers, one atomic fair-share UPDATE … RETURNING each"
        ),
    }])
}

async fn server_figures(at: &StoreLocation) -> anyhow::Result<Vec<Figure>> {
    let token = format!("wtok_{}", random_hex(8));
    let cfg = ServerConfig {
        store: at.clone(),
        grpc_addr: "127.0.0.1:0".parse()?,
        http_addr: "127.0.0.1:0".parse()?,
        queue: QueueConfig::default(),
        rescue_interval: Duration::from_secs(1),
        limits: Limits::default(),
        worker_token: token.clone(),
        tls: None,
    };
    let app = Application::build(cfg).await?;
    let backend = app.state().store.backend().as_str();
    let (grpc, http) = (
        format!("http://{}", app.grpc_addr()),
        app.http_addr().to_string(),
    );
    let key = app
        .state()
        .store
        .create_tenant(
            "bench",
            Quotas {
                // The bench's experiment and the concurrent ingest's.
                max_running: 1 + INGEST_WORKERS as i64,
                ..Quotas::default()
            },
        )
        .await?
        .key;
    let (stop_tx, mut stop_rx) = tokio::sync::watch::channel(false);
    let server = tokio::spawn(app.run(async move {
        let _ = stop_rx.wait_for(|s| *s).await;
    }));
    let out = measure(&grpc, &http, &key, &token, backend).await;
    let _ = stop_tx.send(true);
    let _ = server.await;
    out
}

type Workers = pb::workers_client::WorkersClient<
    tonic::service::interceptor::InterceptedService<
        tonic::transport::Channel,
        crate::client::Bearer,
    >,
>;

async fn measure(
    grpc: &str,
    http: &str,
    key: &str,
    token: &str,
    backend: &'static str,
) -> anyhow::Result<Vec<Figure>> {
    let client = Client::connect(grpc, Some(key)).await?;
    let channel = tonic::transport::Endpoint::from_shared(grpc.to_string())?
        .connect()
        .await?;
    let bearer = crate::client::Bearer::new(token)?;
    let mut w: Workers = pb::workers_client::WorkersClient::with_interceptor(channel, bearer)
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20);
    let e = client
        .create(pb::CreateExperimentRequest {
            request_id: "bench".into(),
            spec: Some(pb::ExperimentSpec::default()),
            priority: 0,
            tags: vec![],
            spec_toml: String::new(),
        })
        .await?;
    let job = w
        .lease(pb::LeaseRequest {
            worker_id: "bench".into(),
        })
        .await?
        .into_inner()
        .job
        .context("the bench job was not leased")?;
    let mut figs = vec![];

    // Ingest: 100 calls of 1,000 points (MLflow's batch limit) into one key.
    const CALLS: usize = 100;
    let secs = sequential_ingest(&mut w, &job, CALLS, ingest_batch).await?;
    figs.push(Figure {
        name: "report_metrics_points_per_s",
        backend,
        value: (BATCH * CALLS) as f64 / secs,
        unit: "points/s",
        target: Some(100_000.0),
        detail: format!("{CALLS} sequential ReportMetrics calls of {BATCH} points over loopback gRPC, one transaction each"),
    });

    figs.push(concurrent_ingest(&client, grpc, token, backend).await?);

    // Ingest as a trainer sends it: one call per iteration, each key once at that step.
    const ITERATIONS: usize = 1_000;
    let secs = sequential_ingest(&mut w, &job, ITERATIONS, iteration_batch).await?;
    figs.push(Figure {
        name: "report_metrics_iteration_calls_per_s",
        backend,
        value: ITERATIONS as f64 / secs,
        unit: "calls/s",
        target: None,
        detail: format!(
            "{ITERATIONS} sequential ReportMetrics calls of {ITERATION_KEYS} keys at one step each (an IADRL iteration's report), {:.0} points/s",
            (ITERATIONS * ITERATION_KEYS) as f64 / secs
        ),
    });

    // REST series query over the 100k points, down-sampled to 1,000.
    let path = format!(
        "/api/v1/experiments/{}/metrics?keys=bench/series&max_points=1000",
        e.id
    );
    let auth = format!("Bearer {key}");
    let mut lat = vec![];
    for _ in 0..60 {
        let t = Instant::now();
        let (status, body) = http_get(http, &path, &auth, None).await?;
        lat.push(t.elapsed().as_secs_f64() * 1e3);
        anyhow::ensure!(status == 200, "series query answered {status}");
        anyhow::ensure!(body.len() > 1000, "series query body too short");
    }
    lat.sort_by(f64::total_cmp);
    figs.push(Figure {
        name: "rest_series_p50_ms",
        backend,
        value: lat[lat.len() / 2],
        unit: "ms",
        target: Some(20.0),
        detail: format!(
            "GET …/metrics?max_points=1000 over 100,000 points, 60 requests, p95 {:.1} ms",
            lat[lat.len() * 95 / 100]
        ),
    });

    // Policy download: a 64 MiB safetensors file, over gRPC and over HTTP.
    let policy = fake_safetensors(64 << 20);
    let sha = sha256_hex(&policy);
    let mut msgs = vec![pb::UploadCheckpointRequest {
        part: Some(pb::upload_checkpoint_request::Part::Header(
            pb::CheckpointHeader {
                experiment_id: e.id.clone(),
                lease_token: job.lease_token.clone(),
                kind: pb::ArtifactKind::Policy as i32,
                step: 1,
                size_bytes: policy.len() as u64,
                sha256: sha.clone(),
            },
        )),
    }];
    msgs.extend(policy.chunks(1 << 20).map(|c| pb::UploadCheckpointRequest {
        part: Some(pb::upload_checkpoint_request::Part::Data(c.to_vec())),
    }));
    w.upload_checkpoint(tokio_stream::iter(msgs)).await?;
    let mb = policy.len() as f64 / 1e6;
    let out = std::env::temp_dir().join(format!("coalition-bench-policy-{}", random_hex(4)));
    let mut best = f64::MAX;
    for _ in 0..3 {
        let _ = std::fs::remove_file(&out);
        let t = Instant::now();
        let got = client.download_policy(&e.id, &out).await?;
        best = best.min(t.elapsed().as_secs_f64());
        anyhow::ensure!(got == sha, "gRPC download corrupt");
    }
    let _ = std::fs::remove_file(&out);
    figs.push(Figure {
        name: "policy_download_grpc_mb_per_s",
        backend,
        value: mb / best,
        unit: "MB/s",
        target: None,
        detail: format!("{mb:.0} MB policy, DownloadPolicy stream of 1 MiB chunks to a file, SHA-256 checked; best of 3"),
    });
    let path = format!("/api/v1/experiments/{}/policy", e.id);
    let mut best = f64::MAX;
    for _ in 0..3 {
        let t = Instant::now();
        let (status, body) = http_get(http, &path, &auth, None).await?;
        best = best.min(t.elapsed().as_secs_f64());
        anyhow::ensure!(
            status == 200 && body.len() >= policy.len(),
            "HTTP download failed"
        );
    }
    figs.push(Figure {
        name: "policy_download_http_mb_per_s",
        backend,
        value: mb / best,
        unit: "MB/s",
        target: None,
        detail: format!("{mb:.0} MB policy, GET …/policy into memory; best of 3"),
    });
    Ok(figs)
}

/// Seconds for `calls` sequential ReportMetrics calls of `batch(c)` under `job`'s lease.
async fn sequential_ingest(
    w: &mut Workers,
    job: &pb::Job,
    calls: usize,
    batch: fn(usize) -> Vec<pb::MetricPoint>,
) -> anyhow::Result<f64> {
    let started = Instant::now();
    for c in 0..calls {
        w.report_metrics(pb::ReportMetricsRequest {
            experiment_id: job.experiment_id.clone(),
            lease_token: job.lease_token.clone(),
            points: batch(c),
        })
        .await?;
    }
    Ok(started.elapsed().as_secs_f64())
}

/// Points per ingest call (MLflow's batch limit).
const BATCH: usize = 1_000;

/// The `c`-th ingest call's points: one key, steps `c·BATCH …`.
fn ingest_batch(c: usize) -> Vec<pb::MetricPoint> {
    (0..BATCH)
        .map(|i| pb::MetricPoint {
            key: "bench/series".into(),
            step: (c * BATCH + i) as u64,
            value: ((c * BATCH + i) as f64 * 0.001).sin(),
        })
        .collect()
}

/// Keys of one training iteration's report (an IADRL run of `specs/quick.toml` sends 30–42).
const ITERATION_KEYS: usize = 40;

/// The `c`-th iteration's report: every key once, at step `c` (other keys than
/// [`ingest_batch`]'s, so the series query below reads only that one).
fn iteration_batch(c: usize) -> Vec<pb::MetricPoint> {
    (0..ITERATION_KEYS)
        .map(|k| pb::MetricPoint {
            key: format!("bench/iteration_{k:02}"),
            step: c as u64,
            value: (c * ITERATION_KEYS + k) as f64 * 0.5,
        })
        .collect()
}

/// Workers of the concurrent ingest figure.
const INGEST_WORKERS: usize = 4;

/// `INGEST_WORKERS` workers, each on its own channel and leased experiment, reporting 25 calls
/// of 1,000 points at once: what a store takes from a fleet rather than from one worker, whose
/// calls wait for each other's round trips.
async fn concurrent_ingest(
    client: &Client,
    grpc: &str,
    token: &str,
    backend: &'static str,
) -> anyhow::Result<Figure> {
    const CALLS: usize = 25;
    let mut jobs = vec![];
    for i in 0..INGEST_WORKERS {
        client
            .create(pb::CreateExperimentRequest {
                request_id: format!("bench-ingest-{i}"),
                spec: Some(pb::ExperimentSpec::default()),
                ..Default::default()
            })
            .await?;
        let channel = tonic::transport::Endpoint::from_shared(grpc.to_string())?
            .connect()
            .await?;
        let mut w: Workers = pb::workers_client::WorkersClient::with_interceptor(
            channel,
            crate::client::Bearer::new(token)?,
        );
        let job = w
            .lease(pb::LeaseRequest {
                worker_id: format!("bench-ingest-{i}"),
            })
            .await?
            .into_inner()
            .job
            .context("an ingest experiment was not leased")?;
        jobs.push((w, job));
    }
    let started = Instant::now();
    let tasks: Vec<_> = jobs
        .into_iter()
        .map(|(mut w, job)| {
            tokio::spawn(async move { sequential_ingest(&mut w, &job, CALLS, ingest_batch).await })
        })
        .collect();
    for t in tasks {
        t.await??;
    }
    let secs = started.elapsed().as_secs_f64();
    Ok(Figure {
        name: "report_metrics_concurrent_points_per_s",
        backend,
        value: (INGEST_WORKERS * CALLS * BATCH) as f64 / secs,
        unit: "points/s",
        target: None,
        detail: format!(
            "{INGEST_WORKERS} workers at once, each {CALLS} sequential ReportMetrics calls of {BATCH} points into its own experiment, own channel"
        ),
    })
}

/// A safetensors file of one F32 tensor, `bytes` long in all.
fn fake_safetensors(bytes: usize) -> Vec<u8> {
    let n = (bytes - 128) / 4;
    let mut header = format!(
        "{{\"w\":{{\"dtype\":\"F32\",\"shape\":[{n}],\"data_offsets\":[0,{}]}}}}",
        4 * n
    );
    while (8 + header.len()) % 8 != 0 {
        header.push(' ');
    }
    let mut out = Vec::with_capacity(8 + header.len() + 4 * n);
    out.extend_from_slice(&(header.len() as u64).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend((0..n).flat_map(|i| (i as f32).to_le_bytes()));
    out
}

/// A minimal HTTP/1.1 GET (Connection: close); returns status and raw body.
async fn http_get(
    addr: &str,
    path: &str,
    auth: &str,
    range: Option<&str>,
) -> anyhow::Result<(u16, Vec<u8>)> {
    let mut s = tokio::net::TcpStream::connect(addr).await?;
    s.set_nodelay(true)?;
    let mut req = format!(
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nAuthorization: {auth}\r\n"
    );
    if let Some(r) = range {
        req.push_str(&format!("Range: {r}\r\n"));
    }
    req.push_str("\r\n");
    s.write_all(req.as_bytes()).await?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).await?;
    let split = raw
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .context("no header end")?;
    let status = String::from_utf8_lossy(&raw[..split])
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .context("no status")?;
    Ok((status, raw[split + 4..].to_vec()))
}
