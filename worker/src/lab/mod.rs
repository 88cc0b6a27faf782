//! Local experiments, no server: train a spec into a directory, evaluate, plot and export
//! what it produced, reproduce the paper's comparison, benchmark the trainer. The `coalition`
//! CLI's `train`, `eval`, `plot`, `export`, `reproduce` and `bench train` are thin calls into
//! this module.
//!
//! A training directory holds [`SPEC`], [`METRICS`], [`CHECKPOINT`], [`POLICY`] and, after a
//! final evaluation, [`EVAL_JSON`].

pub mod bench;
mod demos;
mod eval;
mod export;
mod figures;
mod host;
mod metrics_file;
pub mod reproduce;
mod train;

pub use demos::{DATASET_FILE, record_dir, render_file, summary_table};
pub use eval::{
    PathTestCounts, eval_policy, eval_text, path_test_svg, path_test_trials, paths_svg,
};
pub use export::{onnx_from_policy, policy_from_checkpoint};
pub use figures::plot_dir;
pub use metrics_file::{Metrics, read_metrics, smooth};
pub use train::{TrainOutcome, TrainProgress, train_dir};

/// The spec the directory was trained from.
pub const SPEC: &str = "spec.toml";
/// The complete training state, for resuming.
pub const CHECKPOINT: &str = "checkpoint.safetensors";
/// The exported policy.
pub const POLICY: &str = "policy.safetensors";
/// One JSON record per metric.
pub const METRICS: &str = "metrics.jsonl";
/// The final deterministic evaluation.
pub const EVAL_JSON: &str = "eval.json";
