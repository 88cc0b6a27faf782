//! The worker's job loop: lease a job from the server, build the trainer from its spec (resuming
//! from the latest checkpoint when the job was re-leased), stream metrics in batches, upload
//! checkpoints at the spec's interval and at the end, heartbeat, and stop within one training
//! iteration when the job is cancelled or the lease is lost.
//!
//! **Architecture invariant**: the worker reaches the server only over gRPC (the `Workers`
//! service), never its database, so it can run on another machine.

mod client;
mod memory;
mod runner;
mod transfer;
mod transport;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use coalition_proto::v1 as pb;
use tokio::sync::mpsc;

pub use client::{Held, WorkerClient};
use runner::Event;
pub use transport::{TlsClient, endpoint};

/// What can stop the worker or one job.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// The server address or its TLS options are wrong (the message says which).
    #[error("{0}")]
    Address(String),
    /// A gRPC call failed.
    #[error("{call}: {status}")]
    Rpc {
        /// The call.
        call: &'static str,
        /// Its status.
        status: tonic::Status,
    },
    /// The lease was lost (the job was re-leased elsewhere, or ended).
    #[error("lease lost")]
    LeaseLost,
    /// A downloaded file did not match its announced size or SHA-256.
    #[error("download of {0} was corrupt")]
    CorruptDownload(String),
    /// The job's spec could not be read.
    #[error("spec: {0}")]
    Spec(String),
    /// Local file trouble.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
}

impl JobError {
    fn rpc(call: &'static str, status: tonic::Status) -> Self {
        if coalition_proto::is_lease_lost(&status) {
            JobError::LeaseLost
        } else {
            JobError::Rpc { call, status }
        }
    }
}

/// How a worker runs.
#[derive(Debug, Clone)]
pub struct WorkerConfig {
    /// The gRPC addresses of the servers of one database, e.g. `http://127.0.0.1:50051`
    /// (`https://` for TLS): calls go to the first that answers.
    pub servers: Vec<String>,
    /// How to verify the server's certificate (`https://` only).
    pub tls: TlsClient,
    /// The worker token.
    pub token: String,
    /// This worker's name (default `host-pid`).
    pub worker_id: String,
    /// Scratch directory for checkpoints and datasets.
    pub work_dir: PathBuf,
    /// Wait this long between leases when the queue is empty.
    pub poll_interval: Duration,
    /// Exit when the parent process goes away (set by `coalition serve` for its children).
    pub exit_with_parent: bool,
    /// Stop after this many jobs (None: run forever).
    pub max_jobs: Option<u64>,
    /// Compute threads each job trains on.
    pub threads: crate::threads::Threads,
    /// Most memory a job may use on this worker, bytes (`--max-memory`); the machine's
    /// available memory bounds it too (`memory::available`).
    pub max_memory: Option<u64>,
}

/// Runs jobs until `max_jobs` are done (or forever).
pub async fn run(cfg: WorkerConfig) -> Result<(), JobError> {
    std::fs::create_dir_all(&cfg.work_dir)?;
    let client = WorkerClient::connect(&cfg.servers, &cfg.token, &cfg.tls)?;
    if cfg.exit_with_parent {
        watch_parent();
    }
    tracing::info!(worker = %cfg.worker_id, servers = %cfg.servers.join(","), "worker started");
    let mut done = 0u64;
    let mut backoff = cfg.poll_interval;
    loop {
        if cfg.max_jobs.is_some_and(|m| done >= m) {
            return Ok(());
        }
        match client.lease(&cfg.worker_id).await {
            Ok(Some(job)) => {
                backoff = cfg.poll_interval;
                let id = job.experiment_id.clone();
                match run_job(&client, &cfg, job).await {
                    Ok(()) => tracing::info!(experiment_id = %id, "job ended"),
                    Err(JobError::LeaseLost) => {
                        tracing::warn!(experiment_id = %id, "lease lost; job abandoned")
                    }
                    Err(e) => tracing::error!(experiment_id = %id, error = %e, "job stopped"),
                }
                done += 1;
            }
            Ok(None) => tokio::time::sleep(cfg.poll_interval).await,
            Err(e) => {
                tracing::warn!(error = %e, "lease failed; retrying");
                tokio::time::sleep(backoff).await;
                backoff = (backoff * 2).min(Duration::from_secs(5));
            }
        }
    }
}

/// Exits the process when it is re-parented (its supervisor died, even by SIGKILL).
fn watch_parent() {
    let parent = std::os::unix::process::parent_id();
    std::thread::spawn(move || {
        loop {
            std::thread::sleep(Duration::from_millis(300));
            if std::os::unix::process::parent_id() != parent {
                eprintln!("coalition worker: parent process {parent} is gone; exiting");
                std::process::exit(0);
            }
        }
    });
}

/// Flags the trainer thread reads between iterations.
#[derive(Debug, Default)]
struct Control {
    cancel: AtomicBool,
    lost: AtomicBool,
    env_steps: AtomicU64,
}

impl Control {
    fn stop(&self) -> bool {
        self.cancel.load(Ordering::SeqCst) || self.lost.load(Ordering::SeqCst)
    }
}

#[tracing::instrument(skip_all, fields(experiment_id = %job.experiment_id, attempt = job.attempt))]
async fn run_job(client: &WorkerClient, cfg: &WorkerConfig, job: pb::Job) -> Result<(), JobError> {
    let held = Held::of(&job);
    let dir = cfg.work_dir.join(&held.experiment_id);
    std::fs::create_dir_all(&dir)?;
    let result = run_job_in(client, &job, &dir, cfg).await;
    let _ = std::fs::remove_dir_all(&dir);
    match result {
        Ok(()) => Ok(()),
        Err(Failure::Lost) => Err(JobError::LeaseLost),
        Err(Failure::Job { error, retryable }) => {
            tracing::error!(%error, retryable, "attempt failed");
            client.fail(&held, &error, retryable).await.map(|_| ())
        }
        Err(Failure::Transport(e)) => Err(e),
    }
}

/// Why a job stopped early.
enum Failure {
    /// Lease lost: walk away, do not report.
    Lost,
    /// The job itself failed: report with `Fail`.
    Job { error: String, retryable: bool },
    /// The server could not be reached.
    Transport(JobError),
}

impl From<JobError> for Failure {
    fn from(e: JobError) -> Self {
        match e {
            JobError::LeaseLost => Failure::Lost,
            JobError::Spec(m) => Failure::Job {
                error: m,
                retryable: false,
            },
            JobError::CorruptDownload(m) => Failure::Job {
                error: format!("corrupt download: {m}"),
                retryable: true,
            },
            JobError::Io(e) => Failure::Job {
                error: format!("worker i/o: {e}"),
                retryable: true,
            },
            other => Failure::Transport(other),
        }
    }
}

async fn run_job_in(
    client: &WorkerClient,
    job: &pb::Job,
    dir: &std::path::Path,
    worker: &WorkerConfig,
) -> Result<(), Failure> {
    let held = Held::of(job);
    let mut cfg = coalition_worker_config(&job.spec_toml)?;
    // Before anything is allocated; another worker may have the memory this one lacks.
    memory::check(&cfg, memory::available(worker.max_memory)).map_err(|error| Failure::Job {
        error,
        retryable: true,
    })?;
    if !job.dataset_id.is_empty() {
        let path = dir.join("dataset.bin");
        client
            .download_dataset(&held, &job.dataset_id, &path)
            .await?;
        cfg.dataset.path = Some(path);
    }
    let resume = match &job.checkpoint {
        Some(c) => {
            let path = dir.join("resume.safetensors");
            client.download_checkpoint(&held, &c.id, &path).await?;
            tracing::info!(step = c.step, "resuming from checkpoint");
            Some(path)
        }
        None => None,
    };
    let control = Arc::new(Control::default());
    let heartbeat = tokio::spawn(heartbeat_loop(
        client.clone(),
        held.clone(),
        Duration::from_millis(job.heartbeat_interval_ms.max(50)),
        control.clone(),
    ));
    let (tx, mut rx) = mpsc::channel::<Event>(8);
    let trainer = runner::spawn(
        cfg,
        resume,
        dir.to_path_buf(),
        worker.threads.clone(),
        control.clone(),
        tx,
    );
    let mut outcome: Result<(), Failure> = Err(Failure::Job {
        error: "trainer stopped without a result".into(),
        retryable: true,
    });
    while let Some(ev) = rx.recv().await {
        let r: Result<Option<Result<(), Failure>>, JobError> = async {
            match ev {
                Event::Metrics(points) => {
                    client.report_metrics(&held, points).await?;
                    Ok(None)
                }
                Event::Artifact { kind, path, step } => {
                    client.upload_artifact(&held, kind, step, &path).await?;
                    let _ = std::fs::remove_file(&path);
                    Ok(None)
                }
                Event::Done { env_steps } => {
                    let state = client.finish(&held, env_steps).await?;
                    tracing::info!(?state, env_steps, "finished");
                    Ok(Some(Ok(())))
                }
                Event::Stopped => {
                    if control.cancel.load(Ordering::SeqCst) {
                        let steps = control.env_steps.load(Ordering::SeqCst);
                        let state = client.finish(&held, steps).await?;
                        tracing::info!(?state, "stopped on cancel");
                        Ok(Some(Ok(())))
                    } else {
                        Ok(Some(Err(Failure::Lost)))
                    }
                }
                Event::Failed { error, retryable } => {
                    Ok(Some(Err(Failure::Job { error, retryable })))
                }
            }
        }
        .await;
        match r {
            Ok(None) => {}
            Ok(Some(o)) => {
                outcome = o;
                break;
            }
            Err(e) => {
                // Stop the trainer within one iteration; the lease lapses or is already gone.
                control.lost.store(true, Ordering::SeqCst);
                outcome = Err(e.into());
                break;
            }
        }
    }
    control.lost.store(true, Ordering::SeqCst);
    drop(rx);
    heartbeat.abort();
    let _ = tokio::task::spawn_blocking(move || trainer.join()).await;
    outcome
}

fn coalition_worker_config(spec_toml: &str) -> Result<crate::rl::ExperimentConfig, JobError> {
    crate::rl::ExperimentConfig::from_toml_str(spec_toml).map_err(|e| JobError::Spec(e.to_string()))
}

async fn heartbeat_loop(client: WorkerClient, held: Held, every: Duration, control: Arc<Control>) {
    loop {
        tokio::time::sleep(every).await;
        let steps = control.env_steps.load(Ordering::SeqCst);
        match client.heartbeat(&held, steps).await {
            Ok(true) => {
                if !control.cancel.swap(true, Ordering::SeqCst) {
                    tracing::info!("cancel requested; stopping after this iteration");
                }
            }
            Ok(false) => {}
            Err(JobError::LeaseLost) => {
                tracing::warn!("heartbeat refused: lease lost");
                control.lost.store(true, Ordering::SeqCst);
                return;
            }
            Err(e) => tracing::warn!(error = %e, "heartbeat failed"),
        }
    }
}
