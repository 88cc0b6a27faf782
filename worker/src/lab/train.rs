//! `coalition train`: one experiment trained into a directory — `spec.toml`, `metrics.jsonl`,
//! checkpoints at the spec's boundaries, `policy.safetensors` and `eval.json` at the end — and
//! resumed from that directory's checkpoint when it holds one.
//!
//! The run loop is `rl::drive::run`, the one the service's worker runs (`job/runner.rs`); this
//! module supplies only the directory's side of it ([`DirHooks`]).

use std::fs;
use std::io::{BufRead, Write};
use std::path::Path;

use anyhow::Context;

use crate::rl::{self, EpisodeSummary, ExperimentConfig, JsonlSink, MetricSink, Trainer, keys};
use crate::threads::Threads;

use super::{CHECKPOINT, EVAL_JSON, METRICS, POLICY, SPEC};

/// What a finished local run produced.
#[derive(Debug)]
pub struct TrainOutcome {
    /// Env steps trained.
    pub env_steps: u64,
    /// Final evaluation.
    pub eval: Option<EpisodeSummary>,
}

/// What a caller shows of a run while it trains (a progress bar, log lines, nothing).
pub trait TrainProgress {
    /// The run resumes from `checkpoint`, saved after `iteration` at `env_steps`.
    fn resumed(&mut self, checkpoint: &Path, iteration: u64, env_steps: u64) {
        let _ = (checkpoint, iteration, env_steps);
    }
    /// The run starts at `env_steps` (non-zero after a resume).
    fn started(&mut self, env_steps: u64);
    /// An iteration ended; `completion` and `ret` are the latest training figures, if any.
    fn iteration(&mut self, s: &rl::IterationSummary, completion: Option<f64>, ret: Option<f64>);
    /// The run ended.
    fn finished(&mut self) {}
}

/// Trains `cfg` into `dir` (resuming from its checkpoint if present), saving checkpoints at
/// the config's boundaries and the policy at the end.
pub fn train_dir(
    cfg: &ExperimentConfig,
    dir: &Path,
    threads: &Threads,
    progress: &mut dyn TrainProgress,
) -> anyhow::Result<TrainOutcome> {
    fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut trainer = Trainer::new(cfg.clone(), None, threads)?;
    let ck = dir.join(CHECKPOINT);
    let metrics_path = dir.join(METRICS);
    if ck.exists() {
        trainer
            .load_checkpoint(&ck)
            .with_context(|| format!("resuming from {}", ck.display()))?;
        truncate_metrics(&metrics_path, trainer.env_steps())?;
        progress.resumed(&ck, trainer.iteration(), trainer.env_steps());
    } else if metrics_path.exists() {
        fs::remove_file(&metrics_path)?;
    }
    fs::write(dir.join(SPEC), cfg.to_toml_string())?;
    let file = fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&metrics_path)?;
    progress.started(trainer.env_steps());
    let mut hooks = DirHooks {
        sink: TeeSink {
            file: JsonlSink::new(std::io::BufWriter::new(file)),
            completion: None,
            ret: None,
        },
        progress,
        dir,
    };
    rl::drive::run(&mut trainer, &mut hooks)?;
    let DirHooks {
        mut sink, progress, ..
    } = hooks;
    progress.finished();
    sink.file.flush();
    trainer.save_checkpoint(&ck)?;
    trainer.export_policy(&dir.join(POLICY))?;
    let eval = trainer.last_eval().map(|e| e.summary.clone());
    if let Some(e) = &eval {
        fs::write(dir.join(EVAL_JSON), serde_json::to_string_pretty(e)?)?;
    }
    Ok(TrainOutcome {
        env_steps: trainer.env_steps(),
        eval,
    })
}

/// Keeps only the records at or before `step` (after a resume, the curve continues from the
/// checkpoint; records the interrupted run wrote after it are dropped).
fn truncate_metrics(path: &Path, step: u64) -> anyhow::Result<()> {
    if !path.exists() {
        return Ok(());
    }
    let f = fs::File::open(path)?;
    let mut keep = String::new();
    for line in std::io::BufReader::new(f).lines() {
        let line = line?;
        let v: serde_json::Value = match serde_json::from_str(&line) {
            Ok(v) => v,
            Err(_) => continue,
        };
        if v["step"].as_u64().is_some_and(|s| s <= step) {
            keep.push_str(&line);
            keep.push('\n');
        }
    }
    fs::write(path, keep)?;
    Ok(())
}

/// Forwards records to a JSONL file and remembers the latest training figures for the caller's
/// progress display.
struct TeeSink<W: Write> {
    file: JsonlSink<W>,
    completion: Option<f64>,
    ret: Option<f64>,
}

impl<W: Write + Send> MetricSink for TeeSink<W> {
    fn record(&mut self, step: u64, key: &str, value: f64) {
        self.file.record(step, key, value);
        if key == keys::COMPLETION_RATE {
            self.completion = Some(value);
        } else if key == keys::EPISODIC_RETURN {
            self.ret = Some(value);
        }
    }
}

/// The directory's side of the run loop: the metrics file, the caller's progress and, at each
/// checkpoint boundary, the checkpoint and the policy.
struct DirHooks<'a, W: Write> {
    sink: TeeSink<W>,
    progress: &'a mut dyn TrainProgress,
    dir: &'a Path,
}

impl<W: Write + Send> rl::drive::RunHooks for DirHooks<'_, W> {
    fn sink(&mut self) -> &mut dyn rl::MetricSink {
        &mut self.sink
    }

    fn after_iteration(
        &mut self,
        _trainer: &mut Trainer,
        s: &rl::IterationSummary,
    ) -> Result<rl::drive::Flow, rl::TrainError> {
        self.progress
            .iteration(s, self.sink.completion, self.sink.ret);
        Ok(rl::drive::Flow::Continue)
    }

    fn checkpoint(&mut self, trainer: &Trainer) -> Result<rl::drive::Flow, rl::TrainError> {
        self.sink.file.flush();
        trainer.save_checkpoint(&self.dir.join(CHECKPOINT))?;
        trainer.export_policy(&self.dir.join(POLICY))?;
        Ok(rl::drive::Flow::Continue)
    }
}
