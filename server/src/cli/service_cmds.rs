//! Service commands: `serve`, `worker`, `tenant create`, the gRPC client commands (`submit`,
//! `list`, `watch`, `cancel`, `download`, `datasets`) and `quickstart`.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use coalition_proto::v1 as pb;
use coalition_worker::rl::ExperimentConfig;
use tokio::sync::watch;

use crate::app::{Application, ServerConfig};
use crate::client::{Client, ClientError};
use crate::grpc::spec::spec_from_config;
use crate::queue::QueueConfig;
use crate::state::Limits;
use crate::store::tenants::Quotas;
use crate::store::{Store, SystemClock, random_hex};
use crate::supervisor::{SupervisorConfig, supervise};

/// Service subcommands.
#[derive(Subcommand, Debug)]
pub enum ServiceCommand {
    /// Start the gRPC server, the REST dashboard and local worker processes.
    Serve(ServeArgs),
    /// Run a worker that leases jobs from a server.
    Worker(WorkerArgs),
    /// Manage tenants (admin, on the server's data directory).
    #[command(subcommand)]
    Tenant(TenantCommand),
    /// Queue an experiment from a TOML spec.
    Submit(SubmitArgs),
    /// List your experiments.
    List(ListArgs),
    /// Follow an experiment's progress until it ends.
    Watch(IdArgs),
    /// Cancel an experiment.
    Cancel(IdArgs),
    /// Download an experiment's trained policy (safetensors).
    Download(DownloadArgs),
    /// Upload or list demonstration datasets.
    #[command(subcommand)]
    Datasets(DatasetsCommand),
    /// Embedded server + workers, a tenant, the quick IADRL experiment, live progress, the
    /// policy downloaded and the dashboard URL printed.
    Quickstart(QuickstartArgs),
}

/// Queue and listener options shared by `serve` and `quickstart`.
#[derive(Args, Debug, Clone)]
pub struct ServiceOpts {
    /// Data directory (SQLite file and artifacts).
    #[arg(long, default_value = "data")]
    pub data: PathBuf,
    /// gRPC listen address.
    #[arg(long, default_value = "127.0.0.1:50051")]
    pub grpc_addr: SocketAddr,
    /// Dashboard (HTTP) listen address.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub http_addr: SocketAddr,
    /// Local worker processes to run and supervise.
    #[arg(long, default_value_t = 1)]
    pub workers: usize,
    /// Compute threads of the local workers in all, split evenly between them (at least one
    /// each; default: the machine's cores).
    #[arg(long, default_value_t = coalition_worker::threads::machine_threads())]
    pub threads: usize,
    /// Token remote workers must present (default: a fresh random one, printed at start).
    #[arg(long, env = "COALITION_WORKER_TOKEN", hide_env_values = true)]
    pub worker_token: Option<String>,
    /// Lease length after each heartbeat, ms.
    #[arg(long, default_value_t = QueueConfig::default().lease_ttl.as_millis() as u64)]
    pub lease_ttl_ms: u64,
    /// First retry delay after a failed or expired attempt, ms (doubles per attempt).
    #[arg(long, default_value_t = QueueConfig::default().backoff_base.as_millis() as u64)]
    pub backoff_ms: u64,
    /// Attempts per experiment.
    #[arg(long, default_value_t = QueueConfig::default().max_attempts)]
    pub max_attempts: u32,
    /// How often the rescuer looks for expired leases, ms.
    #[arg(long, default_value_t = 1_000)]
    pub rescue_interval_ms: u64,
    /// Largest estimated worker memory of one experiment (e.g. 4GiB, 512M); a bigger spec is
    /// refused at CreateExperiment naming the field that drives the estimate.
    #[arg(long, default_value = "4GiB", value_parser = crate::resources::parse_size)]
    pub max_job_memory: u64,
    /// Largest estimated compute of one training iteration (initialisation included), FLOPs.
    #[arg(long, default_value_t = crate::resources::JobLimits::default().max_iteration_flops)]
    pub max_iteration_flops: f64,
    /// WatchExperiment streams one tenant may hold open at once.
    #[arg(long, default_value_t = Limits::default().max_watch_streams)]
    pub max_watch_streams: usize,
}

/// `coalition serve`
#[derive(Args, Debug)]
pub struct ServeArgs {
    #[command(flatten)]
    pub opts: ServiceOpts,
}

/// `coalition worker`
#[derive(Args, Debug)]
pub struct WorkerArgs {
    /// The server's gRPC address.
    #[arg(
        long,
        env = "COALITION_SERVER",
        default_value = "http://127.0.0.1:50051"
    )]
    pub server: String,
    /// The worker token the server printed at start.
    #[arg(long, env = "COALITION_WORKER_TOKEN", hide_env_values = true)]
    pub token: String,
    /// Scratch directory (default: a directory under the system temp dir).
    #[arg(long)]
    pub work_dir: Option<PathBuf>,
    /// Worker name (default: host-pid).
    #[arg(long)]
    pub id: Option<String>,
    /// Exit when the parent process exits (used by `serve` for its children).
    #[arg(long, hide = true)]
    pub exit_with_parent: bool,
    /// Compute threads each job trains on (default: the machine's cores).
    #[arg(long, default_value_t = coalition_worker::threads::machine_threads())]
    pub threads: usize,
}

/// `coalition tenant ...`
#[derive(Subcommand, Debug)]
pub enum TenantCommand {
    /// Create a tenant and print its API key (shown once).
    Create(TenantCreateArgs),
    /// Issue a new API key for a tenant and revoke all its earlier ones (print the new key).
    RotateKey(TenantKeyArgs),
    /// Revoke every API key of a tenant: it is refused until `rotate-key`.
    RevokeKey(TenantKeyArgs),
}

/// `coalition tenant rotate-key` / `revoke-key`
#[derive(Args, Debug)]
pub struct TenantKeyArgs {
    /// Tenant name.
    pub name: String,
    /// The server's data directory.
    #[arg(long, default_value = "data")]
    pub data: PathBuf,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `coalition tenant create`
#[derive(Args, Debug)]
pub struct TenantCreateArgs {
    /// Tenant name.
    pub name: String,
    /// The server's data directory.
    #[arg(long, default_value = "data")]
    pub data: PathBuf,
    /// Quota: experiments running at once.
    #[arg(long, default_value_t = Quotas::default().max_running)]
    pub max_running: i64,
    /// Quota: experiments waiting in the queue.
    #[arg(long, default_value_t = Quotas::default().max_queued)]
    pub max_queued: i64,
    /// Print `{"tenant":…,"key":…}`.
    #[arg(long)]
    pub json: bool,
}

/// Server address and API key of the client commands.
#[derive(Args, Debug, Clone)]
pub struct ClientOpts {
    /// The server's gRPC address.
    #[arg(
        long,
        env = "COALITION_SERVER",
        default_value = "http://127.0.0.1:50051"
    )]
    pub server: String,
    /// Your API key.
    #[arg(long, env = "COALITION_KEY", hide_env_values = true)]
    pub key: String,
}

impl ClientOpts {
    async fn connect(&self) -> anyhow::Result<Client> {
        Ok(Client::connect(&self.server, Some(&self.key)).await?)
    }
}

/// `coalition submit`
#[derive(Args, Debug)]
pub struct SubmitArgs {
    #[command(flatten)]
    pub client: ClientOpts,
    /// The experiment spec (TOML, the form of `specs/*.toml`).
    pub spec: PathBuf,
    /// Idempotency key (default: random); repeating it returns the first experiment.
    #[arg(long)]
    pub request_id: Option<String>,
    /// Priority within your experiments, −100..100.
    #[arg(long, default_value_t = 0)]
    pub priority: i32,
    /// A label (repeatable).
    #[arg(long = "tag")]
    pub tags: Vec<String>,
    /// An uploaded dataset's id (see `coalition datasets upload`).
    #[arg(long)]
    pub dataset: Option<String>,
    /// Print the experiment as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `coalition list`
#[derive(Args, Debug)]
pub struct ListArgs {
    #[command(flatten)]
    pub client: ClientOpts,
    /// Only this state (queued, running, succeeded, failed, cancelled).
    #[arg(long)]
    pub state: Option<String>,
    /// One JSON object per experiment.
    #[arg(long)]
    pub json: bool,
}

/// Commands that take an experiment id.
#[derive(Args, Debug)]
pub struct IdArgs {
    #[command(flatten)]
    pub client: ClientOpts,
    /// The experiment's id.
    pub id: String,
}

/// `coalition download`
#[derive(Args, Debug)]
pub struct DownloadArgs {
    #[command(flatten)]
    pub client: ClientOpts,
    /// The experiment's id.
    pub id: String,
    /// Output file.
    #[arg(short, long, default_value = "policy.safetensors")]
    pub out: PathBuf,
}

/// `coalition datasets ...`
#[derive(Subcommand, Debug)]
pub enum DatasetsCommand {
    /// Upload a demonstration dataset.
    Upload(DatasetUploadArgs),
    /// List your datasets.
    List(DatasetListArgs),
}

/// `coalition datasets upload`
#[derive(Args, Debug)]
pub struct DatasetUploadArgs {
    #[command(flatten)]
    pub client: ClientOpts,
    /// The dataset file.
    pub file: PathBuf,
    /// Display name (default: the file name).
    #[arg(long)]
    pub name: Option<String>,
}

/// `coalition datasets list`
#[derive(Args, Debug)]
pub struct DatasetListArgs {
    #[command(flatten)]
    pub client: ClientOpts,
}

/// `coalition quickstart`
#[derive(Args, Debug)]
pub struct QuickstartArgs {
    #[command(flatten)]
    pub opts: ServiceOpts,
    /// Where to write the trained policy (default: DATA/quickstart-policy.safetensors).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Exit once the policy is downloaded instead of keeping the dashboard up.
    #[arg(long)]
    pub exit: bool,
}

/// Runs a service command.
pub fn run(cmd: ServiceCommand) -> anyhow::Result<()> {
    // quickstart draws a progress bar on the terminal: only warnings in between.
    let quiet = matches!(cmd, ServiceCommand::Quickstart(_));
    init_tracing(if quiet { QUIET_LOG } else { DEFAULT_LOG });
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(async move {
        match cmd {
            ServiceCommand::Serve(a) => serve(a.opts).await,
            ServiceCommand::Worker(a) => worker(a).await,
            ServiceCommand::Tenant(TenantCommand::Create(a)) => tenant_create(a).await,
            ServiceCommand::Tenant(TenantCommand::RotateKey(a)) => tenant_rotate_key(a).await,
            ServiceCommand::Tenant(TenantCommand::RevokeKey(a)) => tenant_revoke_key(a).await,
            ServiceCommand::Submit(a) => submit(a).await,
            ServiceCommand::List(a) => list(a).await,
            ServiceCommand::Watch(a) => {
                let c = a.client.connect().await?;
                let e = watch_progress(&c, &a.id).await?;
                finish_line(&e)
            }
            ServiceCommand::Cancel(a) => {
                let c = a.client.connect().await?;
                let e = c
                    .raw
                    .clone()
                    .cancel_experiment(pb::CancelExperimentRequest { id: a.id })
                    .await
                    .map_err(ClientError::from)?
                    .into_inner();
                println!("{} {}", e.id, state_name(e.state));
                Ok(())
            }
            ServiceCommand::Download(a) => {
                let c = a.client.connect().await?;
                let sha = c.download_policy(&a.id, &a.out).await?;
                println!("{} sha256={sha}", a.out.display());
                Ok(())
            }
            ServiceCommand::Datasets(DatasetsCommand::Upload(a)) => {
                let c = a.client.connect().await?;
                let name = a.name.clone().unwrap_or_else(|| {
                    a.file
                        .file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default()
                });
                let d = c.upload_dataset(&name, &a.file).await?;
                println!("{} {} bytes sha256={}", d.id, d.size_bytes, d.sha256);
                Ok(())
            }
            ServiceCommand::Datasets(DatasetsCommand::List(a)) => {
                let c = a.client.connect().await?;
                let ds = c
                    .raw
                    .clone()
                    .list_datasets(pb::ListDatasetsRequest {})
                    .await
                    .map_err(ClientError::from)?
                    .into_inner();
                for d in ds.datasets {
                    println!("{}\t{}\t{} bytes\t{}", d.id, d.name, d.size_bytes, d.sha256);
                }
                Ok(())
            }
            ServiceCommand::Quickstart(a) => quickstart(a).await,
        }
    })
}

/// Log filter unless `RUST_LOG` says otherwise.
const DEFAULT_LOG: &str = "info,sqlx=warn,h2=warn,tower=warn";
/// Log filter of `quickstart` (and of its workers): its progress bar owns the terminal.
const QUIET_LOG: &str = "warn";

fn init_tracing(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

fn server_config(o: &ServiceOpts, worker_token: String) -> ServerConfig {
    ServerConfig {
        data_dir: o.data.clone(),
        grpc_addr: o.grpc_addr,
        http_addr: o.http_addr,
        queue: QueueConfig {
            lease_ttl: Duration::from_millis(o.lease_ttl_ms.max(100)),
            backoff_base: Duration::from_millis(o.backoff_ms),
            backoff_max: QueueConfig::default().backoff_max,
            max_attempts: o.max_attempts.max(1),
        },
        rescue_interval: Duration::from_millis(o.rescue_interval_ms.max(10)),
        limits: Limits {
            job: crate::resources::JobLimits {
                max_job_memory: o.max_job_memory,
                max_iteration_flops: o.max_iteration_flops,
            },
            max_watch_streams: o.max_watch_streams,
            ..Limits::default()
        },
        worker_token,
    }
}

/// A running service: the application task, the supervisor, and the way to stop both.
struct Running {
    grpc: SocketAddr,
    http: SocketAddr,
    stop: watch::Sender<bool>,
    app: tokio::task::JoinHandle<anyhow::Result<()>>,
    workers: tokio::task::JoinHandle<()>,
    store: Store,
}

impl Running {
    async fn shutdown(self) -> anyhow::Result<()> {
        let _ = self.stop.send(true);
        let _ = self.workers.await;
        self.app.await.context("server task")?
    }
}

async fn start(
    o: &ServiceOpts,
    fall_back_to_free_ports: bool,
    worker_log: Option<&str>,
) -> anyhow::Result<(Running, String)> {
    let token = o
        .worker_token
        .clone()
        .unwrap_or_else(|| format!("wtok_{}", random_hex(24)));
    let mut cfg = server_config(o, token.clone());
    let app = match Application::build(cfg.clone()).await {
        Ok(a) => a,
        Err(e) if fall_back_to_free_ports => {
            tracing::warn!(error = %e, "default ports busy; using free ones");
            cfg.grpc_addr.set_port(0);
            cfg.http_addr.set_port(0);
            Application::build(cfg.clone()).await?
        }
        Err(e) => return Err(e),
    };
    let (grpc, http) = (app.grpc_addr(), app.http_addr());
    let store = app.state().store.clone();
    let (stop, stop_rx) = watch::channel(false);
    let mut rx = stop_rx.clone();
    let app = tokio::spawn(app.run(async move {
        let _ = rx.wait_for(|s| *s).await;
    }));
    let sup = SupervisorConfig {
        workers: o.workers,
        exe: std::env::current_exe().context("locating the coalition executable")?,
        server_url: format!("http://{grpc}"),
        token: token.clone(),
        work_dir: o.data.join("work"),
        log_filter: worker_log.map(str::to_string),
        threads_per_worker: (o.threads / o.workers.max(1)).max(1),
    };
    let workers = tokio::spawn(supervise(sup, stop_rx));
    Ok((
        Running {
            grpc,
            http,
            stop,
            app,
            workers,
            store,
        },
        token,
    ))
}

async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        if let Ok(mut term) = signal(SignalKind::terminate()) {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
            return;
        }
    }
    let _ = tokio::signal::ctrl_c().await;
}

async fn serve(o: ServiceOpts) -> anyhow::Result<()> {
    let generated = o.worker_token.is_none();
    let (running, token) = start(&o, false, None).await?;
    // One JSON line on stdout for scripts (and the end-to-end tests) to read the bound ports.
    println!(
        "{}",
        serde_json::json!({"event": "listening", "grpc": running.grpc.to_string(), "http": running.http.to_string(), "workers": o.workers})
    );
    eprintln!(
        "coalition: gRPC on http://{}, dashboard on http://{}, {} local worker(s)",
        running.grpc, running.http, o.workers
    );
    if generated {
        eprintln!(
            "coalition: remote workers join with: coalition worker --server http://{} --token {token}",
            running.grpc
        );
    }
    shutdown_signal().await;
    eprintln!("coalition: shutting down");
    running.shutdown().await
}

async fn worker(a: WorkerArgs) -> anyhow::Result<()> {
    let pid = std::process::id();
    let host = std::fs::read_to_string("/etc/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "worker".into());
    let cfg = coalition_worker::job::WorkerConfig {
        server: a.server,
        token: a.token,
        worker_id: a.id.unwrap_or_else(|| format!("{host}-{pid}")),
        work_dir: a
            .work_dir
            .unwrap_or_else(|| std::env::temp_dir().join(format!("coalition-worker-{pid}"))),
        poll_interval: Duration::from_millis(200),
        exit_with_parent: a.exit_with_parent,
        max_jobs: None,
        threads: coalition_worker::threads::Threads::new(a.threads).map_err(anyhow::Error::msg)?,
    };
    tokio::select! {
        r = coalition_worker::job::run(cfg) => Ok(r?),
        _ = shutdown_signal() => Ok(()),
    }
}

async fn tenant_create(a: TenantCreateArgs) -> anyhow::Result<()> {
    let store = Store::open(&a.data, std::sync::Arc::new(SystemClock)).await?;
    let k = store
        .create_tenant(
            &a.name,
            Quotas {
                max_running: a.max_running,
                max_queued: a.max_queued,
            },
        )
        .await?;
    if a.json {
        println!(
            "{}",
            serde_json::json!({"tenant": k.tenant.name, "tenant_id": k.tenant.id, "key": k.key})
        );
    } else {
        println!("tenant {} ({})", k.tenant.name, k.tenant.id);
        println!("API key (shown once, store it now): {}", k.key);
    }
    store.close().await;
    Ok(())
}

async fn tenant_rotate_key(a: TenantKeyArgs) -> anyhow::Result<()> {
    let store = Store::open(&a.data, std::sync::Arc::new(SystemClock)).await?;
    let (k, revoked) = store.rotate_key(&a.name).await?;
    if a.json {
        println!(
            "{}",
            serde_json::json!({"tenant": k.tenant.name, "tenant_id": k.tenant.id, "key": k.key, "revoked": revoked})
        );
    } else {
        println!(
            "tenant {} ({}): {revoked} earlier key(s) revoked",
            k.tenant.name, k.tenant.id
        );
        println!("API key (shown once, store it now): {}", k.key);
    }
    store.close().await;
    Ok(())
}

async fn tenant_revoke_key(a: TenantKeyArgs) -> anyhow::Result<()> {
    let store = Store::open(&a.data, std::sync::Arc::new(SystemClock)).await?;
    let (t, revoked) = store.revoke_keys(&a.name).await?;
    if a.json {
        println!(
            "{}",
            serde_json::json!({"tenant": t.name, "tenant_id": t.id, "revoked": revoked})
        );
    } else {
        println!(
            "tenant {} ({}): {revoked} key(s) revoked; `coalition tenant rotate-key {}` issues a new one",
            t.name, t.id, t.name
        );
    }
    store.close().await;
    Ok(())
}

/// Reads a TOML spec into the protobuf spec.
pub fn load_spec(path: &Path, dataset: Option<&str>) -> anyhow::Result<pb::ExperimentSpec> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let cfg = ExperimentConfig::from_toml_str(&text)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    if cfg.dataset.path.is_some() {
        bail!(
            "{}: `dataset.path` names a file on this machine; upload it with `coalition datasets upload` and pass --dataset ID",
            path.display()
        );
    }
    Ok(spec_from_config(&cfg, dataset))
}

async fn submit(a: SubmitArgs) -> anyhow::Result<()> {
    let spec = load_spec(&a.spec, a.dataset.as_deref())?;
    let c = a.client.connect().await?;
    let e = c
        .create(pb::CreateExperimentRequest {
            request_id: a
                .request_id
                .unwrap_or_else(|| format!("cli-{}", random_hex(8))),
            spec: Some(spec),
            priority: a.priority,
            tags: a.tags,
        })
        .await?;
    if a.json {
        println!(
            "{}",
            serde_json::json!({"id": e.id, "name": e.name, "state": state_name(e.state)})
        );
    } else {
        println!("{} {} {}", e.id, e.name, state_name(e.state));
    }
    Ok(())
}

async fn list(a: ListArgs) -> anyhow::Result<()> {
    let state = match a.state.as_deref() {
        None => pb::ExperimentState::Unspecified,
        Some(s) => {
            pb::ExperimentState::from_str_name(&format!("EXPERIMENT_STATE_{}", s.to_uppercase()))
                .with_context(|| format!("unknown state `{s}`"))?
        }
    };
    let c = a.client.connect().await?;
    let mut token = String::new();
    loop {
        let page = c
            .raw
            .clone()
            .list_experiments(pb::ListExperimentsRequest {
                page_size: 100,
                page_token: token.clone(),
                state: state as i32,
            })
            .await
            .map_err(ClientError::from)?
            .into_inner();
        for e in &page.experiments {
            if a.json {
                println!(
                    "{}",
                    serde_json::json!({"id": e.id, "name": e.name, "state": state_name(e.state), "env_steps": e.env_steps, "budget_env_steps": e.budget_env_steps,
                        "latest_eval": e.latest_eval.as_ref().map(|v| serde_json::json!({"step": v.step, "completion_rate": v.completion_rate, "mean_return": v.mean_return, "mean_steps": v.mean_steps}))})
                );
            } else {
                // The latest (final, once ended) deterministic evaluation tells a run that
                // learned from one that did not.
                let eval = e.latest_eval.as_ref().map_or_else(
                    || "eval –".to_string(),
                    |v| {
                        format!(
                            "eval completion {:.2} return {:.1} steps {:.0}",
                            v.completion_rate, v.mean_return, v.mean_steps
                        )
                    },
                );
                println!(
                    "{}\t{:<10}\t{:>5.1}%\t{eval}\t{}",
                    e.id,
                    state_name(e.state),
                    progress(e) * 100.0,
                    e.name
                );
            }
        }
        if page.next_page_token.is_empty() {
            return Ok(());
        }
        token = page.next_page_token;
    }
}

fn progress(e: &pb::Experiment) -> f64 {
    if e.budget_env_steps == 0 {
        0.0
    } else {
        (e.env_steps as f64 / e.budget_env_steps as f64).min(1.0)
    }
}

/// The lowercase name of a protobuf state.
pub fn state_name(s: i32) -> &'static str {
    match pb::ExperimentState::try_from(s) {
        Ok(pb::ExperimentState::Queued) => "queued",
        Ok(pb::ExperimentState::Running) => "running",
        Ok(pb::ExperimentState::Succeeded) => "succeeded",
        Ok(pb::ExperimentState::Failed) => "failed",
        Ok(pb::ExperimentState::Cancelled) => "cancelled",
        _ => "unknown",
    }
}

fn finish_line(e: &pb::Experiment) -> anyhow::Result<()> {
    println!(
        "{} {} after {} env steps",
        e.id,
        state_name(e.state),
        e.env_steps
    );
    if e.state == pb::ExperimentState::Succeeded as i32 {
        Ok(())
    } else if e.error.is_empty() {
        bail!("experiment {} ended {}", e.id, state_name(e.state))
    } else {
        bail!(
            "experiment {} ended {}: {}",
            e.id,
            state_name(e.state),
            e.error
        )
    }
}

/// Follows `WatchExperiment` with a progress bar showing env steps, completion rate and return.
async fn watch_progress(c: &Client, id: &str) -> anyhow::Result<pb::Experiment> {
    use pb::watch_event::Event;
    let mut s = c
        .raw
        .clone()
        .watch_experiment(pb::WatchExperimentRequest {
            id: id.into(),
            from_step: 0,
            keys: vec![],
        })
        .await
        .map_err(ClientError::from)?
        .into_inner();
    let bar = indicatif::ProgressBar::new(1);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} env steps  {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut last: Option<pb::Experiment> = None;
    let (mut completion, mut ret) = (f64::NAN, f64::NAN);
    let mut state = String::new();
    while let Some(ev) = s.message().await.map_err(ClientError::from)? {
        match ev.event {
            Some(Event::Experiment(e)) => {
                bar.set_length(e.budget_env_steps.max(1));
                bar.set_position(e.env_steps.min(e.budget_env_steps));
                state = format!("{} (attempt {})", state_name(e.state), e.attempt);
                last = Some(e);
            }
            Some(Event::Metrics(b)) => {
                for p in b.points {
                    if p.key.ends_with("completion_rate") && !p.key.starts_with("eval") {
                        completion = p.value;
                    } else if p.key == "charts/episodic_return" {
                        ret = p.value;
                    }
                    if p.step > bar.position() {
                        bar.set_position(p.step.min(bar.length().unwrap_or(u64::MAX)));
                    }
                }
            }
            Some(Event::Checkpoint(_)) | None => {}
        }
        bar.set_message(format!(
            "{state}  completion {completion:.2}  return {ret:.1}"
        ));
    }
    bar.finish();
    // The stream ends after the experiment ends; fetch its final form.
    let e = match last {
        Some(e) if e.state >= pb::ExperimentState::Succeeded as i32 => e,
        _ => c.get(id).await?,
    };
    Ok(e)
}

/// The quick IADRL spec, `specs/quick.toml`, built into the binary.
const QUICK_SPEC: &str = include_str!("../../../specs/quick.toml");

/// The quick IADRL spec as a protobuf spec.
fn quick_spec() -> anyhow::Result<pb::ExperimentSpec> {
    let cfg = ExperimentConfig::from_toml_str(QUICK_SPEC)
        .map_err(|e| anyhow::anyhow!("specs/quick.toml: {e}"))?;
    Ok(spec_from_config(&cfg, None))
}

async fn quickstart(a: QuickstartArgs) -> anyhow::Result<()> {
    let mut o = a.opts.clone();
    o.workers = o.workers.max(1);
    let (running, _token) = start(&o, true, Some(QUIET_LOG)).await?;
    let tenant = match running.store.tenant_by_name("quickstart").await {
        Ok(t) => running.store.create_api_key(&t).await?,
        Err(_) => {
            running
                .store
                .create_tenant("quickstart", Quotas::default())
                .await?
        }
    };
    let grpc = format!("http://{}", running.grpc);
    let dashboard = format!("http://{}/", running.http);
    eprintln!("coalition quickstart: server on {grpc}, dashboard on {dashboard}");
    let result = async {
        let c = Client::connect(&grpc, Some(&tenant.key)).await?;
        let e = c
            .create(pb::CreateExperimentRequest {
                request_id: format!("quickstart-{}", random_hex(6)),
                spec: Some(quick_spec()?),
                priority: 0,
                tags: vec!["quickstart".into()],
            })
            .await?;
        eprintln!("submitted {} ({}); training…", e.id, e.name);
        let done = watch_progress(&c, &e.id).await?;
        finish_line(&done)?;
        let out = a
            .out
            .clone()
            .unwrap_or_else(|| o.data.join("quickstart-policy.safetensors"));
        let sha = c.download_policy(&e.id, &out).await?;
        println!("policy: {} (sha256 {sha})", out.display());
        anyhow::Ok(e.id)
    }
    .await;
    match result {
        Ok(id) => {
            println!("dashboard: {dashboard}experiments/{id}");
            println!(
                "API key (log in with it on the dashboard; shown once): {}",
                tenant.key
            );
            if !a.exit {
                eprintln!("the dashboard stays up; press Ctrl-C to stop");
                shutdown_signal().await;
            }
            running.shutdown().await
        }
        Err(e) => {
            let _ = running.shutdown().await;
            Err(e)
        }
    }
}

/// `coalition bench service`
#[derive(Args, Debug)]
pub struct BenchServiceArgs {
    /// Print one JSON object per figure.
    #[arg(long)]
    pub json: bool,
}

/// Runs `coalition bench service`.
pub fn bench(a: BenchServiceArgs) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let figs = rt.block_on(crate::bench::run())?;
    for f in figs {
        if a.json {
            println!("{}", serde_json::to_string(&f)?);
        } else {
            let target = f
                .target
                .map(|t| format!(" (target {t} {})", f.unit))
                .unwrap_or_default();
            println!(
                "{:<32} {:>12.1} {}{target}  — {}",
                f.name, f.value, f.unit, f.detail
            );
        }
    }
    Ok(())
}

/// `coalition bench load`
#[derive(Args, Debug)]
pub struct BenchLoadArgs {
    /// Concurrent clients, each on its own connection.
    #[arg(long, default_value_t = 200)]
    pub clients: usize,
    /// Seconds of load (after seeding).
    #[arg(long, default_value_t = 20)]
    pub seconds: u64,
    /// A running server to load (default: one started in-process on a temporary directory).
    #[arg(long, requires = "key")]
    pub server: Option<String>,
    /// API key for `--server`.
    #[arg(long, env = "COALITION_KEY", hide_env_values = true)]
    pub key: Option<String>,
    /// Watch streams a second tenant holds open on one experiment during the run (in-process:
    /// an experiment changed 20 times a second).
    #[arg(long, default_value_t = 0)]
    pub watch_streams: usize,
    /// API key of the second tenant, for `--watch-streams` against `--server`.
    #[arg(long)]
    pub watch_key: Option<String>,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `coalition bench load`.
pub fn bench_load(a: BenchLoadArgs) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    let cfg = crate::load::LoadConfig {
        clients: a.clients,
        duration: Duration::from_secs(a.seconds.max(1)),
        target: a.server.zip(a.key),
        watch_streams: a.watch_streams,
        watch_key: a.watch_key,
    };
    let r = rt.block_on(crate::load::run(cfg))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    println!(
        "{} clients, {:.1} s, {}; {} watch streams of another tenant ({:.0} changes/s of the watched experiment)",
        r.clients, r.seconds, r.target, r.watch_streams, r.watched_changes_per_s
    );
    println!(
        "{:<18} {:>9} {:>9} {:>9} {:>9} {:>7}",
        "call", "calls", "calls/s", "p50 ms", "p99 ms", "errors"
    );
    for o in &r.ops {
        println!(
            "{:<18} {:>9} {:>9.1} {:>9.2} {:>9.2} {:>7}",
            o.call, o.calls, o.calls_per_s, o.p50_ms, o.p99_ms, o.errors
        );
        if let Some(e) = &o.first_error {
            println!("{:<18} first error: {e}", "");
        }
    }
    println!(
        "{:<18} {:>9} {:>9.1} {:>9} {:>9} {:>7}",
        "total",
        r.ops.iter().map(|o| o.calls).sum::<u64>(),
        r.total_calls_per_s,
        "",
        "",
        r.total_errors
    );
    Ok(())
}
