//! The policy's action distribution: a diagonal Gaussian with a state-independent log-std
//! (CleanRL `ppo_continuous_action`), bounded to [−1, 1] by **clipping**.
//!
//! Bounding choice: the policy samples `u ~ N(μ(o), σ)` and the environment receives
//! `clip(u, −1, 1)`. The stored action, the log-prob and the PPO ratio are those of the
//! unclipped `u` — the environment is a fixed function of `u`, so the policy gradient of the
//! Gaussian is unbiased and no tanh Jacobian is needed. The discriminator and the
//! deterministic (evaluation) policy see the clipped action `clip(μ, −1, 1)`, which lives in
//! the same space as the demonstrations.

use candle_core::Tensor;

/// ½·ln(2π).
pub const HALF_LN_TAU: f64 = 0.918_938_533_204_672_8;

/// Log-density of `a` under `N(mean, exp(log_std))`, summed over action components:
/// `Σ_i −(a_i − μ_i)² / (2σ_i²) − ln σ_i − ½ ln 2π`. Shapes: `mean, a: [B, A]`,
/// `log_std: [A]` → `[B]`.
pub fn log_prob(mean: &Tensor, log_std: &Tensor, a: &Tensor) -> candle_core::Result<Tensor> {
    let var2 = log_std.affine(2.0, 0.0)?.exp()?.affine(2.0, 0.0)?; // 2σ²
    let sq = (a - mean)?.sqr()?.broadcast_div(&var2)?;
    let per_dim = sq
        .neg()?
        .broadcast_sub(log_std)?
        .affine(1.0, -HALF_LN_TAU)?;
    per_dim.sum(1)
}

/// Entropy of the diagonal Gaussian, `Σ_i ½ + ½ ln 2π + ln σ_i` (same for every state).
pub fn entropy(log_std: &Tensor) -> candle_core::Result<Tensor> {
    log_std.affine(1.0, 0.5 + HALF_LN_TAU)?.sum_all()
}

/// Scalar log-density, for the rollout (no tensors): same formula as [`log_prob`].
pub fn log_prob_scalar(mean: &[f32], log_std: &[f32], a: &[f32]) -> f64 {
    mean.iter()
        .zip(log_std)
        .zip(a)
        .map(|((&m, &ls), &x)| {
            let (m, ls, x) = (m as f64, ls as f64, x as f64);
            let d = x - m;
            -d * d / (2.0 * (2.0 * ls).exp()) - ls - HALF_LN_TAU
        })
        .sum()
}

/// Bounds an action component to [−1, 1] (the clip of the module doc).
pub fn bound(x: f32) -> f32 {
    x.clamp(-1.0, 1.0)
}
