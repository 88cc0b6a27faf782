//! Algorithm 1 line 3, "sample with π": the rollout of `T` steps of every agent with the
//! Gaussian policy (eq. 10) into one buffer, the critic's values of it, and DAgger's probe
//! with the deterministic policy. The algorithms' updates read the buffer; none writes it.

use std::sync::{Mutex, mpsc};

use candle_core::{Device, Tensor};

use super::dagger::Relabelled;
use super::env::{EnvGroup, EpisodeStats, VecEnv};
use super::error::TrainError;
use super::gaussian;
use super::metrics::keys;
use super::nn::Mlp;
use super::normalizer::{FrozenNorm, ObsNormalizer};
use super::policy::Policy;
use super::rng::Rng;
use crate::threads::Threads;

/// The rollout buffer of one iteration: `T × N` rows, row-major `[t][agent]`.
#[derive(Debug, Default)]
pub(crate) struct Rollout {
    /// Normalised observations `[rows, obs]`.
    pub obs: Vec<f32>,
    /// Sampled (unbounded) actions `[rows, act]`.
    pub act_raw: Vec<f32>,
    /// The actions the environment got, bounded to [−1, 1].
    pub act_env: Vec<f32>,
    /// Log-probabilities of `act_raw` when sampled.
    pub logp: Vec<f32>,
    /// The critic's V(o) of every row.
    pub values: Vec<f32>,
    /// Rewards: extrinsic from the environment, then relabelled by the algorithm.
    pub rewards: Vec<f32>,
    /// The episode ended at this row by reaching its end (no bootstrap).
    pub terminated: Vec<bool>,
    /// The episode was cut at this row (bootstrap from `final_values`).
    pub truncated: Vec<bool>,
    /// V of the last observation of a truncated episode, at its row.
    pub final_values: Vec<f32>,
    /// V of the observation after the rollout, per agent.
    pub last_values: Vec<f32>,
    /// Episodes that ended during the rollout.
    pub episodes: Vec<EpisodeStats>,
    /// DAgger: mean squared gap between the deterministic action and the label.
    pub label_mse: Option<f64>,
}

impl Rollout {
    /// `rows` rows of zeros (`d` observation and `a` action floats each) with nothing else
    /// filled in.
    fn zeroed(rows: usize, (d, a): (usize, usize)) -> Self {
        Self {
            obs: vec![0.0; rows * d],
            act_raw: vec![0.0; rows * a],
            act_env: vec![0.0; rows * a],
            logp: vec![0.0; rows],
            rewards: vec![0.0; rows],
            terminated: vec![false; rows],
            truncated: vec![false; rows],
            final_values: vec![0.0; rows],
            ..Self::default()
        }
    }
}

/// What a rollout reads and advances: the environment and its current observations, the
/// networks, the normaliser (its statistics updated with the rollout's observations unless
/// `freeze_norm`), the noise stream and DAgger's rows (labelled per step when present).
pub(crate) struct Sampler<'a> {
    pub env: &'a mut dyn VecEnv,
    pub obs: &'a mut [f32],
    pub policy: &'a Policy,
    pub critic: &'a Mlp,
    pub obs_norm: &'a mut ObsNormalizer,
    pub freeze_norm: bool,
    pub rng: &'a mut Rng,
    pub dagger: Option<&'a mut Relabelled>,
    pub threads: &'a Threads,
    /// Groups of worlds the rollout is split into (the run's shards; results depend on this
    /// number, not on the thread count).
    pub groups: usize,
}

fn vecs_of(t: &Tensor) -> candle_core::Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

/// What every group of a rollout acts with: the policy, the normalisation frozen at the
/// rollout's start, σ (zero when not sampling) and whether DAgger labels the states.
struct Acting<'a> {
    policy: &'a Policy,
    norm: FrozenNorm,
    log_std: Vec<f32>,
    std: Vec<f32>,
    label: bool,
    dims: (usize, usize),
}

/// One group's rollout, rows `[t][group agent]`.
struct GroupRollout {
    /// Observations as the environment gave them (the normaliser's statistics, DAgger).
    raw: Vec<f32>,
    /// Normalised observations, actions, log-probabilities, rewards and episode ends.
    rows: Rollout,
    /// (group row, normalised last observation) of every truncated episode.
    finals: Vec<(usize, Vec<f32>)>,
    /// (step, episode) of every episode that ended.
    episodes: Vec<(usize, EpisodeStats)>,
    labels: Vec<f32>,
    label_se: f64,
}

/// Where a rollout's only group sends its normalised rows, [`VALUE_CHUNK_ROWS`] at a time as
/// its steps fill them (the last chunk shorter), for the critic on the threads the group
/// leaves idle.
struct ChunkFeed {
    to: mpsc::Sender<(usize, Vec<f32>)>,
    /// Rows sent so far.
    sent: usize,
}

impl ChunkFeed {
    /// Sends the whole chunks of the first `filled` rows of `obs` (`d` wide) not sent yet, and
    /// with `last` the rest too. A critic that stopped listening (it failed) is not this
    /// side's error: its own result reports it.
    fn send(&mut self, obs: &[f32], d: usize, filled: usize, last: bool) {
        while self.sent < filled && (last || self.sent + VALUE_CHUNK_ROWS <= filled) {
            let end = (self.sent + VALUE_CHUNK_ROWS).min(filled);
            let rows = obs[self.sent * d..end * d].to_vec();
            let _ = self.to.send((self.sent / VALUE_CHUNK_ROWS, rows));
            self.sent = end;
        }
    }
}

/// `steps` steps of one group from its observations `obs` (advanced in place), its noise from
/// `rng`, its finished rows into `feed` when there is one. Runs on one thread: no hand-off per
/// step.
fn collect_group(
    env: &mut dyn EnvGroup,
    obs: &mut [f32],
    rng: &mut Rng,
    steps: usize,
    ctx: &Acting<'_>,
    mut feed: Option<ChunkFeed>,
) -> Result<GroupRollout, TrainError> {
    let n = env.num_agents();
    let (d, a) = ctx.dims;
    let rows = steps * n;
    let mut g = GroupRollout {
        raw: Vec::with_capacity(rows * d),
        rows: Rollout::zeroed(rows, ctx.dims),
        finals: Vec::new(),
        episodes: Vec::new(),
        labels: vec![0.0; if ctx.label { rows * a } else { 0 }],
        label_se: 0.0,
    };
    let ro = &mut g.rows;
    let mut fin = vec![0f32; n * d];
    for t in 0..steps {
        let (r0, r1) = (t * n, (t + 1) * n);
        if ctx.label {
            let labels = &mut g.labels[r0 * a..r1 * a];
            if !env.expert_actions(labels).map_err(TrainError::Env)? {
                return Err(TrainError::Env(
                    "bc.dagger_rows needs an environment with the scripted demonstrator".into(),
                ));
            }
        }
        g.raw.extend_from_slice(obs);
        let o = &mut ro.obs[r0 * d..r1 * d];
        o.copy_from_slice(obs);
        ctx.norm.apply(o);
        let x = Tensor::from_slice(o, (n, d), &Device::Cpu)?;
        if let Some(feed) = feed.as_mut() {
            feed.send(&ro.obs, d, r1, t + 1 == steps);
        }
        let mean = vecs_of(&ctx.policy.net.forward(&x)?)?;
        if ctx.label {
            g.label_se += mean
                .iter()
                .zip(&g.labels[r0 * a..r1 * a])
                .map(|(&m, &l)| ((gaussian::bound(m) - l) as f64).powi(2))
                .sum::<f64>();
        }
        for i in 0..n {
            let row = r0 + i;
            for j in 0..a {
                let u = mean[i * a + j] + ctx.std[j] * rng.normal();
                ro.act_raw[row * a + j] = u;
                ro.act_env[row * a + j] = gaussian::bound(u);
            }
            ro.logp[row] = gaussian::log_prob_scalar(
                &mean[i * a..(i + 1) * a],
                &ctx.log_std,
                &ro.act_raw[row * a..(row + 1) * a],
            ) as f32;
        }
        let eps = env
            .step(
                &ro.act_env[r0 * a..r1 * a],
                obs,
                &mut fin,
                &mut ro.rewards[r0..r1],
                &mut ro.terminated[r0..r1],
                &mut ro.truncated[r0..r1],
            )
            .map_err(TrainError::Env)?;
        g.episodes.extend(eps.into_iter().map(|e| (t, e)));
        for i in 0..n {
            let row = r0 + i;
            if ro.terminated[row] {
                ro.truncated[row] = false;
            } else if ro.truncated[row] {
                let mut f = fin[i * d..(i + 1) * d].to_vec();
                ctx.norm.apply(&mut f);
                g.finals.push((row, f));
            }
        }
    }
    Ok(g)
}

impl Sampler<'_> {
    /// `steps` steps of every agent. With `sample` off the noise is zero (DAgger's BC
    /// learner acts with the mean action it is evaluated and deployed with: sampling noise
    /// keeps a policy moving through states where its mean action would stall, so those states
    /// were never labelled); the noise is drawn either way, so the stream does not depend on it.
    ///
    /// The worlds are split into `groups`, each stepped with its own noise stream on its own
    /// thread for all `steps` (the policy is fixed during a rollout, so nothing needs to cross
    /// threads per step). So every step is normalised with the statistics of the rollout's
    /// start, as ML-Agents does; they take in the rollout's observations at its end, step by
    /// step in the order one thread would have seen them.
    pub fn collect(&mut self, steps: usize, sample: bool) -> Result<Rollout, TrainError> {
        let n = self.env.num_agents();
        let (d, a) = (self.env.obs_dim(), self.env.act_dim());
        let log_std = vecs_of(self.policy.log_std.as_tensor())?;
        let noise = if sample { 1.0 } else { 0.0 };
        let ctx = Acting {
            policy: self.policy,
            norm: self.obs_norm.frozen(),
            std: log_std.iter().map(|l| noise * l.exp()).collect(),
            log_std,
            label: self.dagger.is_some(),
            dims: (d, a),
        };
        let base = self.rng.next_u64();
        let (
            Merged {
                mut ro,
                raw,
                labels,
                finals,
            },
            values,
        ) = run_groups(
            self.env,
            self.obs,
            (&ctx, Some(self.critic)),
            steps,
            (self.groups, base),
            self.threads,
        )?;
        // Two serial loops over the raw observations, independent of each other: side by side.
        let stats = (!self.freeze_norm).then_some(&mut self.obs_norm.stats);
        let dagger = self.dagger.as_deref_mut();
        self.threads.join(
            || {
                if let Some(stats) = stats {
                    for step in raw.chunks_exact(n * d) {
                        stats.update(step);
                    }
                }
            },
            || {
                if let Some(dagger) = dagger {
                    for (o, l) in raw.chunks_exact(n * d).zip(labels.chunks_exact(n * a)) {
                        dagger.push(o, l);
                    }
                }
            },
        );
        // The critic does not change during the rollout, so its values are taken in a few
        // large batches instead of one small forward per step: afterwards, or while the
        // rollout runs when it leaves threads idle.
        ro.values = match values {
            Some(v) => v,
            None => values_of(self.critic, &ro.obs, d, self.threads)?,
        };
        let mut last = self.obs.to_vec();
        ctx.norm.apply(&mut last);
        ro.last_values = values_of(self.critic, &last, d, self.threads)?;
        let final_obs: Vec<f32> = finals.iter().flat_map(|(_, f)| f.iter().copied()).collect();
        for ((row, _), v) in finals
            .iter()
            .zip(values_of(self.critic, &final_obs, d, self.threads)?)
        {
            ro.final_values[*row] = v;
        }
        Ok(ro)
    }
}

/// A whole rollout with what only the sampler needs after it.
struct Merged {
    ro: Rollout,
    /// Raw observations, rows `[t][agent]`.
    raw: Vec<f32>,
    /// DAgger's labels of `raw` (empty without DAgger).
    labels: Vec<f32>,
    /// (row, normalised last observation) of every truncated episode, in row order.
    finals: Vec<(usize, Vec<f32>)>,
}

/// `steps` steps of `env` from `obs` (advanced in place), split into `groups` groups of
/// worlds, group `g`'s noise from stream `g` of `base`, each group on its own thread. When
/// that is one group on several threads and a `critic` is given, the other threads take its
/// values of the rows as the steps fill them ([`values_of`]'s chunks, so the same values),
/// returned beside the rollout; otherwise `None`, for the caller to take afterwards.
fn run_groups(
    env: &mut dyn VecEnv,
    obs: &mut [f32],
    (ctx, critic): (&Acting<'_>, Option<&Mlp>),
    steps: usize,
    (groups, base): (usize, u64),
    threads: &Threads,
) -> Result<(Merged, Option<Vec<f32>>), TrainError> {
    let n = env.num_agents();
    let d = ctx.dims.0;
    let mut obs_left = obs;
    let jobs: Vec<_> = env
        .groups(groups)
        .into_iter()
        .enumerate()
        .map(|(g, env)| {
            let (o, rest) = std::mem::take(&mut obs_left).split_at_mut(env.num_agents() * d);
            obs_left = rest;
            (env, o, Rng::derive(base, g as u64))
        })
        .collect();
    if let (Some(critic), 1, 2..) = (critic, jobs.len(), threads.count()) {
        let (one, values) = group_with_values(jobs, critic, steps, ctx, threads)?;
        return Ok((merge(vec![one], steps, n, ctx.dims, threads), Some(values)));
    }
    let parts = threads.map(jobs, |(mut env, o, mut rng)| {
        collect_group(env.as_mut(), o, &mut rng, steps, ctx, None)
    });
    let parts = parts.into_iter().collect::<Result<Vec<_>, _>>()?;
    Ok((merge(parts, steps, n, ctx.dims, threads), None))
}

/// The one group of `jobs` on one thread of `threads`, and `critic`'s values of its rows on
/// the others, chunk by chunk as the steps fill them. A paper-setting rollout (one world)
/// is one group: on one thread the values took 30 % of its time after the steps
/// (BENCHMARKS.md, stop 40).
fn group_with_values(
    jobs: Vec<(Box<dyn EnvGroup + '_>, &mut [f32], Rng)>,
    critic: &Mlp,
    steps: usize,
    ctx: &Acting<'_>,
    threads: &Threads,
) -> Result<(GroupRollout, Vec<f32>), TrainError> {
    let d = ctx.dims.0;
    let (to, from) = mpsc::channel();
    let lead = Mutex::new(jobs.into_iter().next().map(|job| (job, to)));
    let from = Mutex::new(from);
    let ends = threads.team(|_| {
        // Taken in a statement of its own, so that the lock is not held while the group runs.
        let job = lead.lock().expect("the group").take();
        if let Some(((mut env, o, mut rng), to)) = job {
            let feed = ChunkFeed { to, sent: 0 };
            return Part::Group(Box::new(collect_group(
                env.as_mut(),
                o,
                &mut rng,
                steps,
                ctx,
                Some(feed),
            )));
        }
        let mut done = Vec::new();
        // Ends once the group has sent its last chunk and dropped the sender, on an error or a
        // panic too.
        while let Ok((chunk, rows)) = { from.lock().expect("the rows").recv() } {
            let len = rows.len() / d;
            let x = Tensor::from_vec(rows, (len, d), &Device::Cpu);
            done.push((chunk, x.and_then(|x| vecs_of(&critic.forward(&x)?))));
        }
        Part::Values(done)
    });
    let (mut group, mut chunks) = (None, Vec::new());
    for end in ends {
        match end {
            Part::Group(g) => group = Some((*g)?),
            Part::Values(v) => chunks.extend(v),
        }
    }
    chunks.sort_by_key(|(c, _)| *c);
    let mut values = Vec::new();
    for (_, v) in chunks {
        values.extend(v?);
    }
    Ok((group.expect("one thread ran the group"), values))
}

/// What a thread of [`group_with_values`] did.
enum Part {
    Group(Box<Result<GroupRollout, TrainError>>),
    /// (chunk, the critic's values of its rows).
    Values(Vec<(usize, candle_core::Result<Vec<f32>>)>),
}

/// The groups' rollouts as one buffer, rows `[t][agent]`, with its raw observations, DAgger
/// labels and truncated rows' last observations (in row order), as one thread would have
/// written them. The two observation buffers, nearly all of the bytes, are put together side
/// by side on `threads`: this copy is a serial part of every rollout on several threads.
fn merge(
    parts: Vec<GroupRollout>,
    steps: usize,
    n: usize,
    (d, a): (usize, usize),
    threads: &Threads,
) -> Merged {
    let rows = steps * n;
    let label = parts.iter().any(|p| !p.labels.is_empty());
    let (obs, raw) = threads.join(
        || interleave(&parts, steps, d, |p| &p.rows.obs),
        || interleave(&parts, steps, d, |p| &p.raw),
    );
    let mut ro = Rollout {
        obs,
        act_raw: interleave(&parts, steps, a, |p| &p.rows.act_raw),
        act_env: interleave(&parts, steps, a, |p| &p.rows.act_env),
        logp: interleave(&parts, steps, 1, |p| &p.rows.logp),
        rewards: interleave(&parts, steps, 1, |p| &p.rows.rewards),
        terminated: interleave(&parts, steps, 1, |p| &p.rows.terminated),
        truncated: interleave(&parts, steps, 1, |p| &p.rows.truncated),
        final_values: vec![0.0; rows],
        ..Rollout::default()
    };
    let labels = match label {
        true => interleave(&parts, steps, a, |p| &p.labels),
        false => Vec::new(),
    };
    let mut finals = Vec::new();
    let mut episodes = Vec::new();
    let mut label_se = 0.0;
    let mut first = 0;
    for p in parts {
        let m = p.rows.logp.len() / steps.max(1);
        // Group row `t·m + i` is row `t·n + first + i` of the whole rollout.
        let at = |r: usize| (r / m) * n + first + r % m;
        finals.extend(p.finals.into_iter().map(|(r, f)| (at(r), f)));
        episodes.extend(p.episodes);
        label_se += p.label_se;
        first += m;
    }
    debug_assert_eq!(first, n, "the groups hold every agent");
    finals.sort_by_key(|(r, _)| *r);
    // Stable: within a step, the groups' episodes stay in world order.
    episodes.sort_by_key(|(t, _)| *t);
    ro.episodes = episodes.into_iter().map(|(_, e)| e).collect();
    if label {
        ro.label_mse = Some(label_se / (rows * a) as f64);
    }
    Merged {
        ro,
        raw,
        labels,
        finals,
    }
}

/// One field of the groups' rollouts (`w` values a row) as the whole rollout's: step by step,
/// each group's rows of the step in group order.
fn interleave<T: Copy>(
    parts: &[GroupRollout],
    steps: usize,
    w: usize,
    field: impl Fn(&GroupRollout) -> &[T],
) -> Vec<T> {
    let mut out = Vec::with_capacity(parts.iter().map(|p| field(p).len()).sum());
    for t in 0..steps {
        for p in parts {
            let span = p.rows.logp.len() / steps.max(1) * w;
            out.extend_from_slice(&field(p)[t * span..(t + 1) * span]);
        }
    }
    out
}

/// The rows of one forward of the critic's values ([`values_of`], [`ChunkFeed`]).
const VALUE_CHUNK_ROWS: usize = 256;

/// The critic's value of every row of `obs` (normalised, `d` wide), in chunks of a fixed size
/// side by side: the same values on any number of threads.
fn values_of(
    critic: &Mlp,
    obs: &[f32],
    d: usize,
    threads: &Threads,
) -> Result<Vec<f32>, TrainError> {
    let chunks: Vec<&[f32]> = obs.chunks(VALUE_CHUNK_ROWS * d).collect();
    let values = threads.map(chunks, |c| -> candle_core::Result<Vec<f32>> {
        let x = Tensor::from_slice(c, (c.len() / d, d), &Device::Cpu)?;
        vecs_of(&critic.forward(&x)?)
    });
    let mut out = Vec::with_capacity(obs.len() / d);
    for v in values {
        out.extend(v?);
    }
    Ok(out)
}

/// DAgger for IADRL and GAIL: `steps` steps of the deterministic policy on `env` from `obs`,
/// every state labelled by the demonstrator into `dagger`, in `groups` groups of worlds side
/// by side. Their PPO rollouts must sample, and a mean action can stall where sampling noise
/// moves on, so without this the states the deployed policy reaches would never be labelled.
/// Returns the metric of the steps taken (not counted in `env_steps`).
pub(crate) fn dagger_probe(
    env: &mut dyn VecEnv,
    obs: &mut [f32],
    (policy, obs_norm): (&Policy, &ObsNormalizer),
    dagger: &mut Relabelled,
    (steps, groups): (usize, usize),
    threads: &Threads,
) -> Result<(String, f64), TrainError> {
    let n = env.num_agents();
    let (d, a) = (env.obs_dim(), env.act_dim());
    let ctx = Acting {
        policy,
        norm: obs_norm.frozen(),
        log_std: vec![0.0; a],
        // σ = 0: the action is the bounded mean, what `Policy::act_deterministic` gives.
        std: vec![0.0; a],
        label: true,
        dims: (d, a),
    };
    let (m, _) = run_groups(env, obs, (&ctx, None), steps, (groups, 0), threads)?;
    for (o, l) in m.raw.chunks_exact(n * d).zip(m.labels.chunks_exact(n * a)) {
        dagger.push(o, l);
    }
    Ok((keys::DAGGER_PROBE_STEPS.into(), (steps * n) as f64))
}
