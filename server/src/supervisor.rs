//! Local worker processes: `coalition serve --workers N` runs N `coalition worker` children,
//! restarts any that exit (with a growing delay if they keep dying at once), and kills them on
//! shutdown. Children also exit by themselves if this process dies (`--exit-with-parent`).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use tokio::process::Command;
use tokio::sync::watch;

/// How to start the workers.
#[derive(Debug, Clone)]
pub struct SupervisorConfig {
    /// Number of worker processes.
    pub workers: usize,
    /// The `coalition` executable.
    pub exe: PathBuf,
    /// gRPC address the workers dial, e.g. `http://127.0.0.1:50051`.
    pub server_url: String,
    /// How the workers verify the server's certificate (`https://` only).
    pub tls: coalition_worker::job::TlsClient,
    /// The worker token (passed in the environment, not on the command line).
    pub token: String,
    /// Parent of the workers' scratch directories.
    pub work_dir: PathBuf,
    /// `RUST_LOG` for the workers when `RUST_LOG` is not already set (None: inherit).
    pub log_filter: Option<String>,
    /// Compute threads of each worker process.
    pub threads_per_worker: usize,
}

/// Runs the workers until `stop` turns true; then kills them and returns.
pub async fn supervise(cfg: SupervisorConfig, stop: watch::Receiver<bool>) {
    let mut slots = Vec::new();
    for i in 0..cfg.workers {
        slots.push(tokio::spawn(slot(cfg.clone(), i, stop.clone())));
    }
    for s in slots {
        let _ = s.await;
    }
}

async fn slot(cfg: SupervisorConfig, i: usize, mut stop: watch::Receiver<bool>) {
    let mut delay = Duration::from_millis(250);
    loop {
        if *stop.borrow() {
            return;
        }
        let started = Instant::now();
        let mut cmd = Command::new(&cfg.exe);
        if let Some(f) = &cfg.log_filter
            && std::env::var_os("RUST_LOG").is_none()
        {
            cmd.env("RUST_LOG", f);
        }
        cmd.arg("worker");
        if let Some(ca) = &cfg.tls.ca {
            cmd.arg("--tls-ca").arg(ca);
        }
        if let Some(d) = &cfg.tls.domain {
            cmd.arg("--tls-domain").arg(d);
        }
        let child = cmd
            .arg("--threads")
            .arg(cfg.threads_per_worker.to_string())
            .arg("--server")
            .arg(&cfg.server_url)
            .arg("--work-dir")
            .arg(cfg.work_dir.join(format!("worker-{i}")))
            .arg("--id")
            .arg(format!("local-{i}-{}", std::process::id()))
            .arg("--exit-with-parent")
            .env("COALITION_WORKER_TOKEN", &cfg.token)
            .kill_on_drop(true)
            .spawn();
        let mut child = match child {
            Ok(c) => c,
            Err(e) => {
                tracing::error!(slot = i, error = %e, "could not start a worker process");
                tokio::time::sleep(Duration::from_secs(2)).await;
                continue;
            }
        };
        tracing::info!(slot = i, pid = child.id(), "worker process started");
        let status = tokio::select! {
            status = child.wait() => status,
            _ = stopped(&mut stop) => {
                let _ = child.kill().await;
                return;
            }
        };
        let up = started.elapsed();
        tracing::warn!(
            slot = i,
            ?status,
            uptime_ms = up.as_millis() as u64,
            "worker process exited; restarting"
        );
        delay = if up > Duration::from_secs(10) {
            Duration::from_millis(250)
        } else {
            (delay * 2).min(Duration::from_secs(10))
        };
        tokio::select! {
            _ = tokio::time::sleep(delay) => {}
            _ = stopped(&mut stop) => return,
        }
    }
}

/// Resolves once `stop` is true (the guard `wait_for` returns is not `Send`, so drop it here).
pub(crate) async fn stopped(stop: &mut watch::Receiver<bool>) {
    let _ = stop.wait_for(|s| *s).await;
}
