//! Trainer benchmarks (`coalition bench train`): one PPO minibatch update at the paper's
//! sizes, through the same code path as training ([`super::ppo::update_sharded`], cut into
//! pieces as a run on these threads cuts it).

use std::time::Instant;

use candle_core::{Device, Tensor};

use super::config::PpoConfig;
use super::nn::Mlp;
use super::optim::AdamW;
use super::policy::Policy;
use super::ppo::{self, Minibatch};
use super::rng::Rng;
use crate::threads::Threads;

/// Result of [`ppo_update`].
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct UpdateBench {
    /// Observation width.
    pub obs: usize,
    /// Minibatch rows.
    pub batch: usize,
    /// Hidden width (3 layers each for policy and critic).
    pub hidden: usize,
    /// Mean milliseconds per update (forward, backward, AdamW).
    pub ms: f64,
    /// Achieved GFLOP/s against the dense-layer FLOP count.
    pub gflops: f64,
    /// Threads (the run's gradient shards).
    pub threads: usize,
}

/// FLOPs of one update, counted as the PyTorch reference does: forward + backward ≈ 3 × the
/// forward's `2·B·Σ in·out`, for both networks (policy output A, critic output 1).
pub fn update_flops(obs: usize, batch: usize, hidden: usize, act: usize) -> f64 {
    let (b, h) = (batch as f64, hidden as f64);
    3.0 * 2.0 * b * 2.0 * (obs as f64 * h + 2.0 * h * h + h * (act as f64 + 1.0) / 2.0)
}

/// Times `iters` PPO minibatch updates (after `warmup`) of a 3 × `hidden` policy and critic
/// on random data of `batch` rows, cut into pieces as a run with one gradient shard per thread
/// and no BC term cuts it ([`ppo::pieces`]).
pub fn ppo_update(
    obs: usize,
    batch: usize,
    hidden: usize,
    warmup: usize,
    iters: usize,
    threads: &Threads,
) -> candle_core::Result<UpdateBench> {
    let act = 5;
    let mut rng = Rng::new(0);
    let policy = Policy::new(obs, &[hidden; 3], act, 0.0, &mut rng)?;
    let critic = Mlp::new(obs, &[hidden; 3], 1, 1.0, &mut rng)?;
    let mut vars = policy.vars();
    vars.extend(critic.vars());
    let mut opt = AdamW::for_vars(&vars, 3e-4, 1e-5, 0.0);
    let dev = &Device::Cpu;
    let mut r = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.normal()).collect() };
    let (ranges, split_nets) = ppo::pieces(batch, threads.count(), false);
    let shards = ranges
        .into_iter()
        .map(|rows| -> candle_core::Result<Minibatch> {
            let b = rows.len();
            Ok(Minibatch {
                obs: Tensor::from_vec(r(b * obs), (b, obs), dev)?,
                actions: Tensor::from_vec(r(b * act), (b, act), dev)?.clamp(-1.0, 1.0)?,
                old_logp: Tensor::from_vec(r(b), b, dev)?,
                adv: Tensor::from_vec(r(b), b, dev)?,
                returns: Tensor::from_vec(r(b), b, dev)?,
                old_values: Tensor::from_vec(r(b), b, dev)?,
                expert: None,
            })
        })
        .collect::<candle_core::Result<Vec<_>>>()?;
    let p = PpoConfig {
        ent_coef: 0.0,
        ..PpoConfig::default()
    };
    let mut update = || {
        ppo::update_sharded(
            &policy,
            &critic,
            &mut opt,
            (&shards, split_nets),
            &p,
            threads,
        )
    };
    for _ in 0..warmup {
        update()?;
    }
    let t = Instant::now();
    for _ in 0..iters {
        update()?;
    }
    let ms = t.elapsed().as_secs_f64() * 1e3 / iters.max(1) as f64;
    Ok(UpdateBench {
        obs,
        batch,
        hidden,
        ms,
        gflops: update_flops(obs, batch, hidden, act) / ms / 1e6,
        threads: threads.count(),
    })
}
