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
use super::optim::AdamW;
use super::policy::Policy;
use super::rng::Rng;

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
        let mean = policy.net.forward(&xo)?;
        let loss = bc_loss(&mean, policy.log_std.as_tensor(), &xa_t)?;
        let lv = check_finite(keys::BC_LOSS, loss.to_scalar::<f32>()? as f64, iteration)?;
        mse_acc += action_mse(&mean.flatten_all()?.to_vec1::<f32>()?, &xa);
        let grads = loss.backward()?;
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
pub(crate) fn pretrain(
    policy: &Policy,
    rows: BcRows<'_>,
    cfg: &BcConfig,
    adam_eps: f64,
    max_grad_norm: f64,
    rng: &mut Rng,
) -> Result<f64, TrainError> {
    let b = cfg.batch_size.min(rows.expert.len());
    let vars = policy.net.vars();
    let mut opt = AdamW::for_vars(&vars, cfg.learning_rate, adam_eps, 0.0);
    let mut mse = 0.0;
    for _ in 0..cfg.pretrain_updates {
        if crate::interrupt::requested() {
            return Err(TrainError::Interrupted);
        }
        let (xo, xa, _) = batch(&rows, rng, b)?;
        let loss = (policy.net.forward(&xo)? - xa)?.sqr()?.mean_all()?;
        mse = check_finite(keys::BC_PRETRAIN_MSE, loss.to_scalar::<f32>()? as f64, 0)?;
        let grads = loss.backward()?;
        opt.step(&policy.net.vars(), &grads, Some(max_grad_norm))?;
    }
    Ok(mse)
}
