//! The trainer thread: builds (or resumes) the trainer, runs iterations, and hands metrics,
//! checkpoints and the policy to the async side as [`Event`]s. It checks the stop flags between
//! iterations, so a cancel or a lost lease stops it within one iteration.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::Ordering;

use coalition_proto::v1 as pb;
use tokio::sync::mpsc;

use super::Control;
use crate::interrupt;
use crate::rl::drive::{self, Ended, Flow, RunHooks};
use crate::rl::{ExperimentConfig, IterationSummary, MetricSink, TrainError, Trainer};
use crate::sim::Warehouse;
use crate::sim::render::render_svg;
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
        // Long work inside one call (τ_E, network init, the BC warm start) polls the same
        // flags as the loop between iterations, so a cancel is honoured within a heartbeat.
        let flags = control.clone();
        let probe: interrupt::Probe = Arc::new(move || flags.stop());
        let run = || train(cfg, resume.as_deref(), &dir, threads, &control, &tx);
        let ev = match interrupt::scoped(Some(probe), run) {
            Ok(ev) => ev,
            // Whatever broke off the work once a stop was asked, the run stopped on it.
            Err(_) if control.stop() => Event::Stopped,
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
fn build(
    cfg: ExperimentConfig,
    checkpoint: Option<&Path>,
    threads: &Threads,
) -> Result<Trainer, TrainError> {
    match checkpoint {
        Some(path) => Trainer::resume(cfg, path, threads),
        None => Trainer::new(cfg, None, threads),
    }
}

/// One recorded deterministic episode on the evaluation world, drawn top-down (the
/// dashboard's "latest evaluation path" plot). Seeded from the spec, so a resumed run draws
/// the same picture; it touches neither the training world nor the normaliser.
fn eval_plot(trainer: &mut Trainer) -> Result<String, TrainError> {
    let seed = trainer.config().seed ^ 0x5eed_e7a1;
    let rep = trainer.evaluate(1, seed, true)?;
    let layout = trainer.config().env.layout;
    let trajectories: Vec<_> = rep
        .episodes
        .iter()
        .filter_map(|e| crate::rl::sim_env::trajectory(e, layout))
        .collect();
    let ok = rep.episodes.iter().filter(|e| e.success).count();
    let title = format!(
        "evaluation at {} env steps: {ok}/{} reached all targets",
        trainer.env_steps(),
        rep.episodes.len()
    );
    Ok(render_svg(&Warehouse::new(layout), &trajectories, &title))
}

/// The job's side of [`drive::run`]: metrics and files become [`Event`]s for the async side;
/// a cancel, a lost lease or a closed channel stops the run.
struct JobHooks<'a> {
    dir: &'a Path,
    control: &'a Control,
    tx: &'a mpsc::Sender<Event>,
    sink: Collect,
    /// The iteration of the last checkpoint sent.
    saved_at: u64,
}

impl JobHooks<'_> {
    fn send(&self, ev: Event) -> Flow {
        if self.tx.blocking_send(ev).is_ok() {
            Flow::Continue
        } else {
            Flow::Stop
        }
    }
}

fn io_error(path: &Path, source: std::io::Error) -> TrainError {
    TrainError::Io {
        path: path.display().to_string(),
        source,
    }
}

impl RunHooks for JobHooks<'_> {
    fn sink(&mut self) -> &mut dyn MetricSink {
        &mut self.sink
    }

    fn before_iteration(&mut self) -> Flow {
        if self.control.stop() {
            Flow::Stop
        } else {
            Flow::Continue
        }
    }

    fn after_iteration(
        &mut self,
        trainer: &mut Trainer,
        summary: &IterationSummary,
    ) -> Result<Flow, TrainError> {
        self.control
            .env_steps
            .store(trainer.env_steps(), Ordering::SeqCst);
        let points = std::mem::take(&mut self.sink.0);
        if self.send(Event::Metrics(points)) == Flow::Stop {
            return Ok(Flow::Stop);
        }
        if summary.eval.is_none() {
            return Ok(Flow::Continue);
        }
        let path = self.dir.join(format!("eval-{}.svg", trainer.iteration()));
        std::fs::write(&path, eval_plot(trainer)?).map_err(|e| io_error(&path, e))?;
        let step = trainer.env_steps();
        Ok(self.send(Event::Artifact {
            kind: pb::ArtifactKind::EvalPlot,
            path,
            step,
        }))
    }

    fn checkpoint(&mut self, trainer: &Trainer) -> Result<Flow, TrainError> {
        let path = self
            .dir
            .join(format!("ckpt-{}.safetensors", trainer.iteration()));
        trainer.save_checkpoint(&path)?;
        self.saved_at = trainer.iteration();
        let step = trainer.env_steps();
        Ok(self.send(Event::Artifact {
            kind: pb::ArtifactKind::Checkpoint,
            path,
            step,
        }))
    }
}

fn train(
    cfg: ExperimentConfig,
    resume: Option<&Path>,
    dir: &Path,
    threads: Threads,
    control: &Control,
    tx: &mpsc::Sender<Event>,
) -> Result<Event, TrainError> {
    let mut trainer = build(cfg, resume, &threads)?;
    let mut hooks = JobHooks {
        dir,
        control,
        tx,
        sink: Collect(Vec::new()),
        saved_at: trainer.iteration(),
    };
    if drive::run(&mut trainer, &mut hooks)? == Ended::Stopped {
        return Ok(Event::Stopped);
    }
    let step = trainer.env_steps();
    if hooks.saved_at != trainer.iteration() || resume.is_none() {
        let path = dir.join("final.safetensors");
        trainer.save_checkpoint(&path)?;
        let ev = Event::Artifact {
            kind: pb::ArtifactKind::Checkpoint,
            path,
            step,
        };
        if hooks.send(ev) == Flow::Stop {
            return Ok(Event::Stopped);
        }
    }
    let path = dir.join("policy.safetensors");
    trainer.export_policy(&path)?;
    let ev = Event::Artifact {
        kind: pb::ArtifactKind::Policy,
        path,
        step,
    };
    if hooks.send(ev) == Flow::Stop {
        return Ok(Event::Stopped);
    }
    Ok(Event::Done { env_steps: step })
}
