//! Where τ_E comes from: the dataset file named in the spec, or the default τ_E recorded
//! in-process with the scripted demonstrator — converted to the trainer's [`ExpertData`].

use super::config::{DemoSource, ExperimentConfig};
use super::error::TrainError;
use super::trainer::ExpertData;
use crate::demo::{Dataset, RecordConfig};
use crate::sim::{ObsLayout, Scenario, SimConfig};
use crate::threads::Threads;

/// The simulator config τ_E is recorded with for an experiment on `env`: the same layout,
/// sensors, agents and rewards, one coalition (the demonstrator drives one), and at least the
/// default episode length so that the scripted routes fit.
pub fn recording_config(env: &SimConfig) -> SimConfig {
    SimConfig {
        coalitions: 1,
        max_steps: env.max_steps.max(SimConfig::default().max_steps),
        record_trajectory: false,
        ..env.clone()
    }
}

/// Records τ_E for `cfg` with the scripted demonstrator (DESIGN.md §3), episodes side by side
/// on `threads` (the same dataset on any number).
pub fn record_for(cfg: &ExperimentConfig, threads: &Threads) -> Result<Dataset, TrainError> {
    crate::demo::record(
        &RecordConfig {
            episodes_per_scenario: cfg.dataset.episodes_per_scenario,
            seed: cfg.dataset.seed,
            scenarios: match cfg.dataset.record {
                DemoSource::Fig4 => Scenario::ALL.to_vec(),
                DemoSource::Task => Vec::new(),
            },
            sim: recording_config(&cfg.env),
            ..RecordConfig::default()
        },
        threads,
    )
    .map_err(|e| TrainError::Dataset(e.to_string()))
}

/// The (o, a) rows of a dataset, checked against the observation layout of `env`.
pub fn from_dataset(ds: &Dataset, env: &SimConfig) -> Result<ExpertData, TrainError> {
    let want = ObsLayout::from_config(env);
    if ds.obs_layout() != want {
        return Err(TrainError::Dataset(format!(
            "dataset observation layout {:?} differs from the experiment's {:?}",
            ds.obs_layout(),
            want
        )));
    }
    ExpertData::new(
        ds.observations().to_vec(),
        ds.actions().to_vec(),
        ds.obs_dim(),
        ds.act_dim(),
    )
}

/// τ_E for `cfg` (the spec's `dataset.path`, else recorded in-process), or `None` when the
/// algorithm needs none (PPO); a recording runs on `threads`.
pub fn load_expert(
    cfg: &ExperimentConfig,
    threads: &Threads,
) -> Result<Option<ExpertData>, TrainError> {
    if !cfg.algorithm.needs_dataset() {
        return Ok(None);
    }
    let ds = match &cfg.dataset.path {
        Some(p) => Dataset::load(p, &ObsLayout::from_config(&cfg.env))
            .map_err(|e| TrainError::Dataset(format!("{}: {e}", p.display())))?,
        None => record_for(cfg, threads)?,
    };
    from_dataset(&ds, &cfg.env).map(Some)
}
