//! `coalition export`: a policy file from a checkpoint (of any run, a cancelled one's too),
//! and a policy file as ONNX.

use std::fs;
use std::path::Path;

use anyhow::Context;

use crate::rl::trainer::checkpoint_config;
use crate::rl::{Trainer, onnx, policy};
use crate::threads::{Threads, machine_threads};

/// Writes the policy of the checkpoint at `checkpoint` to `out` — the same file the run
/// exports at that step. The trainer is rebuilt from the config in the checkpoint, so τ_E
/// (whose statistics the observation normaliser mixes in) is recorded again, or read from
/// `dataset` when the run trained on a dataset file; a recording runs on the machine's cores.
pub fn policy_from_checkpoint(
    checkpoint: &Path,
    dataset: Option<&Path>,
    out: &Path,
) -> anyhow::Result<()> {
    let mut cfg = checkpoint_config(checkpoint)
        .with_context(|| format!("reading {}", checkpoint.display()))?;
    if let Some(d) = dataset {
        cfg.dataset.path = Some(d.to_path_buf());
    }
    if let Some(d) = cfg.dataset.path.as_ref().filter(|d| !d.exists()) {
        anyhow::bail!(
            "the run trained on the dataset file {}, which is not here: pass it with --dataset FILE",
            d.display()
        );
    }
    let threads = Threads::new(machine_threads()).map_err(anyhow::Error::msg)?;
    let trainer = Trainer::resume(cfg, checkpoint, &threads)
        .with_context(|| format!("restoring {}", checkpoint.display()))?;
    trainer.export_policy(out)?;
    Ok(())
}

/// Writes the ONNX model of the policy file at `policy_file` to `out`; returns its size.
pub fn onnx_from_policy(policy_file: &Path, out: &Path) -> anyhow::Result<usize> {
    let file = policy::load(policy_file)?;
    let bytes = onnx::policy_to_onnx(&file)?;
    fs::write(out, &bytes).with_context(|| format!("writing {}", out.display()))?;
    Ok(bytes.len())
}
