//! `coalition bench load`: a load generator for the public API. N clients, each on its own
//! gRPC channel (its own HTTP/2 connection), call a mix of ListExperiments (page 20, summary
//! view), GetExperiment, GetMetrics, WatchExperiment (open, first event, close) and
//! CreateExperiment back to back for S seconds; it prints calls/s, p50/p99 latency per call
//! and the errors.
//! Optionally W watch streams of a second tenant stay open on an experiment that changes 20
//! times a second, to measure what idle-but-woken streams cost everyone else.
//!
//! Without `--server` it starts the service in-process (own runtime, fresh temporary data
//! directory, default limits) and seeds it; with `--server` and `--key` it targets a running
//! one and seeds through the API only.

use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use coalition_proto::v1 as pb;

use crate::app::{Application, ServerConfig};
use crate::client::Client;
use crate::queue::QueueConfig;
use crate::state::Limits;
use crate::store::tenants::Quotas;
use crate::store::{MetricPoint, random_hex};

/// How to load the service.
#[derive(Debug, Clone)]
pub struct LoadConfig {
    /// Concurrent clients, one channel each.
    pub clients: usize,
    /// How long to load, after seeding.
    pub duration: Duration,
    /// A running server (`http://host:port`) and an API key of it; None: in-process.
    pub target: Option<(String, String)>,
    /// Watch streams held open by a second tenant during the run (in-process only, or with
    /// `watch_key` for a running server).
    pub watch_streams: usize,
    /// API key of the second tenant on a running server.
    pub watch_key: Option<String>,
}

/// The calls of the mix and their weights (out of 100): reads dominate, as on a dashboard.
const MIX: [(Op, u32); 5] = [
    (Op::Get, 40),
    (Op::List, 25),
    (Op::GetMetrics, 20),
    (Op::Watch, 10),
    (Op::Create, 5),
];

/// Experiments seeded for the load tenant (so a page of 20 is full).
const SEED_EXPERIMENTS: usize = 40;

/// Metric history seeded into one experiment (in-process only): keys × points.
const SEED_KEYS: usize = 4;
const SEED_POINTS: usize = 250;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Op {
    Get,
    List,
    GetMetrics,
    Watch,
    Create,
}

impl Op {
    fn name(self) -> &'static str {
        match self {
            Op::Get => "GetExperiment",
            Op::List => "ListExperiments",
            Op::GetMetrics => "GetMetrics",
            Op::Watch => "WatchExperiment",
            Op::Create => "CreateExperiment",
        }
    }
}

/// One call's figures.
#[derive(Debug, Clone, serde::Serialize)]
pub struct OpFigures {
    /// The rpc.
    pub call: &'static str,
    /// Calls completed (successes and errors).
    pub calls: u64,
    /// Calls per second over the run.
    pub calls_per_s: f64,
    /// Median latency of successful calls, ms.
    pub p50_ms: f64,
    /// 99th percentile latency of successful calls, ms.
    pub p99_ms: f64,
    /// Calls that failed.
    pub errors: u64,
    /// One of the error messages, if any.
    pub first_error: Option<String>,
}

/// The run's figures.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LoadReport {
    /// Clients.
    pub clients: usize,
    /// Seconds loaded.
    pub seconds: f64,
    /// Watch streams held open by the second tenant.
    pub watch_streams: usize,
    /// Changes per second of the watched experiment (in-process writer).
    pub watched_changes_per_s: f64,
    /// Where: `in-process` or the server address.
    pub target: String,
    /// Per call.
    pub ops: Vec<OpFigures>,
    /// All calls per second.
    pub total_calls_per_s: f64,
    /// All errors.
    pub total_errors: u64,
}

/// SplitMix64: each client's own reproducible choice of calls.
struct Mix(u64);

impl Mix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn op(&mut self) -> Op {
        let mut r = (self.next() % 100) as u32;
        for (op, w) in MIX {
            if r < w {
                return op;
            }
            r -= w;
        }
        Op::Get
    }
}

/// The tiny spec of seeded and created experiments (small nets, PPO: no dataset needed; the
/// e2e tests start from it too).
pub fn tiny_spec(name: &str) -> pb::ExperimentSpec {
    let mlp = Some(pb::MlpSpec {
        layers: Some(1),
        units: Some(16),
    });
    pb::ExperimentSpec {
        name: Some(name.into()),
        algorithm: pb::Algorithm::Ppo as i32,
        networks: Some(pb::NetworkSpec {
            policy: mlp,
            critic: mlp,
            discriminator: mlp,
        }),
        ppo: Some(pb::PpoSpec {
            rollout_steps: Some(64),
            ..Default::default()
        }),
        budget_env_steps: Some(64),
        ..Default::default()
    }
}

fn create_req(request_id: String, name: &str) -> pb::CreateExperimentRequest {
    pb::CreateExperimentRequest {
        request_id,
        spec: Some(tiny_spec(name)),
        priority: 0,
        tags: vec![],
        spec_toml: String::new(),
    }
}

/// What the in-process server gives the load: its address, the two tenants' keys, and the
/// experiment whose history is seeded and which the writer changes.
struct InProcess {
    grpc: String,
    key: String,
    watch_key: String,
    watched: String,
    metrics_experiment: String,
    stop: tokio::sync::watch::Sender<bool>,
    thread: std::thread::JoinHandle<anyhow::Result<()>>,
    changes: Arc<std::sync::atomic::AtomicU64>,
}

/// Starts the service on its own runtime (two threads: the clients' runtime does not schedule
/// server work) on a fresh temporary directory, with two tenants, a seeded metric history, and
/// a writer that changes the watched experiment 20 times a second.
fn start_in_process(root: &std::path::Path) -> anyhow::Result<InProcess> {
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let (stop, stop_rx) = tokio::sync::watch::channel(false);
    let changes = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let counter = changes.clone();
    let root = root.to_path_buf();
    let thread = std::thread::spawn(move || -> anyhow::Result<()> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()?;
        rt.block_on(async move {
            let cfg = ServerConfig {
                store: crate::store::StoreLocation::local(&root),
                grpc_addr: "127.0.0.1:0".parse()?,
                http_addr: "127.0.0.1:0".parse()?,
                queue: QueueConfig::default(),
                rescue_interval: Duration::from_secs(1),
                limits: Limits::default(),
                worker_token: format!("wtok_{}", random_hex(8)),
                tls: None,
            };
            let app = Application::build(cfg).await?;
            let state = app.state().clone();
            let big = Quotas {
                max_running: 1_000,
                max_queued: 1_000_000,
            };
            let key = state.store.create_tenant("load", big).await?.key;
            let watch = state.store.create_tenant("watch", big).await?;
            let grpc = format!("http://{}", app.grpc_addr());
            // Serving first: the seeding below goes through the API.
            let mut server_stop = stop_rx.clone();
            let server = tokio::spawn(app.run(async move {
                let _ = server_stop.wait_for(|s| *s).await;
            }));
            // The watched experiment: the watch tenant's, leased (nothing else is queued for
            // that tenant yet), changed by the writer below.
            let wc = Client::connect(&grpc, Some(&watch.key)).await?;
            let watched = wc.create(create_req("watched".into(), "watched")).await?.id;
            let lease = state
                .queue
                .claim("bench-writer")
                .await?
                .context("the watched experiment was not leased")?;
            anyhow::ensure!(
                lease.experiment.id == watched,
                "leased the wrong experiment"
            );
            // One experiment of the load tenant with a metric history for GetMetrics.
            let lc = Client::connect(&grpc, Some(&key)).await?;
            let hist = lc.create(create_req("history".into(), "history")).await?.id;
            let hl = state
                .queue
                .claim("bench-history")
                .await?
                .context("the history experiment was not leased")?;
            anyhow::ensure!(hl.experiment.id == hist, "leased the wrong experiment");
            let points: Vec<MetricPoint> = (0..SEED_KEYS)
                .flat_map(|k| {
                    (0..SEED_POINTS).map(move |i| MetricPoint {
                        key: format!("charts/key_{k}"),
                        step: (i * 64) as u64,
                        value: (i as f64 * 0.01).sin(),
                    })
                })
                .collect();
            state
                .store
                .report_metrics(&hist, &hl.token, &points)
                .await?;
            let _ = ready_tx.send((key, watch.key, grpc, watched.clone(), hist));
            let writer_state = state.clone();
            let mut writer_stop = stop_rx.clone();
            let writer = tokio::spawn(async move {
                let mut step = 0u64;
                let mut tick = tokio::time::interval(Duration::from_millis(50));
                loop {
                    tokio::select! {
                        _ = tick.tick() => {}
                        _ = writer_stop.wait_for(|s| *s) => return,
                    }
                    step += 1;
                    let p = [MetricPoint {
                        key: "charts/episodic_return".into(),
                        step,
                        value: step as f64,
                    }];
                    let ok = writer_state
                        .store
                        .report_metrics(&watched, &lease.token, &p)
                        .await
                        .is_ok()
                        && writer_state
                            .queue
                            .heartbeat(&watched, &lease.token, step)
                            .await
                            .is_ok();
                    if ok {
                        writer_state.changed(&watched);
                        counter.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    }
                }
            });
            let _ = writer.await;
            server.await??;
            anyhow::Ok(())
        })
    });
    let (key, watch_key, grpc, watched, metrics_experiment) =
        match ready_rx.recv_timeout(Duration::from_secs(60)) {
            Ok(r) => r,
            Err(_) => {
                // The server thread ended (or hangs) before it was ready: say why.
                let _ = stop.send(true);
                let why = match thread.join() {
                    Ok(Err(e)) => format!("{e:#}"),
                    Ok(Ok(())) => "it stopped".into(),
                    Err(_) => "it panicked".into(),
                };
                anyhow::bail!("the in-process server did not start: {why}");
            }
        };
    Ok(InProcess {
        grpc,
        key,
        watch_key,
        watched,
        metrics_experiment,
        stop,
        thread,
        changes,
    })
}

/// Latencies (µs) and errors of one client, per op.
#[derive(Default)]
struct Tally {
    lat: [Vec<u32>; 5],
    errors: [u64; 5],
    first_error: [Option<String>; 5],
}

fn slot(op: Op) -> usize {
    MIX.iter().position(|(o, _)| *o == op).unwrap_or(0)
}

async fn one_call(
    c: &mut crate::client::Raw,
    op: Op,
    ids: &[String],
    metrics_id: &str,
    pick: u64,
    client: usize,
    n: u64,
) -> Result<(), tonic::Status> {
    let id = ids[(pick as usize) % ids.len()].clone();
    match op {
        Op::Get => {
            c.get_experiment(pb::GetExperimentRequest { id }).await?;
        }
        Op::List => {
            // A dashboard's table: the summary view, no specs.
            c.list_experiments(pb::ListExperimentsRequest {
                page_size: 20,
                view: pb::ExperimentView::Summary as i32,
                ..Default::default()
            })
            .await?;
        }
        Op::GetMetrics => {
            c.get_metrics(pb::GetMetricsRequest {
                id: metrics_id.to_string(),
                keys: vec![],
                from_step: 0,
                to_step: 0,
            })
            .await?;
        }
        Op::Watch => {
            let mut s = c
                .watch_experiment(pb::WatchExperimentRequest {
                    id,
                    from_step: 0,
                    keys: vec![],
                })
                .await?
                .into_inner();
            s.message().await?;
        }
        Op::Create => {
            c.create_experiment(create_req(
                format!("load-{client}-{n}-{}", random_hex(4)),
                "load",
            ))
            .await?;
        }
    }
    Ok(())
}

fn percentile(sorted: &[u32], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 - 1.0) * q).round() as usize;
    sorted[i.min(sorted.len() - 1)] as f64 / 1000.0
}

/// Runs the load and returns its figures.
pub async fn run(cfg: LoadConfig) -> anyhow::Result<LoadReport> {
    anyhow::ensure!(cfg.clients >= 1, "--clients must be at least 1");
    let root = std::env::temp_dir().join(format!("coalition-load-{}", random_hex(4)));
    let local = match &cfg.target {
        None => Some(start_in_process(&root)?),
        Some(_) => None,
    };
    let out = async {
        let (grpc, key, watch_key, watched, metrics_id) = match (&cfg.target, &local) {
            (_, Some(l)) => (
                l.grpc.clone(),
                l.key.clone(),
                Some(l.watch_key.clone()),
                Some(l.watched.clone()),
                Some(l.metrics_experiment.clone()),
            ),
            (Some((addr, key)), None) => {
                (addr.clone(), key.clone(), cfg.watch_key.clone(), None, None)
            }
            (None, None) => unreachable!("an in-process server or a target"),
        };
        // Seed the load tenant's experiments (a running server's quota may stop this early;
        // whatever it holds is used).
        let seeder = Client::connect(&grpc, Some(&key)).await?;
        for i in 0..SEED_EXPERIMENTS {
            let req = create_req(format!("seed-{i}"), &format!("seed-{i}"));
            if seeder.create(req).await.is_err() {
                break;
            }
        }
        let listed = seeder
            .raw
            .clone()
            .list_experiments(pb::ListExperimentsRequest {
                page_size: 100,
                ..Default::default()
            })
            .await?
            .into_inner();
        let ids: Arc<Vec<String>> =
            Arc::new(listed.experiments.into_iter().map(|e| e.id).collect());
        anyhow::ensure!(!ids.is_empty(), "the tenant has no experiments to read");
        let metrics_id = metrics_id.unwrap_or_else(|| ids[0].clone());
        // The second tenant's watch streams, held open for the whole run.
        let mut streams = vec![];
        if cfg.watch_streams > 0 {
            let wk = watch_key
                .clone()
                .context("--watch-streams against a running server needs --watch-key")?;
            let wc = Client::connect(&grpc, Some(&wk)).await?;
            let target = match &watched {
                Some(id) => id.clone(),
                None => {
                    wc.create(create_req(format!("watched-{}", random_hex(4)), "watched"))
                        .await?
                        .id
                }
            };
            for _ in 0..cfg.watch_streams {
                let ch = Client::connect(&grpc, Some(&wk)).await?;
                let mut s = ch
                    .raw
                    .clone()
                    .watch_experiment(pb::WatchExperimentRequest {
                        id: target.clone(),
                        from_step: 0,
                        keys: vec![],
                    })
                    .await?
                    .into_inner();
                // Keep reading so the server's sends never block on us.
                streams.push(tokio::spawn(async move {
                    let mut n = 0u64;
                    while let Ok(Some(_)) = s.message().await {
                        n += 1;
                    }
                    n
                }));
            }
        }
        let mut channels = Vec::with_capacity(cfg.clients);
        for _ in 0..cfg.clients {
            channels.push(Client::connect(&grpc, Some(&key)).await?.raw);
        }
        let before = local
            .as_ref()
            .map(|l| l.changes.load(std::sync::atomic::Ordering::Relaxed))
            .unwrap_or(0);
        let started = Instant::now();
        let deadline = started + cfg.duration;
        let mut handles = vec![];
        for (i, mut c) in channels.into_iter().enumerate() {
            let ids = ids.clone();
            let metrics_id = metrics_id.clone();
            handles.push(tokio::spawn(async move {
                let mut t = Tally::default();
                let mut mix = Mix(0x1234_5678 ^ i as u64);
                let mut n = 0u64;
                while Instant::now() < deadline {
                    let op = mix.op();
                    let pick = mix.next();
                    let t0 = Instant::now();
                    let r = one_call(&mut c, op, &ids, &metrics_id, pick, i, n).await;
                    n += 1;
                    let k = slot(op);
                    match r {
                        Ok(()) => {
                            t.lat[k].push(t0.elapsed().as_micros().min(u32::MAX as u128) as u32)
                        }
                        Err(e) => {
                            t.errors[k] += 1;
                            if t.first_error[k].is_none() {
                                t.first_error[k] = Some(format!("{:?}: {}", e.code(), e.message()));
                            }
                        }
                    }
                }
                t
            }));
        }
        let mut all = Tally::default();
        for h in handles {
            let t = h.await?;
            for k in 0..MIX.len() {
                all.lat[k].extend_from_slice(&t.lat[k]);
                all.errors[k] += t.errors[k];
                if all.first_error[k].is_none() {
                    all.first_error[k] = t.first_error[k].clone();
                }
            }
        }
        let secs = started.elapsed().as_secs_f64();
        let after = local
            .as_ref()
            .map(|l| l.changes.load(std::sync::atomic::Ordering::Relaxed))
            .unwrap_or(0);
        for s in streams {
            s.abort();
        }
        let mut ops = vec![];
        for (k, (op, _)) in MIX.iter().enumerate() {
            let lat = &mut all.lat[k];
            lat.sort_unstable();
            let calls = lat.len() as u64 + all.errors[k];
            ops.push(OpFigures {
                call: op.name(),
                calls,
                calls_per_s: calls as f64 / secs,
                p50_ms: percentile(lat, 0.50),
                p99_ms: percentile(lat, 0.99),
                errors: all.errors[k],
                first_error: all.first_error[k].clone(),
            });
        }
        let total: u64 = ops.iter().map(|o| o.calls).sum();
        anyhow::Ok(LoadReport {
            clients: cfg.clients,
            seconds: secs,
            watch_streams: cfg.watch_streams,
            watched_changes_per_s: (after - before) as f64 / secs,
            target: cfg
                .target
                .as_ref()
                .map(|t| t.0.clone())
                .unwrap_or_else(|| "in-process".into()),
            total_calls_per_s: total as f64 / secs,
            total_errors: ops.iter().map(|o| o.errors).sum(),
            ops,
        })
    }
    .await;
    if let Some(l) = local {
        let _ = l.stop.send(true);
        let _ = tokio::task::spawn_blocking(move || l.thread.join()).await;
    }
    let _ = std::fs::remove_dir_all(&root);
    out
}
