//! The imitation model: discriminator D(o, a) of GAIL (Ho & Ermon 2016), paper eq. (3) and
//! (6), with a gradient penalty.
//!
//! Conventions (DESIGN.md §4): D(o, a) = σ(z(o, a)) ∈ (0, 1) is trained to say **1 on policy
//! data and 0 on expert data**, i.e. to maximise eq. (3)
//! `V(ω) = E_π[ln D] + E_τE[ln(1 − D)]` (the entropy term of eq. (3) regularises the policy,
//! and lives in the PPO loss as the entropy bonus). The imitation reward is eq. (6)
//! `r_im = ln(1 − D)` — the log-probability that (o, a) is expert — or, as an option, the
//! ML-Agents form `−ln D` (non-negative). Logs are guarded by ε. The gradient penalty follows
//! ML-Agents' GAIL reward provider (`gail_reward_provider.py`): on points interpolated between
//! expert and policy samples, `mean((‖∂D/∂x‖ − 1)²)`, weighted by `gradient_penalty`.

use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::config::DiscriminatorConfig;
use super::error::{TrainError, check_finite};
use super::expert::{ExpertData, disc_rows};
use super::metrics::keys;
use super::nn::Mlp;
use super::normalizer::ObsNormalizer;
use super::optim::AdamW;
use super::ppo::{mean_over, shard_ranges};
use super::replicas::{self, Replica};
use super::rng::Rng;
use super::rollout::Rollout;
use crate::threads::Threads;

/// Guard added inside the reward logs.
pub const LOG_EPS: f64 = 1e-7;

/// Which imitation reward eq. (6) uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum RewardForm {
    /// `r_im = ln(1 − D + ε)` (paper eq. 6, ≤ 0).
    #[default]
    Log1mD,
    /// `r_im = −ln(D + ε)` (ML-Agents, ≥ 0).
    MlAgents,
}

/// `softplus(z) = ln(1 + eᶻ)`, computed stably as `relu(z) + ln(1 + e^(−|z|))`.
pub fn softplus(z: &Tensor) -> candle_core::Result<Tensor> {
    z.relu()? + z.abs()?.neg()?.exp()?.affine(1.0, 1.0)?.log()?
}

/// Negative of eq. (3) (without its entropy term), to minimise, from D's logits:
/// `L_D = −mean ln σ(z_π) − mean ln(1 − σ(z_E)) = mean softplus(−z_π) + mean softplus(z_E)`.
pub fn discriminator_loss(
    policy_logits: &Tensor,
    expert_logits: &Tensor,
) -> candle_core::Result<Tensor> {
    let (p, e) = (policy_logits.elem_count(), expert_logits.elem_count());
    discriminator_loss_over(policy_logits, expert_logits, p, e)
}

/// [`discriminator_loss`] of one shard of a minibatch of `policy_total` policy rows and
/// `expert_total` expert rows: each mean is the shard's sum over the minibatch's count.
fn discriminator_loss_over(
    policy_logits: &Tensor,
    expert_logits: &Tensor,
    policy_total: usize,
    expert_total: usize,
) -> candle_core::Result<Tensor> {
    mean_over(&softplus(&policy_logits.neg()?)?, policy_total)?
        + mean_over(&softplus(expert_logits)?, expert_total)?
}

/// Gradient penalty at the inputs `x [B, in]`: `mean_b (sqrt(‖∂D/∂x_b‖² + ε) − 1)²` with
/// `∂D/∂x = D(1 − D)·∂z/∂x` (ML-Agents uses ε = 1e-7 inside the square root).
pub fn gradient_penalty(net: &Mlp, x: &Tensor) -> candle_core::Result<Tensor> {
    gradient_penalty_over(net, x, x.dim(0)?)
}

/// [`gradient_penalty`] of one shard of a minibatch of `total` rows.
fn gradient_penalty_over(net: &Mlp, x: &Tensor, total: usize) -> candle_core::Result<Tensor> {
    let (z, hs) = net.forward_with_hidden(x)?;
    let d = candle_nn_sigmoid(&z)?; // [B, 1]
    let dd = (&d * d.affine(-1.0, 1.0)?)?; // D(1 − D)
    let g = net.input_grad(x.dim(0)?, &hs)?.broadcast_mul(&dd)?;
    let norm = g.sqr()?.sum(1)?.affine(1.0, 1e-7)?.sqrt()?;
    mean_over(&norm.affine(1.0, -1.0)?.sqr()?, total)
}

fn candle_nn_sigmoid(z: &Tensor) -> candle_core::Result<Tensor> {
    // σ(z) = 1 / (1 + e^(−z)), with an op whose backward is defined in candle-core.
    z.neg()?.exp()?.affine(1.0, 1.0)?.recip()
}

/// Imitation reward from one logit, eq. (6) or the ML-Agents form.
pub fn imitation_reward(logit: f32, form: RewardForm) -> f32 {
    let d = 1.0 / (1.0 + (-(logit as f64)).exp());
    match form {
        RewardForm::Log1mD => (1.0 - d + LOG_EPS).ln() as f32,
        RewardForm::MlAgents => (-(d + LOG_EPS).ln()) as f32,
    }
}

/// `D(o, a) = σ(z)` for a logit.
pub fn prob(logit: f32) -> f64 {
    1.0 / (1.0 + (-(logit as f64)).exp())
}

/// The discriminator network and its optimiser.
#[derive(Debug)]
pub struct Discriminator {
    /// `[obs ‖ action] → logit`.
    pub net: Mlp,
    /// Its AdamW.
    pub opt: AdamW,
}

/// Losses of one discriminator minibatch step.
#[derive(Debug, Clone, Copy, Default)]
pub struct DiscStep {
    /// `L_D` of [`discriminator_loss`].
    pub loss: f64,
    /// The gradient penalty (unweighted).
    pub gradient_penalty: f64,
    /// Mean D on the expert half.
    pub expert_score: f64,
    /// Mean D on the policy half.
    pub policy_score: f64,
}

/// One shard of a discriminator minibatch: policy inputs, expert inputs (`[b, obs + act]`
/// each) and the interpolation weights of its penalty points (`[b]`).
#[derive(Debug, Clone)]
pub struct DiscShard {
    /// Policy rows.
    pub policy_x: Tensor,
    /// Expert rows (as many as policy rows).
    pub expert_x: Tensor,
    /// `α` of the penalty points `α·x_π + (1 − α)·x_E`.
    pub alpha: Vec<f32>,
}

/// One shard's sums of the minibatch's figures.
struct ShardFigures {
    loss: f64,
    gradient_penalty: f64,
    expert_prob_sum: f64,
    policy_prob_sum: f64,
}

impl DiscStep {
    /// The minibatch's figures from its `shards`' sums, over `total` rows.
    fn of(shards: &[&ShardFigures], total: usize) -> Self {
        let mut out = DiscStep::default();
        let (mut es, mut ps) = (0.0, 0.0);
        for s in shards {
            out.loss += s.loss;
            out.gradient_penalty += s.gradient_penalty;
            es += s.expert_prob_sum;
            ps += s.policy_prob_sum;
        }
        out.expert_score = es / total.max(1) as f64;
        out.policy_score = ps / total.max(1) as f64;
        out
    }
}

impl Discriminator {
    /// One gradient step on a policy batch and an expert batch of inputs `[B, obs + act]`;
    /// `alpha [B]` are the interpolation weights for the penalty points
    /// `x = α·x_π + (1 − α)·x_E`.
    pub fn train_step(
        &mut self,
        policy_x: &Tensor,
        expert_x: &Tensor,
        alpha: &[f32],
        gp_weight: f64,
    ) -> candle_core::Result<DiscStep> {
        let shard = DiscShard {
            policy_x: policy_x.clone(),
            expert_x: expert_x.clone(),
            alpha: alpha.to_vec(),
        };
        let total = alpha.len();
        let (grads, figures) = Self::shard_step(&self.net, &shard, total, gp_weight)?;
        self.opt.step(&self.net.vars(), &grads, None)?;
        Ok(DiscStep::of(&[&figures], total))
    }

    fn shard_step(
        net: &Mlp,
        s: &DiscShard,
        total: usize,
        gp_weight: f64,
    ) -> candle_core::Result<(GradStore, ShardFigures)> {
        let zp = net.forward(&s.policy_x)?;
        let ze = net.forward(&s.expert_x)?;
        let loss = discriminator_loss_over(&zp, &ze, total, total)?;
        let mut sum = loss.clone();
        let mut gp_v = 0.0;
        if gp_weight > 0.0 {
            let a = Tensor::from_slice(&s.alpha, (s.alpha.len(), 1), &Device::Cpu)?;
            let interp = (s.policy_x.broadcast_mul(&a)?
                + s.expert_x.broadcast_mul(&a.affine(-1.0, 1.0)?)?)?;
            let interp = interp.detach();
            let gp = gradient_penalty_over(net, &interp, total)?;
            gp_v = gp.to_scalar::<f32>()? as f64;
            sum = (sum + gp.affine(gp_weight, 0.0)?)?;
        }
        let prob_sum = |z: &Tensor| -> candle_core::Result<f64> {
            let v = z.flatten_all()?.to_vec1::<f32>()?;
            Ok(v.iter().map(|&z| prob(z)).sum::<f64>())
        };
        let figures = ShardFigures {
            loss: loss.to_scalar::<f32>()? as f64,
            gradient_penalty: gp_v,
            expert_prob_sum: prob_sum(&ze)?,
            policy_prob_sum: prob_sum(&zp)?,
        };
        Ok((sum.backward()?, figures))
    }

    /// Logits for a batch of inputs.
    pub fn logits(&self, x: &Tensor) -> candle_core::Result<Vec<f32>> {
        self.net.forward(x)?.flatten_all()?.to_vec1::<f32>()
    }
}

/// What one discriminator update did: its figures, averaged over its minibatches, and the
/// imitation reward of every rollout row under the updated D.
#[derive(Debug, Clone, Default)]
pub struct DiscUpdate {
    /// The averaged figures of [`DiscStep`].
    pub mean: DiscStep,
    /// `r_im` (eq. 6) per rollout row.
    pub imitation_rewards: Vec<f32>,
}

impl DiscUpdate {
    /// The figures as metrics.
    pub fn metrics(&self) -> Vec<(String, f64)> {
        let m = &self.mean;
        vec![
            (keys::DISC_LOSS.into(), m.loss),
            (keys::GRADIENT_PENALTY.into(), m.gradient_penalty),
            (keys::DISC_EXPERT_SCORE.into(), m.expert_score),
            (keys::DISC_POLICY_SCORE.into(), m.policy_score),
        ]
    }
}

/// One minibatch of D's update: its rollout rows, as many τ_E rows and the penalty points'
/// weights, and its gradient shards.
struct Minibatch {
    chunk: Vec<usize>,
    eidx: Vec<usize>,
    alpha: Vec<f32>,
    ranges: Vec<std::ops::Range<usize>>,
}

/// Algorithm 1 line 4: `update_epochs` × minibatches of D on the rollout's rows against as
/// many τ_E rows drawn with `rng` (observations normalised with `norm`), each minibatch cut
/// into `shards`, on a replica of D per thread (`replicas`: D is small, 44,000 parameters at
/// the paper's 2 × 128); then the imitation reward of every rollout row (eq. 6).
#[allow(clippy::too_many_arguments)]
pub(crate) fn update(
    disc: &mut Discriminator,
    ro: &Rollout,
    expert: &ExpertData,
    norm: &ObsNormalizer,
    rng: &mut Rng,
    dc: &DiscriminatorConfig,
    shards: usize,
    threads: &Threads,
    iteration: u64,
) -> Result<DiscUpdate, TrainError> {
    let (d, a) = (expert.obs_dim, expert.act_dim);
    let m = expert.len();
    let rows = ro.logp.len();
    let mb = rows.div_ceil(dc.num_minibatches).max(1);
    let per_epoch = rows.div_ceil(mb);
    let mut perm: Vec<usize> = (0..rows).collect();
    let mut sum = DiscStep::default();
    let mut k = 0.0;
    let team = Replica::team(&disc.net, &disc.opt, threads)?;
    let team = replicas::steps(
        threads,
        (dc.update_epochs * per_epoch, shard_ranges(mb, shards).len()),
        team,
        None,
        |step| -> Result<Minibatch, TrainError> {
            if step.is_multiple_of(per_epoch) {
                rng.shuffle(&mut perm);
            }
            let j = step % per_epoch;
            let chunk = perm[j * mb..((j + 1) * mb).min(rows)].to_vec();
            let b = chunk.len();
            Ok(Minibatch {
                eidx: (0..b).map(|_| rng.below(m)).collect(),
                alpha: (0..b).map(|_| rng.next_f64() as f32).collect(),
                ranges: shard_ranges(b, shards),
                chunk,
            })
        },
        |net, mbt, i| {
            let Some(r) = mbt.ranges.get(i).cloned() else {
                return Ok(None);
            };
            let xp = disc_rows(&ro.obs, &ro.act_env, d, a, &mbt.chunk[r.clone()]);
            let xe = expert.disc_rows(norm, &mbt.eidx[r.clone()]);
            let n = r.len();
            let shard = DiscShard {
                policy_x: Tensor::from_vec(xp, (n, d + a), &Device::Cpu)?,
                expert_x: Tensor::from_vec(xe, (n, d + a), &Device::Cpu)?,
                alpha: mbt.alpha[r].to_vec(),
            };
            let total = mbt.chunk.len();
            Discriminator::shard_step(net, &shard, total, dc.gradient_penalty).map(Some)
        },
        |step, figures, _| {
            let total = (rows - (step % per_epoch) * mb).min(mb);
            let s = DiscStep::of(&figures, total);
            check_finite(keys::DISC_LOSS, s.loss, iteration)?;
            check_finite(keys::GRADIENT_PENALTY, s.gradient_penalty, iteration)?;
            sum.loss += s.loss;
            sum.gradient_penalty += s.gradient_penalty;
            sum.expert_score += s.expert_score;
            sum.policy_score += s.policy_score;
            k += 1.0;
            Ok(())
        },
    )?;
    disc.opt = team.into_iter().next().expect("a team has a first").opt;
    let mean = DiscStep {
        loss: sum.loss / k,
        gradient_penalty: sum.gradient_penalty / k,
        expert_score: sum.expert_score / k,
        policy_score: sum.policy_score / k,
    };
    // The rewards in fixed chunks side by side: the same values on any number of threads.
    // 512 rows, not more: a rollout of `specs/quick.toml` is 4,096 rows, which as one chunk
    // left the other threads idle (≈ 2 ms an iteration). On this Zen 4 machine every row's
    // logit has the same bits in chunks of 512 to 4,096 rows (gemm blocks rows alike there;
    // at 256 they differ), so the change moved no result.
    let all: Vec<usize> = (0..rows).collect();
    let disc = &*disc;
    let chunks = threads.map(all.chunks(512).collect(), |chunk| {
        let x = disc_rows(&ro.obs, &ro.act_env, d, a, chunk);
        let x = Tensor::from_vec(x, (chunk.len(), d + a), &Device::Cpu)?;
        Ok::<_, candle_core::Error>(
            disc.logits(&x)?
                .into_iter()
                .map(|z| imitation_reward(z, dc.reward_form))
                .collect::<Vec<_>>(),
        )
    });
    let mut imitation_rewards = Vec::with_capacity(rows);
    for c in chunks {
        imitation_rewards.extend(c?);
    }
    Ok(DiscUpdate {
        mean,
        imitation_rewards,
    })
}
