//! The Gaussian policy network and its export: a safetensors file that Python's
//! `safetensors` / PyTorch loads with no project code.
//!
//! Exported policy file (`format = "coalition-policy/1"` in the metadata):
//! * tensors `policy.{i}.weight` `[out, in]` and `policy.{i}.bias` `[out]` (PyTorch
//!   `nn.Linear` layout, `i = 0..=layers`), `policy.log_std` `[act_dim]`, and the observation
//!   normaliser `obs_norm.mean`, `obs_norm.var` `[obs_dim]`, all f32;
//! * metadata: `obs_dim`, `act_dim`, `hidden` (JSON list of widths), `activation` (`tanh`),
//!   `obs_clip`, `obs_normalization` and `action` (the formulas, in words), `env_config` (the
//!   simulator config JSON, so the observation layout can be rebuilt), `algorithm`,
//!   `env_steps`.
//!
//! The deterministic action is `clip(π(clip((o − mean)/sqrt(var + 1e-8), −c, c)), −1, 1)` with
//! `tanh` after every hidden layer and none after the last.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};

use super::checkpoint;
use super::error::TrainError;
use super::gaussian;
use super::nn::Mlp;
use super::normalizer::{NORM_EPS, ObsNormalizer};
use super::rng::Rng;
use crate::sim::SimConfig;

/// Format tag of exported policies.
pub const POLICY_FORMAT: &str = "coalition-policy/1";

/// Mean network μ(o) plus a state-independent log-std.
#[derive(Debug)]
pub struct Policy {
    /// μ: normalised observation → action mean (unbounded).
    pub net: Mlp,
    /// ln σ per action component.
    pub log_std: Var,
}

impl Policy {
    /// A new policy: orthogonal init with output gain 0.01 (CleanRL), log-std `init_log_std`.
    pub fn new(
        obs_dim: usize,
        hidden: &[usize],
        act_dim: usize,
        init_log_std: f64,
        rng: &mut Rng,
    ) -> candle_core::Result<Self> {
        Ok(Self {
            net: Mlp::new(obs_dim, hidden, act_dim, 0.01, rng)?,
            log_std: Var::from_tensor(&Tensor::full(init_log_std as f32, act_dim, &Device::Cpu)?)?,
        })
    }

    /// All trainable variables (network, then log-std).
    pub fn vars(&self) -> Vec<&Var> {
        let mut v = self.net.vars();
        v.push(&self.log_std);
        v
    }

    /// Action means for `n` normalised observations (row-major).
    pub fn means(&self, obs_norm: &[f32], n: usize) -> candle_core::Result<Vec<f32>> {
        let x = Tensor::from_slice(obs_norm, (n, self.net.in_dim()), &Device::Cpu)?;
        self.net.forward(&x)?.flatten_all()?.to_vec1::<f32>()
    }

    /// Deterministic bounded actions `clip(μ)` for `n` normalised observations.
    pub fn act_deterministic(&self, obs_norm: &[f32], n: usize) -> candle_core::Result<Vec<f32>> {
        Ok(self
            .means(obs_norm, n)?
            .into_iter()
            .map(gaussian::bound)
            .collect())
    }
}

/// A policy read back from an exported file.
#[derive(Debug)]
pub struct PolicyFile {
    /// The network.
    pub policy: Policy,
    /// Its observation normaliser.
    pub obs_norm: ObsNormalizer,
    /// The simulator config it was trained on.
    pub env: SimConfig,
    /// All metadata strings.
    pub metadata: HashMap<String, String>,
}

/// Writes `policy` and `obs_norm` to `path` in the format of the module doc; `extra` metadata
/// entries (e.g. `algorithm`, `env_steps`) are added.
pub fn export(
    path: &Path,
    policy: &Policy,
    obs_norm: &ObsNormalizer,
    env: &SimConfig,
    extra: &[(&str, String)],
) -> Result<(), TrainError> {
    let mut tensors = Vec::new();
    for (i, l) in policy.net.layers().iter().enumerate() {
        tensors.push((
            format!("policy.{i}.weight"),
            l.w.as_tensor().t()?.contiguous()?,
        ));
        tensors.push((format!("policy.{i}.bias"), l.b.as_tensor().clone()));
    }
    tensors.push(("policy.log_std".into(), policy.log_std.as_tensor().clone()));
    let f32v = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    // The statistics `normalize` applies (anchor mixed in, variance floored), so that the
    // file's one formula reproduces the trainer's inputs.
    let (mean, var) = obs_norm.effective();
    let d = mean.len();
    tensors.push((
        "obs_norm.mean".into(),
        Tensor::from_vec(f32v(&mean), d, &Device::Cpu)?,
    ));
    tensors.push((
        "obs_norm.var".into(),
        Tensor::from_vec(f32v(&var), d, &Device::Cpu)?,
    ));
    let mut meta = HashMap::new();
    meta.insert("format".into(), POLICY_FORMAT.into());
    meta.insert("obs_dim".into(), policy.net.in_dim().to_string());
    meta.insert("act_dim".into(), policy.net.out_dim().to_string());
    meta.insert(
        "hidden".into(),
        serde_json::to_string(policy.net.hidden()).unwrap_or_default(),
    );
    meta.insert("activation".into(), "tanh".into());
    meta.insert("obs_clip".into(), obs_norm.clip.to_string());
    meta.insert(
        "obs_normalization".into(),
        format!(
            "x = clip((obs - obs_norm.mean) / sqrt(obs_norm.var + {NORM_EPS:e}), -obs_clip, obs_clip)"
        ),
    );
    meta.insert(
        "action".into(),
        "mean = MLP(x); deterministic action = clip(mean, -1, 1); stochastic: clip(mean + exp(log_std) * N(0, 1), -1, 1)".into(),
    );
    meta.insert(
        "env_config".into(),
        serde_json::to_string(env).unwrap_or_default(),
    );
    for (k, v) in extra {
        meta.insert((*k).to_string(), v.clone());
    }
    checkpoint::write(path, tensors, meta)
}

/// Reads a file written by [`export`]; refuses other formats.
pub fn load(path: &Path) -> Result<PolicyFile, TrainError> {
    let (tensors, metadata) = checkpoint::read(path)?;
    let bad = |m: &str| TrainError::Checkpoint(format!("{}: {m}", path.display()));
    if metadata.get("format").map(String::as_str) != Some(POLICY_FORMAT) {
        return Err(bad("not a coalition policy file (metadata `format`)"));
    }
    let num = |k: &str| -> Result<usize, TrainError> {
        metadata
            .get(k)
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| bad(&format!("metadata `{k}` missing or not a number")))
    };
    let (obs_dim, act_dim) = (num("obs_dim")?, num("act_dim")?);
    let hidden: Vec<usize> = metadata
        .get("hidden")
        .and_then(|h| serde_json::from_str(h).ok())
        .ok_or_else(|| bad("metadata `hidden` missing"))?;
    let env: SimConfig = metadata
        .get("env_config")
        .and_then(|h| serde_json::from_str(h).ok())
        .ok_or_else(|| bad("metadata `env_config` missing"))?;
    let obs_clip: f64 = metadata
        .get("obs_clip")
        .and_then(|v| v.parse().ok())
        .unwrap_or(10.0);
    let mut rng = Rng::new(0);
    let policy = Policy::new(obs_dim, &hidden, act_dim, 0.0, &mut rng)?;
    for (i, l) in policy.net.layers().iter().enumerate() {
        let w = checkpoint::take(&tensors, &format!("policy.{i}.weight"))?;
        l.w.set(&w.t()?.contiguous()?.to_dtype(DType::F32)?)
            .map_err(|e| bad(&format!("policy.{i}.weight: {e}")))?;
        let b = checkpoint::take(&tensors, &format!("policy.{i}.bias"))?;
        l.b.set(&b.to_dtype(DType::F32)?)
            .map_err(|e| bad(&format!("policy.{i}.bias: {e}")))?;
    }
    policy
        .log_std
        .set(&checkpoint::take(&tensors, "policy.log_std")?)
        .map_err(|e| bad(&format!("policy.log_std: {e}")))?;
    let mut obs_norm = ObsNormalizer::new(obs_dim, obs_clip);
    let v64 = |t: Tensor| -> Result<Vec<f64>, TrainError> {
        Ok(t.to_dtype(DType::F64)?.to_vec1::<f64>()?)
    };
    obs_norm.stats.mean = v64(checkpoint::take(&tensors, "obs_norm.mean")?)?;
    obs_norm.stats.var = v64(checkpoint::take(&tensors, "obs_norm.var")?)?;
    if obs_norm.stats.mean.len() != obs_dim || obs_norm.stats.var.len() != obs_dim {
        return Err(bad("obs_norm size differs from obs_dim"));
    }
    Ok(PolicyFile {
        policy,
        obs_norm,
        env,
        metadata,
    })
}
