//! The running service: binds the gRPC and HTTP listeners (port 0 works, and the bound ports
//! are exposed, as zero2prod's `Application::build` does), starts the rescuer, and serves
//! until shut down.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::watch;

use crate::queue::{Queue, QueueConfig};
use crate::state::{AppState, Limits};
use crate::store::{Store, SystemClock};
use crate::supervisor::stopped;

/// How to run the service.
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// Data directory: `coalition.db` and the artifacts.
    pub data_dir: PathBuf,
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
}

/// A bound, not yet serving, service.
#[derive(Debug)]
pub struct Application {
    state: Arc<AppState>,
    grpc: TcpListener,
    http: TcpListener,
    rescue_interval: Duration,
}

impl Application {
    /// Opens the store and binds both listeners.
    pub async fn build(cfg: ServerConfig) -> anyhow::Result<Self> {
        use anyhow::Context;
        let store = Store::open(&cfg.data_dir, Arc::new(SystemClock))
            .await
            .with_context(|| format!("opening the store in {}", cfg.data_dir.display()))?;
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
        let grpc = tokio::spawn(crate::grpc::serve(
            self.state.clone(),
            self.grpc,
            wait(stop_rx.clone()),
        ));
        let router = crate::rest::router(self.state.clone());
        let http = tokio::spawn(async move {
            axum::serve(self.http, router)
                .with_graceful_shutdown(wait(stop_rx))
                .await
        });
        shutdown.await;
        let _ = stop_tx.send(true);
        let _ = rescuer.await;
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
