//! PPO (Schulman et al. 2017), the generator/policy update of IADRL: GAE(λ) advantages, the
//! clipped surrogate (paper eq. 8–9), the clipped value loss and the entropy bonus.
//!
//! Implementation follows CleanRL's `ppo_continuous_action.py` (Huang et al., "The 37
//! Implementation Details of PPO", 2022). The paper writes the surrogate with the critic's
//! Q; as DESIGN.md §4 decides, a state-value critic V(o) and the GAE advantage take its place.

use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor, Var};

use super::config::PpoConfig;
use super::error::{TrainError, check_finite};
use super::expert::BcRows;
use super::gaussian;
use super::metrics::keys;
use super::nn::{LayerGrads, Mlp};
use super::optim::AdamW;
use super::policy::Policy;
use super::replicas::{self, ActorCritic, Replica};
use super::rng::Rng;
use super::rollout::Rollout;
use crate::threads::{Threads, split_ranges};

/// GAE(λ) over a rollout of `T` steps × `N` agents (row-major `[t][n]`).
///
/// * `values[t, n] = V(o_t)`, `last_values[n] = V(o_T)` (the observation after the rollout);
/// * `final_values[t, n] = V(o_final)` of the episode that ended at step `t` (only read where
///   `truncated`): a truncated episode bootstraps from its last observation, a terminated one
///   does not (its future is zero).
///
/// `δ_t = r_t + γ·(1 − term_t)·V_next − V_t`, with `V_next = final_values[t]` if the episode
/// ended at `t`, else `values[t+1]`; `A_t = δ_t + γλ·(1 − done_t)·A_{t+1}`; returns
/// `R_t = A_t + V_t`. Returns `(advantages, returns)`.
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    final_values: &[f32],
    last_values: &[f32],
    terminated: &[bool],
    truncated: &[bool],
    n: usize,
    gamma: f64,
    lambda: f64,
) -> (Vec<f32>, Vec<f32>) {
    let t_len = rewards.len() / n;
    let mut adv = vec![0f32; rewards.len()];
    let mut next_adv = vec![0f64; n];
    for t in (0..t_len).rev() {
        for a in 0..n {
            let i = t * n + a;
            let done = terminated[i] || truncated[i];
            let v_next = if done {
                final_values[i] as f64
            } else if t + 1 == t_len {
                last_values[a] as f64
            } else {
                values[i + n] as f64
            };
            let not_term = if terminated[i] { 0.0 } else { 1.0 };
            let delta = rewards[i] as f64 + gamma * not_term * v_next - values[i] as f64;
            let carry = if done { 0.0 } else { next_adv[a] };
            let ai = delta + gamma * lambda * carry;
            next_adv[a] = ai;
            adv[i] = ai as f32;
        }
    }
    let ret = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, ret)
}

/// Normalises advantages to mean 0, std 1 (per minibatch, CleanRL `norm_adv`); std is the
/// unbiased estimate as `torch.std`, plus 1e-8.
pub fn normalize_advantages(adv: &mut [f32]) {
    let n = adv.len() as f64;
    if n < 2.0 {
        return;
    }
    let mean = adv.iter().map(|&a| a as f64).sum::<f64>() / n;
    let var = adv.iter().map(|&a| (a as f64 - mean).powi(2)).sum::<f64>() / (n - 1.0);
    let std = var.sqrt() + 1e-8;
    adv.iter_mut()
        .for_each(|a| *a = ((*a as f64 - mean) / std) as f32);
}

/// The clipped surrogate loss of eq. (8)–(9) (negated, to minimise) and its diagnostics.
#[derive(Debug)]
pub struct PolicyLoss {
    /// `mean(max(−A·ρ, −A·clip(ρ, 1−ε, 1+ε)))`, ρ = π/π_old.
    pub loss: Tensor,
    /// `mean((ρ − 1) − ln ρ)` (the low-variance KL estimator, Schulman 2020).
    pub approx_kl: f64,
    /// Fraction of samples with `|ρ − 1| > ε`.
    pub clip_frac: f64,
}

/// Eq. (8)–(9): `J = E[min(ρ·A, f(ε, A))]` where `f` clips the ratio to `[1−ε, 1+ε]`; we
/// minimise `−J`: `pg_loss1 = −A·ρ`, `pg_loss2 = −A·clip(ρ)`, `loss = mean(max(pg_loss1,
/// pg_loss2))`. `new_logp` carries the gradient; the others are constants. Shapes `[B]`.
pub fn clipped_policy_loss(
    new_logp: &Tensor,
    old_logp: &Tensor,
    adv: &Tensor,
    clip: f64,
) -> candle_core::Result<PolicyLoss> {
    clipped_policy_loss_over(new_logp, old_logp, adv, clip, new_logp.elem_count())
}

/// [`clipped_policy_loss`] of one shard of a minibatch of `total` rows: every mean is the
/// shard's sum over `total`, so that the shards' losses add up to the minibatch's.
fn clipped_policy_loss_over(
    new_logp: &Tensor,
    old_logp: &Tensor,
    adv: &Tensor,
    clip: f64,
    total: usize,
) -> candle_core::Result<PolicyLoss> {
    let logratio = (new_logp - old_logp)?;
    let ratio = logratio.exp()?;
    let pg_loss1 = (adv.neg()? * &ratio)?;
    let pg_loss2 = (adv.neg()? * ratio.clamp(1.0 - clip, 1.0 + clip)?)?;
    let loss = mean_over(&pg_loss1.maximum(&pg_loss2)?, total)?;
    let r = ratio.to_vec1::<f32>()?;
    let lr = logratio.to_vec1::<f32>()?;
    let n = total.max(1) as f64;
    let approx_kl = r
        .iter()
        .zip(&lr)
        .map(|(&r, &l)| (r as f64 - 1.0) - l as f64)
        .sum::<f64>()
        / n;
    let clip_frac = r.iter().filter(|&&r| (r as f64 - 1.0).abs() > clip).count() as f64 / n;
    Ok(PolicyLoss {
        loss,
        approx_kl,
        clip_frac,
    })
}

/// `sum(x) / total` as candle's `mean_all` computes it (`sum_all`, then the scale), so that
/// one shard of `total` rows gives exactly `mean_all`.
pub(crate) fn mean_over(x: &Tensor, total: usize) -> candle_core::Result<Tensor> {
    x.sum_all()? / total as f64
}

/// Value loss with clipping (CleanRL `clip_vloss`):
/// `v_loss_unclipped = (V − R)²`, `v_clipped = V_old + clip(V − V_old, −c, c)`,
/// `v_loss_clipped = (v_clipped − R)²`, `loss = ½·mean(max(v_loss_unclipped, v_loss_clipped))`;
/// without clipping `½·mean((V − R)²)`. Shapes `[B]`.
pub fn value_loss(
    new_v: &Tensor,
    old_v: &Tensor,
    returns: &Tensor,
    clip: Option<f64>,
) -> candle_core::Result<Tensor> {
    value_loss_over(new_v, old_v, returns, clip, new_v.elem_count())
}

/// [`value_loss`] of one shard of a minibatch of `total` rows.
fn value_loss_over(
    new_v: &Tensor,
    old_v: &Tensor,
    returns: &Tensor,
    clip: Option<f64>,
    total: usize,
) -> candle_core::Result<Tensor> {
    let v_loss_unclipped = (new_v - returns)?.sqr()?;
    let per = match clip {
        Some(c) => {
            let v_clipped = (old_v + (new_v - old_v)?.clamp(-c, c)?)?;
            let v_loss_clipped = (v_clipped - returns)?.sqr()?;
            v_loss_unclipped.maximum(&v_loss_clipped)?
        }
        None => v_loss_unclipped,
    };
    mean_over(&per, total)?.affine(0.5, 0.0)
}

/// One PPO minibatch (rows gathered from the rollout).
#[derive(Debug, Clone)]
pub struct Minibatch {
    /// Normalised observations `[B, obs]`.
    pub obs: Tensor,
    /// Unclipped sampled actions `[B, act]`.
    pub actions: Tensor,
    /// Log-probs at sampling time `[B]`.
    pub old_logp: Tensor,
    /// Advantages `[B]` (already normalised if asked).
    pub adv: Tensor,
    /// GAE returns `[B]`.
    pub returns: Tensor,
    /// Values at sampling time `[B]`.
    pub old_values: Tensor,
    /// An expert minibatch `(obs [B_E, obs], actions [B_E, act])` and the weight of the
    /// behaviour-cloning term `bc_coef·mean((μ(o_E) − a_E)²)` added to the loss
    /// (`bc.regularization`); `None` without it.
    pub expert: Option<(Tensor, Tensor, f64)>,
}

/// Figures of one minibatch step.
#[derive(Debug, Clone, Copy, Default)]
pub struct StepStats {
    /// Clipped surrogate loss.
    pub policy_loss: f64,
    /// Value loss.
    pub value_loss: f64,
    /// Policy entropy.
    pub entropy: f64,
    /// Approximate KL.
    pub approx_kl: f64,
    /// Clip fraction.
    pub clip_frac: f64,
    /// Gradient norm before clipping.
    pub grad_norm: f64,
}

/// Rows of the whole minibatch, which a shard's means divide by.
#[derive(Debug, Clone, Copy)]
struct Totals {
    rows: usize,
    /// Elements of the expert actions (`B_E · act`), for the BC term's mean.
    expert_elems: usize,
}

/// The part of a shard's loss one piece of work takes: both networks' (the plain step), or
/// one network's. The policy and the critic share no parameter, so one network's part of the
/// loss gives that network's whole gradient, and the two parts can run side by side.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Part {
    Both,
    Policy,
    Critic,
}

/// One piece's gradients and its parts of the minibatch's figures.
struct ShardStep {
    grads: GradStore,
    figures: ShardFigures,
}

/// One piece's parts of the minibatch's figures.
#[derive(Debug, Clone, Copy)]
struct ShardFigures {
    policy_loss: f64,
    value_loss: f64,
    approx_kl: f64,
    clip_frac: f64,
}

impl StepStats {
    /// A minibatch step's figures from its pieces' parts.
    fn of<'a>(
        pieces: impl Iterator<Item = &'a ShardFigures>,
        entropy: f64,
        grad_norm: f64,
    ) -> Self {
        let mut stats = StepStats {
            entropy,
            grad_norm,
            ..StepStats::default()
        };
        for s in pieces {
            stats.policy_loss += s.policy_loss;
            stats.value_loss += s.value_loss;
            stats.approx_kl += s.approx_kl;
            stats.clip_frac += s.clip_frac;
        }
        stats
    }
}

/// One minibatch of an update, drawn before its step: its rollout rows, their advantages
/// (normalised over the minibatch), the BC term's τ_E rows, and its pieces.
struct Planned {
    chunk: Vec<usize>,
    ad: Vec<f32>,
    expert: Option<Vec<usize>>,
    totals: Totals,
    ranges: Vec<std::ops::Range<usize>>,
    split_nets: bool,
}

impl Planned {
    /// The part of the loss of a row range's `j`-th piece.
    fn part(&self, j: usize) -> Part {
        match (self.split_nets, j) {
            (false, _) => Part::Both,
            (true, 0) => Part::Policy,
            (true, _) => Part::Critic,
        }
    }
}

/// `part` of the loss of one shard (its sums over the minibatch's totals) and its gradients.
/// The entropy bonus, which does not depend on the rows, is in the first shard only.
fn shard_step(
    policy: &Policy,
    critic: &Mlp,
    mb: &Minibatch,
    totals: Totals,
    entropy: Option<&Tensor>,
    p: &PpoConfig,
    part: Part,
) -> candle_core::Result<ShardStep> {
    let layer_grads = LayerGrads::default();
    let value = || -> candle_core::Result<Tensor> {
        let new_v = critic.forward_into(&mb.obs, &layer_grads)?.squeeze(1)?;
        let vclip = (p.vf_clip_coef > 0.0).then_some(p.vf_clip_coef);
        value_loss_over(&new_v, &mb.old_values, &mb.returns, vclip, totals.rows)
    };
    if part == Part::Critic {
        let vl = value()?;
        return Ok(ShardStep {
            grads: layer_grads.backward(&vl.affine(p.vf_coef, 0.0)?)?,
            figures: ShardFigures {
                policy_loss: 0.0,
                value_loss: vl.to_scalar::<f32>()? as f64,
                approx_kl: 0.0,
                clip_frac: 0.0,
            },
        });
    }
    let mean = policy.net.forward_into(&mb.obs, &layer_grads)?;
    let new_logp = gaussian::log_prob(&mean, policy.log_std.as_tensor(), &mb.actions)?;
    let pl = clipped_policy_loss_over(&new_logp, &mb.old_logp, &mb.adv, p.clip_coef, totals.rows)?;
    let mut loss = match entropy {
        Some(e) => (&pl.loss - e.affine(p.ent_coef, 0.0)?)?,
        None => pl.loss.clone(),
    };
    let vl = match part {
        Part::Both => {
            let vl = value()?;
            loss = (loss + vl.affine(p.vf_coef, 0.0)?)?;
            Some(vl)
        }
        _ => None,
    };
    if let Some((eo, ea, coef)) = &mb.expert {
        let bc = mean_over(
            &(policy.net.forward_into(eo, &layer_grads)? - ea)?.sqr()?,
            totals.expert_elems,
        )?;
        loss = (loss + bc.affine(*coef, 0.0)?)?;
    }
    Ok(ShardStep {
        grads: layer_grads.backward(&loss)?,
        figures: ShardFigures {
            policy_loss: pl.loss.to_scalar::<f32>()? as f64,
            value_loss: match vl {
                Some(vl) => vl.to_scalar::<f32>()? as f64,
                None => 0.0,
            },
            approx_kl: pl.approx_kl,
            clip_frac: pl.clip_frac,
        },
    })
}

/// One gradient step on `loss = pg_loss − ent_coef·entropy + vf_coef·v_loss` (CleanRL), plus
/// the behaviour-cloning term of [`Minibatch::expert`] when given, policy and critic together,
/// AdamW with global gradient-norm clipping. `opt` must have been made for `policy.vars()`
/// followed by `critic.vars()`.
///
/// The minibatch comes as `shards` (rows split between them, expert rows too): each shard's
/// forward and backward pass runs on its own thread — with `split_nets`, the policy's and the
/// critic's passes of a shard as two pieces of work — the gradients are summed in piece order,
/// then one optimiser step. The loss is a sum over rows and networks, so this is the
/// minibatch's gradient, and one shard without the split is the plain minibatch step. The
/// result depends on the number of shards and the split (float sums in another order), never
/// on the number of threads.
pub fn update_sharded(
    policy: &Policy,
    critic: &Mlp,
    opt: &mut AdamW,
    (shards, split_nets): (&[Minibatch], bool),
    p: &PpoConfig,
    threads: &Threads,
) -> candle_core::Result<StepStats> {
    let totals = Totals {
        rows: shards.iter().map(|s| s.adv.elem_count()).sum(),
        expert_elems: shards
            .iter()
            .filter_map(|s| s.expert.as_ref().map(|e| e.1.elem_count()))
            .sum(),
    };
    let learner = (policy, critic, opt);
    step_sharded(
        learner,
        totals,
        (shards.len(), split_nets),
        |i, _| Ok(shards[i].clone()),
        p,
        threads,
    )
}

/// [`update_sharded`] with shard `i` of `count` made by `shard(i, part)` on the thread that
/// runs its passes: the training loop's shards gather and normalise their own rows (a critic's
/// piece needs no expert rows), so that assembling a minibatch is not a serial part of every
/// step.
fn step_sharded(
    (policy, critic, opt): (&Policy, &Mlp, &mut AdamW),
    totals: Totals,
    (count, split_nets): (usize, bool),
    shard: impl Fn(usize, Part) -> candle_core::Result<Minibatch> + Sync,
    p: &PpoConfig,
    threads: &Threads,
) -> candle_core::Result<StepStats> {
    let entropy = gaussian::entropy(policy.log_std.as_tensor())?;
    let parts: &[Part] = if split_nets {
        &[Part::Policy, Part::Critic]
    } else {
        &[Part::Both]
    };
    let pieces = (0..count)
        .flat_map(|i| parts.iter().map(move |&part| (i, part)))
        .collect();
    let steps = threads.map(pieces, |(i, part)| {
        let mb = shard(i, part)?;
        shard_step(
            policy,
            critic,
            &mb,
            totals,
            (i == 0).then_some(&entropy),
            p,
            part,
        )
    });
    let mut vars = policy.vars();
    vars.extend(critic.vars());
    let mut steps = steps.into_iter().collect::<candle_core::Result<Vec<_>>>()?;
    let entropy = entropy.to_scalar::<f32>()? as f64;
    let figures: Vec<ShardFigures> = steps.iter().map(|s| s.figures).collect();
    let mut first = steps.remove(0).grads;
    sum_grads(
        &mut first,
        steps.into_iter().map(|s| s.grads).collect(),
        &vars,
        threads,
    )?;
    let grad_norm = opt.step_on(&vars, &first, Some(p.max_grad_norm), threads)?;
    Ok(StepStats::of(figures.iter(), entropy, grad_norm))
}

/// Adds the gradients of `rest` to `first` in order, the variables side by side on `threads`
/// (element-wise sums: the same bits on any thread count).
pub(crate) fn sum_grads(
    first: &mut GradStore,
    rest: Vec<GradStore>,
    vars: &[&Var],
    threads: &Threads,
) -> candle_core::Result<()> {
    if rest.is_empty() {
        return Ok(());
    }
    let have: &GradStore = first;
    let sums = threads.map(vars.to_vec(), |v| -> candle_core::Result<Option<Tensor>> {
        let t = v.as_tensor();
        let mut sum = have.get(t).cloned();
        for g in &rest {
            if let Some(add) = g.get(t) {
                sum = Some(match sum {
                    Some(s) => (s + add)?,
                    None => add.clone(),
                });
            }
        }
        Ok(sum)
    });
    for (v, sum) in vars.iter().zip(sums) {
        if let Some(sum) = sum? {
            first.insert(v.as_tensor(), sum);
        }
    }
    Ok(())
}

/// The fewest rows a gradient shard gets: below this a shard's passes are mostly per-op
/// overhead, and a one-row matmul takes gemm's matrix–vector path.
const MIN_SHARD_ROWS: usize = 32;

/// How a PPO minibatch of `rows` rows is cut for a run of `shards` gradient shards: row
/// ranges, and whether each range's policy and critic passes are pieces of their own.
///
/// Without the BC term the two networks' passes cost the same, so the minibatch is cut into
/// the networks first and into rows only beyond two pieces: ⌈shards / 2⌉ row ranges, each
/// twice as tall as `shards` ranges would be, and at two shards no gradient to sum (the
/// networks' are disjoint). With the BC term the policy's passes cost twice the critic's
/// (its forward on the expert rows too), and the rows are cut into `shards` ranges as D's are.
/// One shard and two give the same step without the BC term.
pub(crate) fn pieces(rows: usize, shards: usize, bc: bool) -> (Vec<std::ops::Range<usize>>, bool) {
    if bc {
        (shard_ranges(rows, shards), false)
    } else {
        (shard_ranges(rows, shards.div_ceil(2)), true)
    }
}

/// `0..rows` cut into `shards` gradient shards, none under [`MIN_SHARD_ROWS`] rows.
pub(crate) fn shard_ranges(rows: usize, shards: usize) -> Vec<std::ops::Range<usize>> {
    split_ranges(rows, shards.min(rows / MIN_SHARD_ROWS).max(1))
}

/// What one PPO update did: [`StepStats`] averaged over its minibatch steps, and the
/// critic's explained variance of the returns (NaN when the returns are constant).
#[derive(Debug, Clone, Copy, Default)]
pub struct PpoUpdate {
    /// The averaged figures.
    pub mean: StepStats,
    /// `1 − Var(R − V) / Var(R)`.
    pub explained_variance: f64,
}

impl PpoUpdate {
    /// The figures as metrics (explained variance only when finite).
    pub fn metrics(&self) -> Vec<(String, f64)> {
        let m = &self.mean;
        let mut v = vec![
            (keys::POLICY_LOSS.into(), m.policy_loss),
            (keys::VALUE_LOSS.into(), m.value_loss),
            (keys::ENTROPY.into(), m.entropy),
            (keys::APPROX_KL.into(), m.approx_kl),
            (keys::CLIPFRAC.into(), m.clip_frac),
            (keys::GRAD_NORM.into(), m.grad_norm),
        ];
        if self.explained_variance.is_finite() {
            v.push((keys::EXPLAINED_VARIANCE.into(), self.explained_variance));
        }
        v
    }
}

/// The networks and optimiser one PPO update trains, and how it runs.
pub(crate) struct PpoLearner<'a> {
    pub policy: &'a Policy,
    pub critic: &'a Mlp,
    /// AdamW over `policy.vars()` then `critic.vars()`.
    pub opt: &'a mut AdamW,
    /// The BC term's rows and weight (`bc.regularization` > 0).
    pub bc: Option<(BcRows<'a>, f64)>,
    /// Gradient shards per minibatch.
    pub shards: usize,
    pub threads: &'a Threads,
    /// Networks with at most this many parameters in all train on a replica per thread
    /// ([`replicas::MAX_PARAMS`]; the same steps either way).
    pub replicate_up_to: usize,
}

/// Algorithm 1 lines 5–6: GAE over the rollout of `agents` agents, then `update_epochs` ×
/// `num_minibatches` of the PPO loss (eq. 7, 8), minibatches drawn with `rng`.
pub(crate) fn update(
    learner: PpoLearner<'_>,
    ro: &Rollout,
    agents: usize,
    p: &PpoConfig,
    rng: &mut Rng,
    iteration: u64,
) -> Result<PpoUpdate, TrainError> {
    let (d, a) = (learner.policy.net.in_dim(), learner.policy.net.out_dim());
    let (adv, ret) = gae(
        &ro.rewards,
        &ro.values,
        &ro.final_values,
        &ro.last_values,
        &ro.terminated,
        &ro.truncated,
        agents,
        p.gamma,
        p.gae_lambda,
    );
    let rows = adv.len();
    let mb = rows.div_ceil(p.num_minibatches).max(1);
    let per_epoch = rows.div_ceil(mb);
    let mut perm: Vec<usize> = (0..rows).collect();
    // Serial, on the first thread: the draws (one stream) and the advantages' normalisation
    // (over the whole minibatch). Each shard gathers its rows itself.
    let mut plan = |step: usize| -> Planned {
        if step.is_multiple_of(per_epoch) {
            rng.shuffle(&mut perm);
        }
        let j = step % per_epoch;
        let chunk = perm[j * mb..((j + 1) * mb).min(rows)].to_vec();
        let b = chunk.len();
        let mut ad: Vec<f32> = chunk.iter().map(|&r| adv[r]).collect();
        if p.norm_adv {
            normalize_advantages(&mut ad);
        }
        let expert = learner.bc.as_ref().map(|(rows, _)| rows.draw(rng, b));
        let (ranges, split_nets) = pieces(b, learner.shards, expert.is_some());
        Planned {
            totals: Totals {
                rows: b,
                expert_elems: expert.as_ref().map_or(0, |_| b * a),
            },
            chunk,
            ad,
            expert,
            ranges,
            split_nets,
        }
    };
    let dev = &Device::Cpu;
    let shard = |m: &Planned, i: usize, part: Part| -> candle_core::Result<Minibatch> {
        let r = m.ranges[i].clone();
        let (rows, n) = (&m.chunk[r.clone()], r.len());
        let gather = |v: &[f32], w: usize| -> Vec<f32> {
            let mut out = Vec::with_capacity(n * w);
            for &k in rows {
                out.extend_from_slice(&v[k * w..(k + 1) * w]);
            }
            out
        };
        Ok(Minibatch {
            expert: match (&learner.bc, &m.expert) {
                (Some((bc, coef)), Some(idx)) if part != Part::Critic => {
                    let (eo, ea) = bc.rows(&idx[r.clone()]);
                    Some((
                        Tensor::from_vec(eo, (n, d), dev)?,
                        Tensor::from_vec(ea, (n, a), dev)?,
                        *coef,
                    ))
                }
                _ => None,
            },
            obs: Tensor::from_vec(gather(&ro.obs, d), (n, d), dev)?,
            actions: Tensor::from_vec(gather(&ro.act_raw, a), (n, a), dev)?,
            old_logp: Tensor::from_vec(gather(&ro.logp, 1), n, dev)?,
            adv: Tensor::from_slice(&m.ad[r], n, dev)?,
            returns: Tensor::from_vec(gather(&ret, 1), n, dev)?,
            old_values: Tensor::from_vec(gather(&ro.values, 1), n, dev)?,
        })
    };
    let mut sum = StepStats::default();
    let mut k = 0.0;
    let mut record = |st: StepStats| -> Result<(), TrainError> {
        check_finite(keys::POLICY_LOSS, st.policy_loss, iteration)?;
        check_finite(keys::VALUE_LOSS, st.value_loss, iteration)?;
        check_finite(keys::GRAD_NORM, st.grad_norm, iteration)?;
        sum.policy_loss += st.policy_loss;
        sum.value_loss += st.value_loss;
        sum.entropy += st.entropy;
        sum.approx_kl += st.approx_kl;
        sum.clip_frac += st.clip_frac;
        sum.grad_norm += st.grad_norm;
        k += 1.0;
        Ok(())
    };
    let steps = p.update_epochs * per_epoch;
    let params: usize = (learner.policy.vars().into_iter())
        .chain(learner.critic.vars())
        .map(|v| v.elem_count())
        .sum();
    if params <= learner.replicate_up_to {
        // Small networks: a replica of both on every thread (`replicas`).
        let nets = ActorCritic::of(learner.policy, learner.critic);
        let most = pieces(mb, learner.shards, learner.bc.is_some());
        let most = most.0.len() * if most.1 { 2 } else { 1 };
        let team = Replica::team(&nets, learner.opt, learner.threads)?;
        let team = replicas::steps(
            learner.threads,
            (steps, most),
            team,
            Some(p.max_grad_norm),
            |step| Ok::<_, TrainError>(plan(step)),
            |nets, m, s| {
                let split = if m.split_nets { 2 } else { 1 };
                if s >= m.ranges.len() * split {
                    return Ok(None);
                }
                let (i, part) = (s / split, m.part(s % split));
                // The entropy bonus, which does not depend on the rows, in the first shard.
                let entropy = match i {
                    0 => Some(gaussian::entropy(nets.policy.log_std.as_tensor())?),
                    _ => None,
                };
                let batch = shard(m, i, part)?;
                let (policy, critic) = (&nets.policy, &nets.critic);
                let st = shard_step(policy, critic, &batch, m.totals, entropy.as_ref(), p, part)?;
                let entropy = match entropy {
                    Some(e) => Some(e.to_scalar::<f32>()? as f64),
                    None => None,
                };
                Ok(Some((st.grads, (st.figures, entropy))))
            },
            |_, figures, grad_norm| {
                let entropy = figures.iter().find_map(|f| f.1).unwrap_or_default();
                record(StepStats::of(
                    figures.iter().map(|f| &f.0),
                    entropy,
                    grad_norm,
                ))
            },
        )?;
        *learner.opt = team.into_iter().next().expect("a team has a first").opt;
    } else {
        // Large networks: one copy, each step's loops split among the threads.
        for step in 0..steps {
            let m = plan(step);
            let st = step_sharded(
                (learner.policy, learner.critic, &mut *learner.opt),
                m.totals,
                (m.ranges.len(), m.split_nets),
                |i, part| shard(&m, i, part),
                p,
                learner.threads,
            )?;
            record(st)?;
        }
    }
    let var = |x: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = x.collect();
        let m = v.iter().sum::<f64>() / v.len() as f64;
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64
    };
    let var_y = var(&mut ret.iter().map(|&x| x as f64));
    let var_res = var(&mut ret.iter().zip(&ro.values).map(|(&r, &v)| (r - v) as f64));
    Ok(PpoUpdate {
        mean: StepStats {
            policy_loss: sum.policy_loss / k,
            value_loss: sum.value_loss / k,
            entropy: sum.entropy / k,
            approx_kl: sum.approx_kl / k,
            clip_frac: sum.clip_frac / k,
            grad_norm: sum.grad_norm / k,
        },
        explained_variance: if var_y == 0.0 {
            f64::NAN
        } else {
            1.0 - var_res / var_y
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::expert::ExpertData;
    use crate::rl::normalizer::ObsNormalizer;

    /// A PPO update on replicas per thread and on one copy split among the threads: the same
    /// parameters and figures, bit for bit, with the BC term (pieces by rows) and without it
    /// (pieces by network), on one, two and three threads (each replica stepping its share of
    /// the elements, one parameter's blocks split between two of them).
    #[test]
    fn replicas_and_one_shared_copy_take_the_same_steps() {
        // Minibatches of 128 rows: four shards of rows with the BC term, two × two networks
        // without (or one × two at two shards).
        let (t, n, d, a) = (64, 4, 6, 2);
        let rows = t * n;
        let mut g = Rng::new(11);
        let mut normal = |k: usize| -> Vec<f32> { (0..k).map(|_| g.normal()).collect() };
        let ro = Rollout {
            obs: normal(rows * d),
            act_raw: normal(rows * a),
            logp: normal(rows),
            values: normal(rows),
            rewards: normal(rows),
            terminated: (0..rows).map(|r| r % 13 == 0).collect(),
            truncated: (0..rows).map(|r| r % 17 == 0).collect(),
            final_values: normal(rows),
            last_values: normal(n),
            ..Rollout::default()
        };
        let expert = ExpertData::new(normal(50 * d), normal(50 * a), d, a).unwrap();
        let norm = ObsNormalizer::new(d, 10.0);
        let p = PpoConfig {
            num_minibatches: 2,
            update_epochs: 2,
            ..PpoConfig::default()
        };
        let run = |threads: usize, replicate_up_to: usize, (bc, shards): (bool, usize)| {
            let mut init = Rng::new(5);
            // 40 × 48 weights: two blocks of the gradient norm's, which three threads split.
            let policy = Policy::new(d, &[40, 48], a, -0.5, &mut init).unwrap();
            let critic = Mlp::new(d, &[40, 48], 1, 1.0, &mut init).unwrap();
            let mut vars = policy.vars();
            vars.extend(critic.vars());
            let mut opt = AdamW::for_vars(&vars, 1e-2, 1e-5, 0.0);
            let rows = BcRows {
                expert: &expert,
                dagger: None,
                norm: &norm,
            };
            let threads = Threads::new(threads).unwrap();
            let learner = PpoLearner {
                policy: &policy,
                critic: &critic,
                opt: &mut opt,
                bc: bc.then_some((rows, 2.0)),
                shards,
                threads: &threads,
                replicate_up_to,
            };
            let u = update(learner, &ro, n, &p, &mut Rng::new(9), 0).unwrap();
            let params: Vec<Vec<f32>> = vars
                .iter()
                .map(|v| v.as_tensor().flatten_all().unwrap().to_vec1().unwrap())
                .collect();
            let figures = format!("{:?}", u.mean);
            (params, figures, opt.m, opt.v)
        };
        // Two shards without the BC term: each parameter's gradient comes from one piece alone.
        for cut in [(false, 4), (true, 4), (false, 2)] {
            let shared = run(2, 0, cut);
            for threads in [1, 2, 3] {
                assert!(
                    run(threads, usize::MAX, cut) == shared,
                    "{cut:?}, {threads} threads"
                );
            }
            assert!(
                run(1, 0, cut) == shared,
                "{cut:?}, one shared copy on one thread"
            );
        }
    }

    /// Without the BC term a minibatch is cut into the two networks first (one and two shards
    /// give one full-height range), rows only beyond; with it, rows as D's are.
    #[test]
    // A one-range `Vec` is what `pieces` returns, not a mistaken range of a Vec.
    #[allow(clippy::single_range_in_vec_init)]
    fn pieces_cut_the_networks_before_the_rows_without_the_bc_term() {
        assert_eq!(pieces(256, 1, false), (vec![0..256], true));
        assert_eq!(pieces(256, 2, false), (vec![0..256], true));
        assert_eq!(pieces(256, 4, false), (vec![0..128, 128..256], true));
        assert_eq!(pieces(256, 2, true), (vec![0..128, 128..256], false));
        assert_eq!(pieces(256, 1, true), (vec![0..256], false));
    }
}
