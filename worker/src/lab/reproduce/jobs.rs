//! The reproduction's runs: each one a `coalition train` and `coalition eval` child process,
//! several side by side; a finished run's outcome is kept in its directory so that an
//! interrupted reproduction can go on from the runs it finished (`--resume`).

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use crate::lab::{CHECKPOINT, METRICS, Metrics, POLICY, SPEC, read_metrics};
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
    /// Finished, or begun and checkpointed, by an earlier `coalition reproduce` and taken
    /// over by `--resume` (`seconds` is then the earlier invocation's figure, or for a run
    /// continued from its checkpoint only the training time after the resume).
    pub(super) reused: bool,
}

/// A finished run's evaluations, `outcome.json` in its directory: written last, so that its
/// presence means the run trained and evaluated to the end.
#[derive(serde::Serialize, serde::Deserialize)]
struct Finished {
    eval: EpisodeSummary,
    complex: Option<EpisodeSummary>,
    seconds: f64,
}

const OUTCOME: &str = "outcome.json";

impl Outcome {
    /// Mean over the last 20 % of iterations of a training metric (NaN when never logged).
    pub(super) fn tail(&self, key: &str) -> f64 {
        last_mean(&self.metrics, key, 0.2).map_or(f64::NAN, |v| v.0)
    }
}

/// Runs `jobs`, `processes` at a time, each as `coalition train` and `coalition eval` child
/// processes on one compute thread: whole runs side by side use the cores better than one
/// run's gradient shards, and one failure names its run. With `resume`, a job whose directory
/// holds a finished run of the same spec is read back instead of run again. Outcomes in the
/// order of `jobs`.
pub(super) fn run_jobs(
    exe: &Path,
    jobs: &[Job],
    processes: usize,
    resume: bool,
) -> anyhow::Result<Vec<Outcome>> {
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<anyhow::Result<Outcome>>>> =
        Mutex::new(jobs.iter().map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..processes.max(1) {
            s.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::SeqCst);
                    let Some(job) = jobs.get(k) else { break };
                    let r = match resume.then(|| finished(job)).flatten() {
                        Some(done) => Ok(done),
                        None => run_job(exe, job, resume),
                    };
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

/// Whether `dir` holds a run of `cfg`: the same spec, but for `checkpoint_interval`, which
/// changes what is saved, not what is learned (a resumed run continues the same curve,
/// `worker/tests/rl/checkpoint.rs`).
fn same_spec(dir: &Path, cfg: &ExperimentConfig) -> bool {
    let Some(mut stored) = fs::read_to_string(dir.join(SPEC))
        .ok()
        .and_then(|t| ExperimentConfig::from_toml_str(&t).ok())
    else {
        return false;
    };
    stored.checkpoint_interval = cfg.checkpoint_interval;
    stored.to_toml_string() == cfg.to_toml_string()
}

/// The outcome of `job` when its directory holds a finished run of its spec.
fn finished(job: &Job) -> Option<Outcome> {
    if !same_spec(&job.dir, &job.cfg) {
        return None;
    }
    let f: Finished = serde_json::from_slice(&fs::read(job.dir.join(OUTCOME)).ok()?).ok()?;
    let metrics = read_metrics(&job.dir.join(METRICS)).ok()?;
    eprintln!("== {} (finished earlier, reused)", job.label);
    Some(Outcome {
        metrics,
        eval: f.eval,
        complex: f.complex,
        seconds: f.seconds,
        reused: true,
    })
}

/// Trains and evaluates `job`. With `resume`, a run of its spec cut off half-way goes on from
/// its last checkpoint (`coalition train` resumes a directory that holds one); otherwise, and
/// for any other spec, the directory starts empty.
fn run_job(exe: &Path, job: &Job, resume: bool) -> anyhow::Result<Outcome> {
    let go_on = resume && same_spec(&job.dir, &job.cfg);
    if !go_on {
        let _ = fs::remove_dir_all(&job.dir);
    }
    fs::create_dir_all(&job.dir)?;
    let spec = job.dir.join(SPEC);
    fs::write(&spec, job.cfg.to_toml_string())?;
    let continued = go_on && job.dir.join(CHECKPOINT).exists();
    eprintln!(
        "== {} ({} env steps{})",
        job.label,
        job.cfg.budget_env_steps,
        if continued {
            ", resumed from its checkpoint"
        } else {
            ""
        }
    );
    let started = std::time::Instant::now();
    let log = fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(job.dir.join("train.log"))?;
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
    let done = Finished {
        eval: eval("simple")?,
        complex: if job.complex {
            Some(eval("complex")?)
        } else {
            None
        },
        seconds,
    };
    let tmp = job.dir.join(format!("{OUTCOME}.tmp"));
    fs::write(&tmp, serde_json::to_vec_pretty(&done)?)?;
    fs::rename(&tmp, job.dir.join(OUTCOME))?;
    Ok(Outcome {
        metrics: read_metrics(&job.dir.join(METRICS))?,
        eval: done.eval,
        complex: done.complex,
        seconds,
        reused: continued,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn job(dir: &Path) -> Job {
        Job {
            label: "test".into(),
            cfg: super::super::comparison_config(true),
            dir: dir.to_path_buf(),
            episodes: 1,
            complex: false,
        }
    }

    /// Writes what a finished run leaves behind.
    fn finish(job: &Job) {
        fs::create_dir_all(&job.dir).unwrap();
        fs::write(job.dir.join(SPEC), job.cfg.to_toml_string()).unwrap();
        fs::write(
            job.dir.join(METRICS),
            "{\"step\":10,\"key\":\"eval/completion_rate\",\"value\":0.5}\n",
        )
        .unwrap();
        let done = Finished {
            eval: EpisodeSummary {
                completion_rate: 0.75,
                ..Default::default()
            },
            complex: None,
            seconds: 12.0,
        };
        fs::write(job.dir.join(OUTCOME), serde_json::to_vec(&done).unwrap()).unwrap();
    }

    #[test]
    fn a_finished_run_of_the_same_spec_is_read_back() {
        let tmp = tempfile::tempdir().unwrap();
        let j = job(tmp.path());
        finish(&j);
        let o = finished(&j).expect("finished run is reused");
        assert!(o.reused);
        assert_eq!(o.eval.completion_rate, 0.75);
        assert_eq!(o.seconds, 12.0);
        assert_eq!(o.metrics["eval/completion_rate"], vec![(10.0, 0.5)]);
    }

    #[test]
    fn a_run_of_another_spec_or_without_its_outcome_is_trained_again() {
        let tmp = tempfile::tempdir().unwrap();
        let mut j = job(tmp.path());
        finish(&j);
        j.cfg.seed += 1;
        assert!(finished(&j).is_none(), "another spec");
        j.cfg.seed -= 1;
        j.cfg.checkpoint_interval += 7;
        assert!(
            finished(&j).is_some(),
            "the checkpoint interval changes no result"
        );
        fs::remove_file(j.dir.join(OUTCOME)).unwrap();
        assert!(finished(&j).is_none(), "cut off before its evaluations");
    }
}
