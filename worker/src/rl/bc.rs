//! Behaviour cloning (Pomerleau 1991; the paper's BC baseline, ref. [16]): a supervised fit
//! of the Gaussian policy to τ_E by maximum likelihood, no environment reward.
//!
//! Loss: the Gaussian negative log-likelihood of the expert action,
//! `L_BC = −mean_b ln π(a_E | o)` (the same density as PPO's, [`super::gaussian::log_prob`]),
//! which fits both the mean and the state-independent log-std, so that BC's own rollouts are
//! no noisier than its fit. The reported action error is `mean ‖clip(μ(o)) − a_E‖² / A`.

use candle_core::{Device, Tensor};

use super::config::BcConfig;
use super::error::{TrainError, check_finite};
use super::expert::BcRows;
use super::gaussian;
use super::metrics::keys;
use super::nn::LayerGrads;
use super::optim::AdamW;
use super::policy::Policy;
use super::ppo::{mean_over, shard_ranges};
use super::replicas::{self, Replica};
use super::rng::Rng;
use crate::threads::Threads;

/// `−mean ln N(a_E; μ, σ)`, shapes `mean, expert_actions: [B, A]`, `log_std: [A]`.
pub fn bc_loss(
    mean: &Tensor,
    log_std: &Tensor,
    expert_actions: &Tensor,
) -> candle_core::Result<Tensor> {
    gaussian::log_prob(mean, log_std, expert_actions)?
        .mean_all()?
        .neg()
}

/// Mean squared error per component between the bounded mean action and the expert action.
pub fn action_mse(mean: &[f32], expert_actions: &[f32]) -> f64 {
    let n = mean.len().max(1) as f64;
    mean.iter()
        .zip(expert_actions)
        .map(|(&m, &e)| {
            let d = (gaussian::bound(m) - e) as f64;
            d * d
        })
        .sum::<f64>()
        / n
}

/// What one BC update did, averaged over its minibatch steps.
#[derive(Debug, Clone, Copy, Default)]
pub struct BcUpdate {
    /// [`bc_loss`].
    pub loss: f64,
    /// [`action_mse`] of the minibatches.
    pub action_mse: f64,
}

impl BcUpdate {
    /// The figures as metrics.
    pub fn metrics(&self) -> Vec<(String, f64)> {
        vec![
            (keys::BC_LOSS.into(), self.loss),
            (keys::BC_ACTION_MSE.into(), self.action_mse),
        ]
    }
}

/// `b` of `rows` drawn with `rng`, as tensors `[b, obs]`, `[b, act]` and the actions as a
/// vector.
fn batch(
    rows: &BcRows<'_>,
    rng: &mut Rng,
    b: usize,
) -> candle_core::Result<(Tensor, Tensor, Vec<f32>)> {
    let (d, a) = (rows.expert.obs_dim, rows.expert.act_dim);
    let (xo, xa) = rows.sample(rng, b);
    let xo = Tensor::from_vec(xo, (b, d), &Device::Cpu)?;
    let xa_t = Tensor::from_slice(&xa, (b, a), &Device::Cpu)?;
    Ok((xo, xa_t, xa))
}

/// The BC baseline's update: `updates_per_iteration` minibatch steps of [`bc_loss`] on `rows`
/// with `opt` (AdamW over `policy.vars()`), gradients clipped to `max_grad_norm`.
pub(crate) fn update(
    policy: &Policy,
    opt: &mut AdamW,
    rows: BcRows<'_>,
    cfg: &BcConfig,
    max_grad_norm: f64,
    rng: &mut Rng,
    iteration: u64,
) -> Result<BcUpdate, TrainError> {
    let b = cfg.batch_size.min(rows.len());
    let (mut loss_acc, mut mse_acc) = (0.0, 0.0);
    for _ in 0..cfg.updates_per_iteration {
        let (xo, xa_t, xa) = batch(&rows, rng, b)?;
        let layer_grads = LayerGrads::default();
        let mean = policy.net.forward_into(&xo, &layer_grads)?;
        let loss = bc_loss(&mean, policy.log_std.as_tensor(), &xa_t)?;
        let lv = check_finite(keys::BC_LOSS, loss.to_scalar::<f32>()? as f64, iteration)?;
        mse_acc += action_mse(&mean.flatten_all()?.to_vec1::<f32>()?, &xa);
        let grads = layer_grads.backward(&loss)?;
        let gn = opt.step(&policy.vars(), &grads, Some(max_grad_norm))?;
        check_finite(keys::GRAD_NORM, gn, iteration)?;
        loss_acc += lv;
    }
    let k = cfg.updates_per_iteration as f64;
    Ok(BcUpdate {
        loss: loss_acc / k,
        action_mse: mse_acc / k,
    })
}

/// The BC warm start (`bc.pretrain_updates`, IADRL and GAIL): a least-squares fit of the
/// policy mean to `rows` before the first rollout, with an AdamW of its own that is thrown
/// away afterwards (PPO's starts fresh, as without a warm start). log σ keeps its initial
/// value, so PPO still explores around the demonstrator's behaviour. Returns the last MSE.
///
/// Each minibatch is cut into `shards` gradient shards, each fetching its rows and running its
/// passes on its own thread (as PPO's and D's minibatches are): the warm start runs before the
/// first rollout, and on one thread it was a quarter of `specs/quick.toml`'s two-thread
/// training time. The result depends on the shard count only; one shard is the plain step.
///
/// The threads work as one team for all the updates, each on a replica of the network of its
/// own ([`replicas`]).
pub(crate) fn pretrain(
    policy: &Policy,
    rows: BcRows<'_>,
    cfg: &BcConfig,
    (adam_eps, max_grad_norm): (f64, f64),
    rng: &mut Rng,
    (shards, threads): (usize, &Threads),
) -> Result<f64, TrainError> {
    let b = cfg.batch_size.min(rows.expert.len());
    let (d, a) = (rows.expert.obs_dim, rows.expert.act_dim);
    let ranges = shard_ranges(b, shards);
    let opt = AdamW::for_vars(&policy.net.vars(), cfg.learning_rate, adam_eps, 0.0);
    let team = Replica::team(&policy.net, &opt, threads)?;
    let mut mse = 0.0;
    replicas::steps(
        threads,
        (cfg.pretrain_updates, ranges.len()),
        team,
        Some(max_grad_norm),
        |_| {
            if crate::interrupt::requested() {
                return Err(TrainError::Interrupted);
            }
            Ok(rows.draw(rng, b))
        },
        |net, idx, s| {
            let r = ranges[s].clone();
            let (xo, xa) = rows.rows(&idx[r.clone()]);
            let xo = Tensor::from_vec(xo, (r.len(), d), &Device::Cpu)?;
            let xa = Tensor::from_vec(xa, (r.len(), a), &Device::Cpu)?;
            let grads = LayerGrads::default();
            let loss = mean_over(&(net.forward_into(&xo, &grads)? - xa)?.sqr()?, b * a)?;
            Ok(Some((
                grads.backward(&loss)?,
                loss.to_scalar::<f32>()? as f64,
            )))
        },
        |_, losses, _| {
            let loss = losses.into_iter().sum();
            mse = check_finite(keys::BC_PRETRAIN_MSE, loss, 0)?;
            Ok(())
        },
    )?;
    Ok(mse)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::expert::ExpertData;
    use crate::rl::normalizer::ObsNormalizer;

    /// The warm start cut into two gradient shards on two threads takes its whole minibatch's
    /// steps, up to float summation order.
    #[test]
    fn a_sharded_warm_start_is_the_whole_minibatchs() {
        let (d, a, m) = (7, 3, 300);
        let mut data = Rng::new(3);
        let obs = (0..m * d).map(|_| data.normal()).collect();
        let act = (0..m * a).map(|_| data.normal().clamp(-1.0, 1.0)).collect();
        let expert = ExpertData::new(obs, act, d, a).unwrap();
        let norm = ObsNormalizer::new(d, 10.0);
        let rows = BcRows {
            expert: &expert,
            dagger: None,
            norm: &norm,
        };
        let cfg = BcConfig {
            batch_size: 64,
            pretrain_updates: 5,
            ..BcConfig::default()
        };
        let fit = |shards: usize, threads: usize| {
            let policy = Policy::new(d, &[16, 16], a, -0.5, &mut Rng::new(5)).unwrap();
            let threads = Threads::new(threads).unwrap();
            // ε = 1 keeps Adam's step ≈ g / (|g| + 1), smooth in the gradient (see the PPO test).
            let mse = pretrain(
                &policy,
                rows,
                &cfg,
                (1.0, 0.5),
                &mut Rng::new(9),
                (shards, &threads),
            )
            .unwrap();
            let params: Vec<f32> = policy
                .net
                .vars()
                .iter()
                .flat_map(|v| {
                    v.as_tensor()
                        .flatten_all()
                        .unwrap()
                        .to_vec1::<f32>()
                        .unwrap()
                })
                .collect();
            (params, mse)
        };
        let (whole, mse1) = fit(1, 1);
        let (sharded, mse2) = fit(2, 2);
        let worst = whole
            .iter()
            .zip(&sharded)
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max);
        assert!(worst < 1e-5, "parameters differ by {worst}");
        assert!(
            (mse1 - mse2).abs() < 1e-6 * mse1.max(1.0),
            "{mse1} vs {mse2}"
        );
        assert_eq!(
            fit(2, 1),
            (sharded, mse2),
            "two shards on one thread and on two"
        );
        assert_eq!(
            fit(3, 2),
            fit(3, 1),
            "three shards on two threads and on one"
        );
    }
}
