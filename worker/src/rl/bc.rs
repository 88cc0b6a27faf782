//! Behaviour cloning (Pomerleau 1991; the paper's BC baseline, ref. [16]): a supervised fit
//! of the Gaussian policy to τ_E by maximum likelihood, no environment reward.
//!
//! Loss: the Gaussian negative log-likelihood of the expert action,
//! `L_BC = −mean_b ln π(a_E | o)` (the same density as PPO's, [`super::gaussian::log_prob`]),
//! which fits both the mean and the state-independent log-std, so that BC's own rollouts are
//! no noisier than its fit. The reported action error is `mean ‖clip(μ(o)) − a_E‖² / A`.

use candle_core::Tensor;

use super::gaussian;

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
