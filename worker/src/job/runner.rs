//! The trainer thread: builds (or resumes) the trainer, runs iterations, and hands metrics,
//! checkpoints and the policy to the async side as [`Event`]s. It checks the stop flags between
//! iterations, so a cancel or a lost lease stops it within one iteration.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering;

use coalition_proto::v1 as pb;
use tokio::sync::mpsc;

use super::Control;
use crate::rl::plot::{PathTrial, path_plot};
use crate::rl::{ExperimentConfig, MetricSink, TrainError, Trainer};
use crate::threads::Threads;

/// What the trainer thread tells the job loop.
#[derive(Debug)]
pub enum Event {
    /// One iteration's metric records.
    Metrics(Vec<pb::MetricPoint>),
    /// A file to upload (then delete).
    Artifact {
        /// Checkpoint or policy.
        kind: pb::ArtifactKind,
        /// The file.
        path: PathBuf,
        /// Env step it was taken at.
        step: u64,
    },
    /// The budget is spent and everything is uploaded.
    Done {
        /// Final env steps.
        env_steps: u64,
    },
    /// Stopped early on a cancel or a lost lease.
    Stopped,
    /// Training failed.
    Failed {
        /// What went wrong.
        error: String,
        /// Whether another attempt could succeed.
        retryable: bool,
    },
}

struct Collect(Vec<pb::MetricPoint>);

impl MetricSink for Collect {
    fn record(&mut self, step: u64, key: &str, value: f64) {
        self.0.push(pb::MetricPoint {
            key: key.to_string(),
            step,
            value,
        });
    }
}

/// Starts the trainer thread.
pub fn spawn(
    cfg: ExperimentConfig,
    resume: Option<PathBuf>,
    dir: PathBuf,
    threads: Threads,
    control: Arc<Control>,
    tx: mpsc::Sender<Event>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let ev = match train(cfg, resume.as_deref(), &dir, threads, &control, &tx) {
            Ok(ev) => ev,
            Err(e) => Event::Failed {
                retryable: matches!(e, TrainError::Io { .. }),
                error: e.to_string(),
            },
        };
        let _ = tx.blocking_send(ev);
    })
}

/// Builds the trainer for `cfg` (τ_E from `dataset.path` or recorded in-process), resumed
/// from `checkpoint` when given.
fn build(cfg: ExperimentConfig, checkpoint: Option<&Path>) -> Result<Trainer, TrainError> {
    match checkpoint {
        Some(path) => Trainer::resume(cfg, path),
        None => Trainer::new(cfg, None),
    }
}

/// One recorded deterministic episode on the evaluation world, drawn top-down (the
/// dashboard's "latest evaluation path" plot). Seeded from the spec, so a resumed run draws
/// the same picture; it touches neither the training world nor the normaliser.
fn eval_plot(trainer: &mut Trainer) -> Result<String, TrainError> {
    let seed = trainer.config().seed ^ 0x5eed_e7a1;
    let rep = trainer.evaluate(1, seed, true)?;
    let trials: Vec<PathTrial> = rep
        .episodes
        .iter()
        .map(|e| PathTrial {
            points: e.trajectory.clone().unwrap_or_default(),
            targets: e.targets.clone(),
            success: e.success,
        })
        .collect();
    let ok = trials.iter().filter(|t| t.success).count();
    let title = format!(
        "evaluation at {} env steps: {ok}/{} reached all targets",
        trainer.env_steps(),
        trials.len()
    );
    Ok(path_plot(&title, &trials))
}

fn train(
    cfg: ExperimentConfig,
    resume: Option<&Path>,
    dir: &Path,
    threads: Threads,
    control: &Control,
    tx: &mpsc::Sender<Event>,
) -> Result<Event, TrainError> {
    let mut trainer = build(cfg, resume)?;
    trainer.set_threads(threads);
    let send = |ev: Event| tx.blocking_send(ev).is_ok();
    let mut saved_at = trainer.iteration();
    while !trainer.is_done() {
        if control.stop() {
            return Ok(Event::Stopped);
        }
        let mut sink = Collect(Vec::new());
        let summary = trainer.run_iteration(&mut sink)?;
        control
            .env_steps
            .store(trainer.env_steps(), Ordering::SeqCst);
        if !send(Event::Metrics(sink.0)) {
            return Ok(Event::Stopped);
        }
        if summary.eval.is_some() {
            let path = dir.join(format!("eval-{}.svg", trainer.iteration()));
            std::fs::write(&path, eval_plot(&mut trainer)?).map_err(|source| TrainError::Io {
                path: path.display().to_string(),
                source,
            })?;
            let step = trainer.env_steps();
            if !send(Event::Artifact {
                kind: pb::ArtifactKind::EvalPlot,
                path,
                step,
            }) {
                return Ok(Event::Stopped);
            }
        }
        // The trainer re-seeds at its checkpoint boundaries; saving exactly there lets a
        // resumed run continue the same curve.
        if summary.checkpoint_due && !trainer.is_done() {
            let path = dir.join(format!("ckpt-{}.safetensors", trainer.iteration()));
            trainer.save_checkpoint(&path)?;
            saved_at = trainer.iteration();
            let step = trainer.env_steps();
            if !send(Event::Artifact {
                kind: pb::ArtifactKind::Checkpoint,
                path,
                step,
            }) {
                return Ok(Event::Stopped);
            }
        }
    }
    let step = trainer.env_steps();
    if saved_at != trainer.iteration() || resume.is_none() {
        let path = dir.join("final.safetensors");
        trainer.save_checkpoint(&path)?;
        if !send(Event::Artifact {
            kind: pb::ArtifactKind::Checkpoint,
            path,
            step,
        }) {
            return Ok(Event::Stopped);
        }
    }
    let path = dir.join("policy.safetensors");
    trainer.export_policy(&path)?;
    if !send(Event::Artifact {
        kind: pb::ArtifactKind::Policy,
        path,
        step,
    }) {
        return Ok(Event::Stopped);
    }
    Ok(Event::Done { env_steps: step })
}
