//! The reproduction's runs: each one a `coalition train` and `coalition eval` child process,
//! several side by side.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use crate::lab::{METRICS, Metrics, POLICY, read_metrics};
use crate::rl::{EpisodeSummary, ExperimentConfig};

use super::EVAL_SEED;
use super::stats::last_mean;

/// One training run and its deterministic evaluations.
pub(super) struct Job {
    pub(super) label: String,
    pub(super) cfg: ExperimentConfig,
    pub(super) dir: PathBuf,
    pub(super) episodes: usize,
    /// Also evaluate on the `complex` layout.
    pub(super) complex: bool,
}

/// What a [`Job`] produced.
pub(super) struct Outcome {
    pub(super) metrics: Metrics,
    pub(super) eval: EpisodeSummary,
    pub(super) complex: Option<EpisodeSummary>,
    pub(super) seconds: f64,
}

impl Outcome {
    /// Mean over the last 20 % of iterations of a training metric (NaN when never logged).
    pub(super) fn tail(&self, key: &str) -> f64 {
        last_mean(&self.metrics, key, 0.2).map_or(f64::NAN, |v| v.0)
    }
}

/// Runs `jobs`, `processes` at a time, each as `coalition train` and `coalition eval` child
/// processes on one compute thread: whole runs side by side use the cores better than one
/// run's gradient shards, and one failure names its run. Outcomes in the order of `jobs`.
pub(super) fn run_jobs(exe: &Path, jobs: &[Job], processes: usize) -> anyhow::Result<Vec<Outcome>> {
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<anyhow::Result<Outcome>>>> =
        Mutex::new(jobs.iter().map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..processes.max(1) {
            s.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::SeqCst);
                    let Some(job) = jobs.get(k) else { break };
                    let r = run_job(exe, job);
                    results.lock().expect("no panics while held")[k] = Some(r);
                }
            });
        }
    });
    let results = results.into_inner().expect("no panics while held");
    jobs.iter()
        .zip(results)
        .map(|(j, r)| {
            r.unwrap_or_else(|| Err(anyhow::anyhow!("not run")))
                .map_err(|e| e.context(format!("run {}", j.label)))
        })
        .collect()
}

fn run_job(exe: &Path, job: &Job) -> anyhow::Result<Outcome> {
    // A fresh run every time: the report describes one uninterrupted run per job.
    let _ = fs::remove_dir_all(&job.dir);
    fs::create_dir_all(&job.dir)?;
    let spec = job.dir.join("spec.toml");
    fs::write(&spec, job.cfg.to_toml_string())?;
    eprintln!("== {} ({} env steps)", job.label, job.cfg.budget_env_steps);
    let started = std::time::Instant::now();
    let log = fs::File::create(job.dir.join("train.log"))?;
    let status = Command::new(exe)
        .args(["train", "--quiet", "--config"])
        .arg(&spec)
        .arg("--out")
        .arg(&job.dir)
        .args(["--threads", "1"])
        .stdout(log.try_clone()?)
        .stderr(log)
        .status()?;
    anyhow::ensure!(
        status.success(),
        "training failed ({status}); see {}",
        job.dir.join("train.log").display()
    );
    let seconds = started.elapsed().as_secs_f64();
    let policy = job.dir.join(POLICY);
    let eval = |layout: &str| -> anyhow::Result<EpisodeSummary> {
        let out = Command::new(exe)
            .arg("eval")
            .arg("--policy")
            .arg(&policy)
            .args(["--layout", layout, "--json", "--episodes"])
            .arg(job.episodes.to_string())
            .arg("--seed")
            .arg(EVAL_SEED.to_string())
            .output()?;
        anyhow::ensure!(
            out.status.success(),
            "evaluation on {layout} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Ok(serde_json::from_slice(&out.stdout)?)
    };
    Ok(Outcome {
        metrics: read_metrics(&job.dir.join(METRICS))?,
        eval: eval("simple")?,
        complex: if job.complex {
            Some(eval("complex")?)
        } else {
            None
        },
        seconds,
    })
}
