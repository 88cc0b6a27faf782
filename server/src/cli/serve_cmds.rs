//! The service's own commands: `serve`, `worker` and the admin's `tenant` commands.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, Subcommand};

use crate::app::{self, ServiceOpts, StoreArgs};
use crate::store::tenants::Quotas;
use crate::store::{Store, SystemClock};

/// Service subcommands.
#[derive(Subcommand, Debug)]
pub enum ServeCommand {
    /// Start the gRPC server, the REST dashboard and local worker processes.
    Serve(ServeArgs),
    /// Run a worker that leases jobs from a server.
    Worker(WorkerArgs),
    /// Manage tenants (admin, on the server's store: its data directory or `--database`).
    #[command(subcommand)]
    Tenant(TenantCommand),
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
    /// The server's gRPC address; several (repeated, or comma-separated) for servers sharing
    /// one database: a call that cannot reach one goes to the next.
    #[arg(
        long,
        env = "COALITION_SERVER",
        default_value = "http://127.0.0.1:50051",
        value_delimiter = ','
    )]
    pub server: Vec<String>,
    /// CA certificate (PEM) that signed the server's TLS certificate, for an `https://`
    /// server whose certificate the system does not trust (self-signed, private CA).
    #[arg(long, env = "COALITION_TLS_CA")]
    pub tls_ca: Option<PathBuf>,
    /// The name the server's certificate must carry, when it is not the address's host.
    #[arg(long)]
    pub tls_domain: Option<String>,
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
    /// Most memory a job may use here (e.g. 8GiB; default: what the machine and its cgroup
    /// have available); a spec estimated over it fails its attempt naming both figures.
    #[arg(long, value_parser = crate::resources::parse_size)]
    pub max_memory: Option<u64>,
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
    /// The server's store.
    #[command(flatten)]
    pub store: StoreArgs,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `coalition tenant create`
#[derive(Args, Debug)]
pub struct TenantCreateArgs {
    /// Tenant name.
    pub name: String,
    /// The server's store.
    #[command(flatten)]
    pub store: StoreArgs,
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

/// Runs a service command.
pub fn run(cmd: ServeCommand) -> anyhow::Result<()> {
    init_tracing(DEFAULT_LOG);
    runtime()?.block_on(async move {
        match cmd {
            ServeCommand::Serve(a) => serve(a.opts).await,
            ServeCommand::Worker(a) => worker(a).await,
            ServeCommand::Tenant(TenantCommand::Create(a)) => tenant_create(a).await,
            ServeCommand::Tenant(TenantCommand::RotateKey(a)) => tenant_rotate_key(a).await,
            ServeCommand::Tenant(TenantCommand::RevokeKey(a)) => tenant_revoke_key(a).await,
        }
    })
}

/// The async runtime of the service and client commands.
pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// Log filter unless `RUST_LOG` says otherwise.
pub const DEFAULT_LOG: &str = "info,sqlx=warn,h2=warn,tower=warn";
pub fn init_tracing(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    use std::io::IsTerminal as _;
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        // Colour codes only for a terminal, not into a log file or a pipe.
        .with_ansi(std::io::stderr().is_terminal())
        .try_init();
}

async fn serve(o: ServiceOpts) -> anyhow::Result<()> {
    let generated = o.worker_token.is_none();
    let (running, token) = app::start(&o, false, None).await?;
    // One JSON line on stdout for scripts (and the end-to-end tests) to read the bound ports.
    println!(
        "{}",
        serde_json::json!({"event": "listening", "grpc": running.grpc.to_string(), "http": running.http.to_string(), "workers": o.workers, "tls": o.tls_files().is_some()})
    );
    let scheme = o.scheme();
    eprintln!(
        "coalition: gRPC on {scheme}://{}, dashboard on {scheme}://{}, {} local worker(s)",
        running.grpc, running.http, o.workers
    );
    if generated {
        eprintln!(
            "coalition: remote workers join with: coalition worker --server {scheme}://{} --token {token}",
            running.grpc
        );
    }
    app::shutdown_signal().await;
    eprintln!("coalition: shutting down");
    running.shutdown().await
}

async fn worker(a: WorkerArgs) -> anyhow::Result<()> {
    let pid = std::process::id();
    let host = std::fs::read_to_string("/etc/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "worker".into());
    let cfg = coalition_worker::job::WorkerConfig {
        servers: a.server,
        tls: coalition_worker::job::TlsClient {
            ca: a.tls_ca,
            domain: a.tls_domain,
        },
        token: a.token,
        worker_id: a.id.unwrap_or_else(|| format!("{host}-{pid}")),
        work_dir: a
            .work_dir
            .unwrap_or_else(|| std::env::temp_dir().join(format!("coalition-worker-{pid}"))),
        poll_interval: Duration::from_millis(200),
        exit_with_parent: a.exit_with_parent,
        max_jobs: None,
        threads: coalition_worker::threads::Threads::new(a.threads).map_err(anyhow::Error::msg)?,
        max_memory: a.max_memory,
    };
    tokio::select! {
        r = coalition_worker::job::run(cfg) => Ok(r?),
        _ = app::shutdown_signal() => Ok(()),
    }
}

/// The server's store, for an admin command beside (or without) a running server.
async fn open_store(a: &StoreArgs) -> anyhow::Result<Store> {
    let at = a.location();
    Store::open_at(&at, std::sync::Arc::new(SystemClock))
        .await
        .with_context(|| format!("opening the store of {at}"))
}

async fn tenant_create(a: TenantCreateArgs) -> anyhow::Result<()> {
    let store = open_store(&a.store).await?;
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
    let store = open_store(&a.store).await?;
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
    let store = open_store(&a.store).await?;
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
