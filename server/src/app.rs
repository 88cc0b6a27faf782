//! The running service: binds the gRPC and HTTP listeners (port 0 works, and the bound ports
//! are exposed, as zero2prod's `Application::build` does), starts the rescuer, and serves
//! until shut down; [`start`] runs it with its supervised local workers, as `serve` and
//! `quickstart` do.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::watch;

use anyhow::Context;

use crate::queue::{Queue, QueueConfig};
use crate::state::{AppState, Limits};
use crate::store::{Store, StoreLocation, SystemClock, random_hex};
use crate::supervisor::{SupervisorConfig, stopped, supervise};
use crate::tls::{ServerTls, TlsFiles, TlsListener};

/// How to run the service.
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// The database and the artifact root.
    pub store: StoreLocation,
    /// gRPC listen address.
    pub grpc_addr: SocketAddr,
    /// REST/HTML listen address.
    pub http_addr: SocketAddr,
    /// Queue timing.
    pub queue: QueueConfig,
    /// How often the rescuer looks for expired leases.
    pub rescue_interval: Duration,
    /// Upload limits.
    pub limits: Limits,
    /// The token workers must present.
    pub worker_token: String,
    /// TLS for both listeners (None: cleartext).
    pub tls: Option<crate::tls::TlsFiles>,
}

/// A bound, not yet serving, service.
#[derive(Debug)]
pub struct Application {
    state: Arc<AppState>,
    grpc: TcpListener,
    http: TcpListener,
    tls: Option<ServerTls>,
    rescue_interval: Duration,
}

impl Application {
    /// Opens the store and binds both listeners.
    pub async fn build(cfg: ServerConfig) -> anyhow::Result<Self> {
        // Certificate trouble fails here, before anything is opened or bound.
        let tls = cfg.tls.as_ref().map(ServerTls::load).transpose()?;
        let store = Store::open_at(&cfg.store, Arc::new(SystemClock))
            .await
            .with_context(|| format!("opening the store of {}", cfg.store))?;
        let queue = Queue::new(store, cfg.queue);
        let state = AppState::new(queue, &cfg.worker_token, cfg.limits);
        let grpc = TcpListener::bind(cfg.grpc_addr)
            .await
            .with_context(|| format!("binding gRPC to {}", cfg.grpc_addr))?;
        let http = TcpListener::bind(cfg.http_addr)
            .await
            .with_context(|| format!("binding HTTP to {}", cfg.http_addr))?;
        Ok(Self {
            state,
            grpc,
            http,
            tls,
            rescue_interval: cfg.rescue_interval,
        })
    }

    /// The bound gRPC address.
    pub fn grpc_addr(&self) -> SocketAddr {
        self.grpc
            .local_addr()
            .unwrap_or_else(|_| ([127, 0, 0, 1], 0).into())
    }

    /// The bound HTTP address.
    pub fn http_addr(&self) -> SocketAddr {
        self.http
            .local_addr()
            .unwrap_or_else(|_| ([127, 0, 0, 1], 0).into())
    }

    /// The shared state (the CLI uses it to create tenants in-process).
    pub fn state(&self) -> &Arc<AppState> {
        &self.state
    }

    /// Serves gRPC and HTTP and runs the rescuer until `shutdown` resolves.
    pub async fn run(
        self,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> anyhow::Result<()> {
        let (stop_tx, stop_rx) = watch::channel(false);
        let wait = |mut rx: watch::Receiver<bool>| async move {
            let _ = rx.wait_for(|s| *s).await;
        };
        let rescuer = tokio::spawn(rescue_loop(
            self.state.clone(),
            self.rescue_interval,
            stop_rx.clone(),
        ));
        let listener = tokio::spawn(crate::changes::listen(self.state.clone(), stop_rx.clone()));
        let grpc = tokio::spawn(crate::grpc::serve(
            self.state.clone(),
            self.grpc,
            self.tls.as_ref().map(|t| t.grpc.clone()),
            wait(stop_rx.clone()),
        ));
        let router = crate::rest::router(self.state.clone());
        // One serve for either listener type.
        fn serve_http<L: axum::serve::Listener>(
            listener: L,
            router: axum::Router,
            stop: impl Future<Output = ()> + Send + 'static,
        ) -> tokio::task::JoinHandle<std::io::Result<()>>
        where
            L::Addr: std::fmt::Debug,
        {
            tokio::spawn(async move {
                axum::serve(listener, router)
                    .with_graceful_shutdown(stop)
                    .await
            })
        }
        let http = match self.tls {
            Some(tls) => serve_http(
                TlsListener::new(self.http, tls.http)?,
                router,
                wait(stop_rx),
            ),
            None => serve_http(self.http, router, wait(stop_rx)),
        };
        shutdown.await;
        let _ = stop_tx.send(true);
        let _ = rescuer.await;
        let _ = listener.await;
        let _ = tokio::time::timeout(Duration::from_secs(5), grpc).await;
        let _ = tokio::time::timeout(Duration::from_secs(5), http).await;
        self.state.store.close().await;
        Ok(())
    }
}

async fn rescue_loop(state: Arc<AppState>, every: Duration, mut stop: watch::Receiver<bool>) {
    // Leftover uploads of crashed processes are swept at open and then every ten minutes.
    let mut swept = std::time::Instant::now();
    loop {
        if swept.elapsed() > Duration::from_secs(600) {
            swept = std::time::Instant::now();
            let store = state.store.clone();
            let _ = tokio::task::spawn_blocking(move || store.sweep_tmp()).await;
        }
        match state.queue.rescue().await {
            Ok(r) if r != Default::default() => {
                tracing::warn!(
                    requeued = r.requeued,
                    failed = r.failed,
                    cancelled = r.cancelled,
                    "rescued expired leases"
                );
                for id in &r.ids {
                    state.changed(id);
                }
            }
            Ok(_) => {}
            Err(e) => tracing::error!(error = %e, "rescuer failed"),
        }
        tokio::select! {
            _ = tokio::time::sleep(every) => {}
            _ = stopped(&mut stop) => return,
        }
    }
}

/// Listener, queue, limit and local-worker options of a service as `serve` and `quickstart`
/// run it (also their command-line flags).
#[derive(clap::Args, Debug, Clone)]
pub struct ServiceOpts {
    #[command(flatten)]
    pub store: StoreArgs,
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
    /// Bytes of datasets one tenant may store in all (e.g. 8GiB); an upload that would go over
    /// is refused with RESOURCE_EXHAUSTED before its bytes are sent.
    #[arg(long, default_value = "8GiB", value_parser = crate::resources::parse_size)]
    pub max_tenant_dataset_bytes: u64,
    /// Dataset uploads one tenant may have in flight at once.
    #[arg(long, default_value_t = Limits::default().max_uploads_per_tenant)]
    pub max_uploads_per_tenant: usize,
    /// Checkpoints kept per experiment, the newest (older ones are deleted as new ones
    /// arrive; a resume needs only the latest). At least 1.
    #[arg(long, default_value_t = Limits::default().keep_checkpoints)]
    pub keep_checkpoints: usize,
    /// Bytes of checkpoints, policies and plots one tenant's experiments may store (e.g.
    /// 64GiB); at or over it CreateExperiment answers RESOURCE_EXHAUSTED until the tenant
    /// deletes ended experiments (`coalition delete`).
    #[arg(long, default_value = "64GiB", value_parser = crate::resources::parse_size)]
    pub max_tenant_artifact_bytes: u64,
    /// TLS for both listeners: the certificate chain (PEM, leaf first). Clients then dial
    /// `https://` and verify it (`--tls-ca` when it is self-signed or from a private CA).
    #[arg(long, requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// The private key of `--tls-cert` (PEM).
    #[arg(long, requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// The name the local workers check the certificate for (it must be one of the names it
    /// carries); they dial the loopback address.
    #[arg(long, default_value = "localhost", requires = "tls_cert")]
    pub tls_domain: String,
}

/// Where the server (or an admin command) finds the store.
#[derive(clap::Args, Debug, Clone)]
pub struct StoreArgs {
    /// Data directory: this server's local work directory, and by default the SQLite file
    /// and the artifacts.
    #[arg(long, default_value = "data")]
    pub data: PathBuf,
    /// Database URL: `postgres://USER[:PASSWORD]@HOST[:PORT]/DB` for a store several servers
    /// share (default: SQLite, `DATA/coalition.db`).
    #[arg(long, env = "COALITION_DATABASE", hide_env_values = true)]
    pub database: Option<String>,
    /// Artifact directory (checkpoints, policies, datasets) every server of one database
    /// shares, e.g. a network mount (default: the data directory).
    #[arg(long)]
    pub artifacts: Option<PathBuf>,
}

impl StoreArgs {
    /// The store these options name.
    pub fn location(&self) -> StoreLocation {
        StoreLocation {
            data_dir: self.data.clone(),
            database: self.database.clone(),
            artifacts: self.artifacts.clone(),
        }
    }
}

impl ServiceOpts {
    /// The application's part of these options, with `worker_token`.
    pub fn server_config(&self, worker_token: String) -> ServerConfig {
        let o = self;
        ServerConfig {
            store: o.store.location(),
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
                max_tenant_dataset_bytes: o.max_tenant_dataset_bytes,
                max_uploads_per_tenant: o.max_uploads_per_tenant,
                keep_checkpoints: o.keep_checkpoints.max(1),
                max_tenant_artifact_bytes: o.max_tenant_artifact_bytes,
                ..Limits::default()
            },
            worker_token,
            tls: self.tls_files(),
        }
    }

    /// `https` when the listeners speak TLS, else `http`.
    pub fn scheme(&self) -> &'static str {
        if self.tls_files().is_some() {
            "https"
        } else {
            "http"
        }
    }

    /// The TLS files, when both were given.
    pub fn tls_files(&self) -> Option<TlsFiles> {
        Some(TlsFiles {
            cert: self.tls_cert.clone()?,
            key: self.tls_key.clone()?,
        })
    }
}

/// A running service: the application task, the supervisor of its local workers, and the way
/// to stop both.
pub struct Running {
    /// The bound gRPC address.
    pub grpc: SocketAddr,
    /// The bound HTTP address.
    pub http: SocketAddr,
    stop: watch::Sender<bool>,
    app: tokio::task::JoinHandle<anyhow::Result<()>>,
    workers: tokio::task::JoinHandle<()>,
    /// The service's store (quickstart creates its tenant with it).
    pub store: Store,
}

impl Running {
    /// Stops the workers, then the application, and waits for both.
    pub async fn shutdown(self) -> anyhow::Result<()> {
        let _ = self.stop.send(true);
        let _ = self.workers.await;
        self.app.await.context("server task")?
    }
}

/// Starts the service of `o`: the application on its listeners (on free ports instead when
/// `fall_back_to_free_ports` and the given ones are busy) and `o.workers` supervised worker
/// processes of this executable, logging with `worker_log`. The running service and its
/// worker token.
pub async fn start(
    o: &ServiceOpts,
    fall_back_to_free_ports: bool,
    worker_log: Option<&str>,
) -> anyhow::Result<(Running, String)> {
    let token = o
        .worker_token
        .clone()
        .unwrap_or_else(|| format!("wtok_{}", random_hex(24)));
    let mut cfg = o.server_config(token.clone());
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
        server_url: format!("{}://{grpc}", o.scheme()),
        // The local workers trust exactly the server's own certificate.
        tls: coalition_worker::job::TlsClient {
            ca: o.tls_cert.clone(),
            domain: o.tls_cert.as_ref().map(|_| o.tls_domain.clone()),
        },
        token: token.clone(),
        work_dir: o.store.data.join("work"),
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

/// Resolves at Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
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
