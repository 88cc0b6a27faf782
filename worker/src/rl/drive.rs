//! The loop every run goes through, `coalition train` in a directory and a service worker's
//! job alike: iterations until the budget is spent or the caller stops the run, and a call at
//! each of the trainer's checkpoint boundaries before the end. What a caller does around the
//! iterations (files, progress, uploads, cancels) is its [`RunHooks`].

use super::error::TrainError;
use super::metrics::MetricSink;
use super::trainer::{IterationSummary, Trainer};

/// Whether a run goes on after a hook.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Next iteration.
    Continue,
    /// End the run here.
    Stop,
}

/// How [`run`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ended {
    /// `budget_env_steps` reached; the caller saves what a finished run keeps.
    BudgetSpent,
    /// A hook answered [`Flow::Stop`].
    Stopped,
}

/// What a caller does around the iterations of [`run`].
pub trait RunHooks {
    /// Where each iteration's metrics go.
    fn sink(&mut self) -> &mut dyn MetricSink;

    /// Asked before each iteration (a cancel or a lost lease stops the run there).
    fn before_iteration(&mut self) -> Flow {
        Flow::Continue
    }

    /// After each iteration, its metrics recorded in [`sink`](Self::sink).
    fn after_iteration(
        &mut self,
        trainer: &mut Trainer,
        summary: &IterationSummary,
    ) -> Result<Flow, TrainError>;

    /// At a checkpoint boundary before the end of the budget. The trainer re-seeds its
    /// environments there, so a checkpoint saved now resumes on the same curve.
    fn checkpoint(&mut self, trainer: &Trainer) -> Result<Flow, TrainError>;
}

/// Runs `trainer` to its budget (from wherever it stands: fresh or resumed), calling `hooks`.
pub fn run(trainer: &mut Trainer, hooks: &mut dyn RunHooks) -> Result<Ended, TrainError> {
    while !trainer.is_done() {
        if hooks.before_iteration() == Flow::Stop {
            return Ok(Ended::Stopped);
        }
        let summary = trainer.run_iteration(hooks.sink())?;
        if hooks.after_iteration(trainer, &summary)? == Flow::Stop {
            return Ok(Ended::Stopped);
        }
        if summary.checkpoint_due && !trainer.is_done() && hooks.checkpoint(trainer)? == Flow::Stop
        {
            return Ok(Ended::Stopped);
        }
    }
    Ok(Ended::BudgetSpent)
}
