//! Saving and restoring the complete training state of a [`Trainer`]: weights, AdamW
//! moments, normalisers, DAgger's rows, the RNG and the counters, in one safetensors file
//! whose metadata `state` is a JSON header.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};

use super::Trainer;
use crate::rl::checkpoint;
use crate::rl::config::ExperimentConfig;
use crate::rl::dagger::Relabelled;
use crate::rl::error::TrainError;
use crate::rl::optim::AdamW;
use crate::rl::rng::Rng;

/// Checkpoint format tag.
pub const CHECKPOINT_FORMAT: &str = "coalition-checkpoint/1";

/// The JSON header of a checkpoint.
#[derive(Debug, Serialize, Deserialize)]
struct CheckpointHeader {
    format: String,
    config: ExperimentConfig,
    iteration: u64,
    env_steps: u64,
    episodes: u64,
    rng_state: u64,
    opt_t: u64,
    opt_lr: f64,
    disc_opt_t: Option<u64>,
    obs_count: f64,
    reward_count: f64,
    /// Ring position of DAgger's rows (`bc.dagger_rows` > 0); its rows are tensors.
    #[serde(default)]
    dagger_next: Option<usize>,
    /// The run's shards: gradient shards per minibatch and groups of worlds per rollout
    /// (absent before there were any: one; `gradient_shards` in checkpoints written before
    /// shards also split rollouts).
    #[serde(default, alias = "gradient_shards")]
    shards: Option<usize>,
}

/// The experiment config a checkpoint was written for (to rebuild its trainer).
pub fn checkpoint_config(path: &Path) -> Result<ExperimentConfig, TrainError> {
    let (_, meta) = checkpoint::read(path)?;
    Ok(header(path, &meta)?.config)
}

/// The checkpoint's JSON header, its format checked.
fn header(path: &Path, meta: &HashMap<String, String>) -> Result<CheckpointHeader, TrainError> {
    let header: CheckpointHeader = meta
        .get("state")
        .and_then(|s| serde_json::from_str(s).ok())
        .ok_or_else(|| TrainError::Checkpoint(format!("{}: no `state` header", path.display())))?;
    if header.format != CHECKPOINT_FORMAT {
        return Err(TrainError::Checkpoint(format!(
            "format `{}`, expected `{CHECKPOINT_FORMAT}`",
            header.format
        )));
    }
    Ok(header)
}

impl Trainer {
    /// Saves the complete training state (weights, AdamW moments, normalisers, RNG, counters)
    /// to one safetensors file whose metadata `state` is the JSON header.
    pub fn save_checkpoint(&self, path: &Path) -> Result<(), TrainError> {
        let mut t: Vec<(String, Tensor)> = Vec::new();
        let dev = &Device::Cpu;
        for (k, v) in self.policy.net.named_vars() {
            t.push((format!("policy.{k}"), v.as_tensor().clone()));
        }
        t.push((
            "policy.log_std".into(),
            self.policy.log_std.as_tensor().clone(),
        ));
        for (k, v) in self.critic.named_vars() {
            t.push((format!("critic.{k}"), v.as_tensor().clone()));
        }
        let moments =
            |t: &mut Vec<(String, Tensor)>, pre: &str, o: &AdamW| -> candle_core::Result<()> {
                for (i, (m, v)) in o.m.iter().zip(&o.v).enumerate() {
                    t.push((format!("{pre}.m.{i}"), Tensor::from_slice(m, m.len(), dev)?));
                    t.push((format!("{pre}.v.{i}"), Tensor::from_slice(v, v.len(), dev)?));
                }
                Ok(())
            };
        moments(&mut t, "opt", &self.opt)?;
        if let Some(disc) = &self.disc {
            for (k, v) in disc.net.named_vars() {
                t.push((format!("disc.{k}"), v.as_tensor().clone()));
            }
            moments(&mut t, "disc_opt", &disc.opt)?;
        }
        let f64t = |v: &[f64]| Tensor::from_slice(v, v.len(), dev);
        t.push(("obs_norm.mean".into(), f64t(&self.obs_norm.stats.mean)?));
        t.push(("obs_norm.var".into(), f64t(&self.obs_norm.stats.var)?));
        let rs = &self.reward_scaler;
        t.push(("reward.mean".into(), f64t(&rs.stats.mean)?));
        t.push(("reward.var".into(), f64t(&rs.stats.var)?));
        t.push(("reward.returns".into(), f64t(&rs.returns)?));
        if let Some(dagger) = self.dagger.as_ref().filter(|d| !d.is_empty()) {
            let (o, a) = dagger.rows();
            t.push(("dagger.obs".into(), Tensor::from_slice(o, o.len(), dev)?));
            t.push((
                "dagger.actions".into(),
                Tensor::from_slice(a, a.len(), dev)?,
            ));
        }
        let header = CheckpointHeader {
            format: CHECKPOINT_FORMAT.into(),
            config: self.cfg.clone(),
            iteration: self.iteration,
            env_steps: self.env_steps,
            episodes: self.episodes,
            rng_state: self.rng.state(),
            opt_t: self.opt.t,
            opt_lr: self.opt.lr,
            disc_opt_t: self.disc.as_ref().map(|d| d.opt.t),
            obs_count: self.obs_norm.stats.count,
            reward_count: rs.stats.count,
            dagger_next: self.dagger.as_ref().map(Relabelled::next),
            shards: self.shards,
        };
        let mut meta = HashMap::new();
        meta.insert(
            "state".into(),
            serde_json::to_string(&header).map_err(|e| TrainError::Checkpoint(e.to_string()))?,
        );
        meta.insert("format".into(), CHECKPOINT_FORMAT.into());
        checkpoint::write(path, t, meta)
    }

    /// Restores a state written by [`Trainer::save_checkpoint`] into this trainer (built from
    /// the same config). The budget and the evaluation/checkpoint intervals may differ; any
    /// other difference is refused. Environments are re-seeded on the next iteration.
    pub fn load_checkpoint(&mut self, path: &Path) -> Result<(), TrainError> {
        let (tensors, meta) = checkpoint::read(path)?;
        let header = header(path, &meta)?;
        let comparable = |c: &ExperimentConfig| {
            let mut c = c.clone();
            c.budget_env_steps = 0;
            c.eval_interval = 0;
            c.eval_episodes = 1;
            c.checkpoint_interval = 0;
            c.name = String::new();
            // Where τ_E's file lies (a worker's download directory) is not what it holds.
            c.dataset.path = None;
            c
        };
        if comparable(&header.config) != comparable(&self.cfg) {
            return Err(TrainError::Checkpoint(
                "checkpoint was written for another experiment config".into(),
            ));
        }
        let set = |name: &str, var: &candle_core::Var| -> Result<(), TrainError> {
            let t = checkpoint::take(&tensors, name)?;
            var.set(&t)
                .map_err(|e| TrainError::Checkpoint(format!("`{name}`: {e}")))
        };
        for (k, v) in self.policy.net.named_vars() {
            set(&format!("policy.{k}"), v)?;
        }
        set("policy.log_std", &self.policy.log_std)?;
        for (k, v) in self.critic.named_vars() {
            set(&format!("critic.{k}"), v)?;
        }
        let load_moments = |pre: &str, o: &mut AdamW| -> Result<(), TrainError> {
            for i in 0..o.m.len() {
                o.m[i] = checkpoint::take(&tensors, &format!("{pre}.m.{i}"))?.to_vec1::<f32>()?;
                o.v[i] = checkpoint::take(&tensors, &format!("{pre}.v.{i}"))?.to_vec1::<f32>()?;
            }
            Ok(())
        };
        load_moments("opt", &mut self.opt)?;
        self.opt.t = header.opt_t;
        self.opt.lr = header.opt_lr;
        if let Some(disc) = &mut self.disc {
            for (k, v) in disc.net.named_vars() {
                set(&format!("disc.{k}"), v)?;
            }
            load_moments("disc_opt", &mut disc.opt)?;
            disc.opt.t = header.disc_opt_t.unwrap_or(0);
        }
        let f64v = |name: &str| -> Result<Vec<f64>, TrainError> {
            Ok(checkpoint::take(&tensors, name)?
                .to_dtype(DType::F64)?
                .to_vec1::<f64>()?)
        };
        self.obs_norm.stats.mean = f64v("obs_norm.mean")?;
        self.obs_norm.stats.var = f64v("obs_norm.var")?;
        self.obs_norm.stats.count = header.obs_count;
        self.reward_scaler.stats.mean = f64v("reward.mean")?;
        self.reward_scaler.stats.var = f64v("reward.var")?;
        self.reward_scaler.stats.count = header.reward_count;
        self.reward_scaler.returns = f64v("reward.returns")?;
        // A checkpoint from before shards existed was made with one.
        self.shards = Some(header.shards.unwrap_or(1));
        if let (Some(dagger), Some(next)) = (&mut self.dagger, header.dagger_next)
            && tensors.contains_key("dagger.obs")
        {
            let obs = checkpoint::take(&tensors, "dagger.obs")?.to_vec1::<f32>()?;
            let actions = checkpoint::take(&tensors, "dagger.actions")?.to_vec1::<f32>()?;
            let rows = obs.len() / self.obs_dim;
            if obs.len() != rows * self.obs_dim || actions.len() != rows * self.act_dim {
                return Err(TrainError::Checkpoint(
                    "DAgger rows do not match the observation/action widths".into(),
                ));
            }
            dagger.restore(obs, actions, next);
        }
        self.rng = Rng::from_state(header.rng_state);
        self.iteration = header.iteration;
        self.env_steps = header.env_steps;
        self.episodes = header.episodes;
        self.needs_reset = true;
        Ok(())
    }
}
