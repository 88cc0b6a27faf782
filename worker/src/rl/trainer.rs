//! The one trainer behind all four algorithms: rollout with the shared policy (eq. 10),
//! discriminator update and reward relabelling (eq. 3, 5, 6), PPO or BC update, metrics,
//! evaluation, checkpoints and policy export.

use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};

use super::bc;
use super::checkpoint;
use super::config::ExperimentConfig;
use super::dagger::Relabelled;
use super::env::{EpisodeStats, VecEnv};
use super::error::{TrainError, check_finite};
use super::eval::{self, EvalReport};
use super::gail::{self, DiscShard, Discriminator};
use super::gaussian;
use super::iadrl::{self, Algorithm};
use super::metrics::{EpisodeSummary, MetricSink, keys};
use super::nn::{AdamW, Mlp};
use super::normalizer::{ObsNormalizer, RewardScaler};
use super::policy::{self, Policy};
use super::ppo;
use super::rng::Rng;
use super::sim_env::SimEnv;
use crate::threads::{Threads, split_ranges};

/// Checkpoint format tag.
pub const CHECKPOINT_FORMAT: &str = "coalition-checkpoint/1";

/// Demonstrations τ_E as flat rows: `obs [n, obs_dim]`, `actions [n, act_dim]` in [−1, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct ExpertData {
    /// Observations, row-major.
    pub obs: Vec<f32>,
    /// Actions, row-major.
    pub actions: Vec<f32>,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
}

impl ExpertData {
    /// Checks the sizes.
    pub fn new(
        obs: Vec<f32>,
        actions: Vec<f32>,
        obs_dim: usize,
        act_dim: usize,
    ) -> Result<Self, TrainError> {
        if obs_dim == 0 || act_dim == 0 || obs.is_empty() {
            return Err(TrainError::Dataset("empty demonstrations".into()));
        }
        if !obs.len().is_multiple_of(obs_dim)
            || !actions.len().is_multiple_of(act_dim)
            || obs.len() / obs_dim != actions.len() / act_dim
        {
            return Err(TrainError::Dataset(format!(
                "observation rows ({} / {obs_dim}) and action rows ({} / {act_dim}) differ",
                obs.len(),
                actions.len()
            )));
        }
        Ok(Self {
            obs,
            actions,
            obs_dim,
            act_dim,
        })
    }

    /// Number of (o, a) pairs.
    pub fn len(&self) -> usize {
        self.obs.len() / self.obs_dim
    }

    /// True when there are no pairs.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// What one iteration did.
#[derive(Debug, Clone, Default)]
pub struct IterationSummary {
    /// Iterations completed (this one included).
    pub iteration: u64,
    /// Env steps so far.
    pub env_steps: u64,
    /// Training episodes that ended in this iteration.
    pub episodes: EpisodeSummary,
    /// Every metric recorded for this iteration, `(key, value)`.
    pub metrics: Vec<(String, f64)>,
    /// Evaluation run at the end of this iteration, if one was due.
    pub eval: Option<EpisodeSummary>,
    /// A checkpoint boundary: save now to resume on the same curve.
    pub checkpoint_due: bool,
    /// The budget is spent.
    pub done: bool,
}

/// The rollout buffer of one iteration (`T × N` rows).
struct Rollout {
    obs: Vec<f32>,
    act_raw: Vec<f32>,
    act_env: Vec<f32>,
    logp: Vec<f32>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    final_values: Vec<f32>,
    last_values: Vec<f32>,
    episodes: Vec<EpisodeStats>,
    /// DAgger: mean squared gap between the deterministic action and the label.
    label_mse: Option<f64>,
}

/// The fewest rows a gradient shard gets: below this a shard's passes are mostly per-op
/// overhead, and a one-row matmul takes gemm's matrix–vector path.
const MIN_SHARD_ROWS: usize = 32;

/// `0..rows` cut into `shards` gradient shards, none under [`MIN_SHARD_ROWS`] rows.
fn shard_ranges(rows: usize, shards: usize) -> Vec<std::ops::Range<usize>> {
    split_ranges(rows, shards.min(rows / MIN_SHARD_ROWS).max(1))
}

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
    /// Gradient shards per minibatch (absent before there were any: one).
    #[serde(default)]
    gradient_shards: Option<usize>,
}

/// The trainer. See the crate docs of `rl` for the algorithms.
pub struct Trainer {
    cfg: ExperimentConfig,
    env: Box<dyn VecEnv>,
    eval_env: Box<dyn VecEnv>,
    obs_dim: usize,
    act_dim: usize,
    agents: usize,
    policy: Policy,
    critic: Mlp,
    opt: AdamW,
    disc: Option<Discriminator>,
    expert: Option<ExpertData>,
    obs_norm: ObsNormalizer,
    freeze_norm: bool,
    reward_scaler: RewardScaler,
    rng: Rng,
    obs: Vec<f32>,
    iteration: u64,
    env_steps: u64,
    episodes: u64,
    needs_reset: bool,
    last_eval: Option<EvalReport>,
    /// DAgger's labelled rollout states (`bc.dagger_rows` > 0).
    dagger: Option<Relabelled>,
    /// The observation of DAgger's deterministic probe on `eval_env` (None: reset it first).
    probe_obs: Option<Vec<f32>>,
    /// Compute threads: worlds and gradient shards side by side.
    threads: Threads,
    /// Shards per PPO and D minibatch: the thread count when the run started, then kept (the
    /// checkpoint stores it), so that a run resumed on other threads continues the same curve.
    gradient_shards: Option<usize>,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("name", &self.cfg.name)
            .field("algorithm", &self.cfg.algorithm)
            .field("iteration", &self.iteration)
            .field("env_steps", &self.env_steps)
            .finish_non_exhaustive()
    }
}

fn vecs_of(t: &Tensor) -> candle_core::Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

impl Trainer {
    /// A trainer on any [`VecEnv`]: `env` for training, `eval_env` for evaluation (both
    /// must have the same observation and action widths), `expert` required unless the
    /// algorithm is PPO. The config is validated first.
    pub fn with_env(
        cfg: ExperimentConfig,
        env: Box<dyn VecEnv>,
        eval_env: Box<dyn VecEnv>,
        expert: Option<ExpertData>,
    ) -> Result<Self, TrainError> {
        cfg.validate()?;
        let (obs_dim, act_dim, agents) = (env.obs_dim(), env.act_dim(), env.num_agents());
        if eval_env.obs_dim() != obs_dim || eval_env.act_dim() != act_dim {
            return Err(TrainError::Env(
                "evaluation environment has other observation/action widths".into(),
            ));
        }
        if agents != cfg.num_agents() {
            return Err(TrainError::Env(format!(
                "environment has {agents} agents, the config num_worlds × env.coalitions = {}",
                cfg.num_agents()
            )));
        }
        let alg = cfg.algorithm;
        let expert = if alg.needs_dataset() {
            let e = expert.ok_or_else(|| {
                TrainError::Dataset(format!("algorithm `{}` needs demonstrations", alg.name()))
            })?;
            if e.obs_dim != obs_dim || e.act_dim != act_dim {
                return Err(TrainError::Dataset(format!(
                    "demonstrations have obs/act widths {}/{}, the environment {obs_dim}/{act_dim}",
                    e.obs_dim, e.act_dim
                )));
            }
            Some(e)
        } else {
            None
        };
        let mut init = Rng::derive(cfg.seed, 2);
        let n = &cfg.networks;
        let policy = Policy::new(
            obs_dim,
            &n.policy.hidden(),
            act_dim,
            cfg.ppo.init_log_std,
            &mut init,
        )?;
        let critic = Mlp::new(obs_dim, &n.critic.hidden(), 1, 1.0, &mut init)?;
        let lr = if alg == Algorithm::Bc {
            cfg.bc.learning_rate
        } else {
            cfg.ppo.learning_rate
        };
        let mut all = policy.vars();
        all.extend(critic.vars());
        let opt = AdamW::for_vars(&all, lr, cfg.ppo.adam_eps, 0.0);
        let disc = if alg.uses_discriminator() {
            let net = Mlp::new(
                obs_dim + act_dim,
                &n.discriminator.hidden(),
                1,
                1.0,
                &mut init,
            )?;
            let opt = AdamW::for_vars(&net.vars(), cfg.discriminator.learning_rate, 1e-8, 0.0);
            Some(Discriminator { net, opt })
        } else {
            None
        };
        let mut obs_norm = ObsNormalizer::new(obs_dim, cfg.ppo.obs_clip);
        obs_norm.var_floor = cfg.ppo.obs_var_floor;
        // BC never sees its own data distribution in training: normalise with τ_E's statistics.
        // IADRL and GAIL mix τ_E's statistics into the rollouts' (`ObsNormalizer` says why).
        let freeze_norm = alg == Algorithm::Bc;
        if let Some(e) = &expert {
            let mut anchor = super::normalizer::RunningMeanStd::new(obs_dim);
            anchor.update(&e.obs);
            if freeze_norm {
                obs_norm.stats = anchor;
            } else {
                obs_norm.anchor = Some(anchor);
            }
        }
        let reward_scaler = RewardScaler::new(agents, cfg.ppo.gamma);
        Ok(Self {
            rng: Rng::derive(cfg.seed, 1),
            env,
            eval_env,
            obs_dim,
            act_dim,
            agents,
            policy,
            critic,
            opt,
            disc,
            expert,
            obs_norm,
            freeze_norm,
            reward_scaler,
            obs: vec![0.0; agents * obs_dim],
            iteration: 0,
            env_steps: 0,
            episodes: 0,
            needs_reset: true,
            last_eval: None,
            dagger: (cfg.bc.dagger_rows > 0)
                .then(|| Relabelled::new(cfg.bc.dagger_rows, obs_dim, act_dim)),
            probe_obs: None,
            threads: Threads::single(),
            gradient_shards: None,
            cfg,
        })
    }

    /// Runs on `threads` from now on: the worlds of both environments stepped side by side
    /// (same results as one thread) and, from the first iteration of a fresh run, minibatches
    /// cut into one gradient shard per thread (results depend on the shard count only).
    pub fn set_threads(&mut self, threads: Threads) {
        self.env.set_threads(&threads);
        self.eval_env.set_threads(&threads);
        self.threads = threads;
    }

    /// Fixes the gradient shards per minibatch instead of taking the thread count (tests:
    /// runs on different thread counts with equal shards give equal results).
    pub fn set_gradient_shards(&mut self, shards: usize) {
        self.gradient_shards = Some(shards.max(1));
    }

    /// The run's gradient shards per minibatch: fixed at the first update.
    fn gradient_shards(&mut self) -> usize {
        *self.gradient_shards.get_or_insert(self.threads.count())
    }

    /// A trainer on the simulator for `cfg`. τ_E is `dataset` when given (checked against the
    /// observation layout), else the spec's `dataset.path`, else recorded in-process with the
    /// scripted demonstrator; PPO needs none.
    pub fn new(
        cfg: ExperimentConfig,
        dataset: Option<crate::demo::Dataset>,
    ) -> Result<Self, TrainError> {
        cfg.validate()?;
        let expert = match dataset {
            Some(ds) if cfg.algorithm.needs_dataset() => {
                Some(super::data::from_dataset(&ds, &cfg.env)?)
            }
            Some(_) => None,
            None => super::data::load_expert(&cfg)?,
        };
        Self::for_sim(cfg, expert)
    }

    /// [`Trainer::new`] (recording or loading τ_E as it does), then the state of the
    /// checkpoint at `path`.
    pub fn resume(cfg: ExperimentConfig, path: &Path) -> Result<Self, TrainError> {
        let mut t = Self::new(cfg, None)?;
        t.load_checkpoint(path)?;
        Ok(t)
    }

    /// A trainer on the simulator: `num_worlds` worlds of `cfg.env` for training and one world
    /// for evaluation. `expert` is τ_E (required unless PPO).
    pub fn for_sim(cfg: ExperimentConfig, expert: Option<ExpertData>) -> Result<Self, TrainError> {
        cfg.validate()?;
        let env = SimEnv::new(cfg.env.clone(), cfg.num_worlds).map_err(TrainError::Env)?;
        let eval_env = SimEnv::new(cfg.env.clone(), 1).map_err(TrainError::Env)?;
        let agents = cfg.num_agents();
        let mut t = Self::with_env(cfg, Box::new(env), Box::new(eval_env), expert)?;
        t.agents = agents;
        Ok(t)
    }

    /// The config.
    pub fn config(&self) -> &ExperimentConfig {
        &self.cfg
    }

    /// Iterations completed.
    pub fn iteration(&self) -> u64 {
        self.iteration
    }

    /// Env (coalition) steps taken.
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// True once the budget is spent.
    pub fn is_done(&self) -> bool {
        self.env_steps >= self.cfg.budget_env_steps
    }

    /// The policy.
    pub fn policy(&self) -> &Policy {
        &self.policy
    }

    /// The observation normaliser.
    pub fn obs_normalizer(&self) -> &ObsNormalizer {
        &self.obs_norm
    }

    /// The latest evaluation, if any.
    pub fn last_eval(&self) -> Option<&EvalReport> {
        self.last_eval.as_ref()
    }

    fn reset_seed(&self) -> u64 {
        Rng::derive(self.cfg.seed, 1000 + self.iteration).next_u64()
    }

    /// Runs one iteration (Algorithm 1, lines 3–6, or a BC step) and reports its metrics to
    /// `sink` at step [`Trainer::env_steps`].
    pub fn run_iteration(
        &mut self,
        sink: &mut dyn MetricSink,
    ) -> Result<IterationSummary, TrainError> {
        let threads = self.threads.clone();
        threads.install(|| self.iterate(sink))
    }

    /// [`run_iteration`](Self::run_iteration), on the calling thread.
    fn iterate(&mut self, sink: &mut dyn MetricSink) -> Result<IterationSummary, TrainError> {
        let started = Instant::now();
        if self.needs_reset {
            let seed = self.reset_seed();
            self.env
                .reset(seed, &mut self.obs)
                .map_err(TrainError::Env)?;
            self.reward_scaler.returns.iter_mut().for_each(|r| *r = 0.0);
            self.needs_reset = false;
        }
        let alg = self.cfg.algorithm;
        let mut metrics: Vec<(String, f64)> = Vec::new();
        let it = self.iteration;
        // Learning-rate annealing (CleanRL: frac = 1 − (iteration − 1) / num_iterations).
        if self.cfg.ppo.anneal_lr && alg != Algorithm::Bc {
            let frac = 1.0 - it as f64 / self.cfg.num_iterations() as f64;
            self.opt.lr = frac.max(0.0) * self.cfg.ppo.learning_rate;
        }
        metrics.push((keys::LEARNING_RATE.into(), self.opt.lr));
        if let Some(last) = self.cfg.ppo.final_log_std
            && alg != Algorithm::Bc
        {
            // Scheduled, not learned: whatever the last update did to log σ is overwritten.
            let frac = (it as f64 / self.cfg.num_iterations() as f64).min(1.0);
            let init = self.cfg.ppo.init_log_std;
            let v = init + frac * (last - init);
            self.policy
                .log_std
                .set(&Tensor::full(v as f32, self.act_dim, &Device::Cpu)?)?;
        }
        if it == 0 && self.cfg.bc.pretrain_updates > 0 && alg != Algorithm::Bc {
            self.pretrain(&mut metrics)?;
        }

        // Algorithm 1 line 3: sample with π.
        let mut ro = self.rollout()?;
        let ep = EpisodeSummary::from_episodes(&ro.episodes);
        let r_ex_mean = ro.rewards.iter().map(|&r| r as f64).sum::<f64>() / ro.rewards.len() as f64;
        metrics.push((keys::REWARD_EXTRINSIC.into(), r_ex_mean));
        if let Some(m) = ro.label_mse {
            metrics.push((keys::DAGGER_LABEL_MSE.into(), m));
        }

        match alg {
            Algorithm::Bc => self.bc_update(&mut metrics)?,
            _ => {
                if self.dagger.is_some() {
                    self.dagger_probe(&mut metrics)?;
                }
                // Line 4: D by ascending eq. (3); then eq. (5), (6) relabel the rollout.
                let beta = self.cfg.effective_beta();
                if self.disc.is_some() && self.expert.is_some() {
                    let r_im = self.discriminator_update(&ro, &mut metrics)?;
                    let m = r_im.iter().map(|&r| r as f64).sum::<f64>() / r_im.len() as f64;
                    metrics.push((
                        keys::REWARD_IMITATION.into(),
                        check_finite(keys::REWARD_IMITATION, m, it)?,
                    ));
                    for (r, im) in ro.rewards.iter_mut().zip(&r_im) {
                        // eq. (5): r_au = β·r_im + (1−β)·r_ex
                        *r = iadrl::augmented_reward(beta, *im, *r);
                    }
                }
                if self.cfg.ppo.norm_reward {
                    let n = self.agents;
                    for t in 0..self.cfg.ppo.rollout_steps {
                        let done: Vec<bool> = (0..n)
                            .map(|a| ro.terminated[t * n + a] || ro.truncated[t * n + a])
                            .collect();
                        self.reward_scaler
                            .scale(&mut ro.rewards[t * n..(t + 1) * n], &done);
                    }
                }
                // Lines 5–6: critic (eq. 7 on GAE returns) and policy (eq. 8).
                self.ppo_update(&ro, &mut metrics)?;
            }
        }

        self.iteration += 1;
        self.episodes += ep.episodes as u64;
        let ci = self.cfg.checkpoint_interval;
        let checkpoint_due = ci > 0 && self.iteration.is_multiple_of(ci);
        if checkpoint_due {
            // Re-seed at every checkpoint boundary so that a run resumed from here continues
            // the same curve as the uninterrupted one (episodes in flight are dropped).
            self.needs_reset = true;
            self.probe_obs = None;
        }
        let done = self.is_done();
        let ei = self.cfg.eval_interval;
        let eval_due = done || (ei > 0 && self.iteration.is_multiple_of(ei));
        let mut eval_summary = None;
        if eval_due {
            let seed = Rng::derive(self.cfg.seed, 7).next_u64();
            let rep = self.evaluate(self.cfg.eval_episodes, seed, false)?;
            let s = rep.summary.clone();
            metrics.push((keys::EVAL_COMPLETION_RATE.into(), s.completion_rate));
            metrics.push((keys::EVAL_RETURN.into(), s.mean_return));
            metrics.push((keys::EVAL_LENGTH.into(), s.mean_steps));
            metrics.push((keys::EVAL_COLLISIONS_UGV.into(), s.collisions_ugv));
            metrics.push((keys::EVAL_COLLISIONS_UAV.into(), s.collisions_uav));
            eval_summary = Some(s);
            self.last_eval = Some(rep);
        }
        if ep.episodes > 0 {
            for (k, v) in ep.train_metrics() {
                metrics.push((k.into(), v));
            }
        }
        let secs = started.elapsed().as_secs_f64().max(1e-9);
        metrics.push((
            keys::SPS.into(),
            self.cfg.steps_per_iteration() as f64 / secs,
        ));
        for (k, v) in &metrics {
            sink.record(self.env_steps, k, *v);
        }
        Ok(IterationSummary {
            iteration: self.iteration,
            env_steps: self.env_steps,
            episodes: ep,
            metrics,
            eval: eval_summary,
            checkpoint_due,
            done,
        })
    }

    /// Rollout of `rollout_steps` steps of every agent with the stochastic policy.
    fn rollout(&mut self) -> Result<Rollout, TrainError> {
        let (t_len, n, d, a) = (
            self.cfg.ppo.rollout_steps,
            self.agents,
            self.obs_dim,
            self.act_dim,
        );
        let rows = t_len * n;
        let mut ro = Rollout {
            obs: vec![0.0; rows * d],
            act_raw: vec![0.0; rows * a],
            act_env: vec![0.0; rows * a],
            logp: vec![0.0; rows],
            values: Vec::new(),
            rewards: vec![0.0; rows],
            terminated: vec![false; rows],
            truncated: vec![false; rows],
            final_values: vec![0.0; rows],
            last_values: vec![0.0; n],
            episodes: Vec::new(),
            label_mse: None,
        };
        let log_std = vecs_of(self.policy.log_std.as_tensor())?;
        // DAgger's learner acts with its deterministic action, the one evaluated and deployed:
        // sampling noise keeps a policy moving through states where its mean action would
        // stall, so those states were never labelled. PPO's rollouts must sample.
        let noise = if self.cfg.algorithm == Algorithm::Bc && self.dagger.is_some() {
            0.0
        } else {
            1.0
        };
        let std: Vec<f32> = log_std.iter().map(|l| noise * l.exp()).collect();
        let mut next = vec![0f32; n * d];
        let mut fin = vec![0f32; n * d];
        let mut rew = vec![0f32; n];
        let mut term = vec![false; n];
        let mut trunc = vec![false; n];
        let mut final_rows: Vec<usize> = Vec::new();
        let mut final_obs: Vec<f32> = Vec::new();
        let mut labels = vec![0f32; if self.dagger.is_some() { n * a } else { 0 }];
        let mut label_se = 0.0;
        for t in 0..t_len {
            if let Some(dagger) = &mut self.dagger {
                if !self
                    .env
                    .expert_actions(&mut labels)
                    .map_err(TrainError::Env)?
                {
                    return Err(TrainError::Env(
                        "bc.dagger_rows needs an environment with the scripted demonstrator".into(),
                    ));
                }
                dagger.push(&self.obs, &labels);
            }
            if !self.freeze_norm {
                self.obs_norm.stats.update(&self.obs);
            }
            let o = &mut ro.obs[t * n * d..(t + 1) * n * d];
            o.copy_from_slice(&self.obs);
            self.obs_norm.normalize(o);
            let x = Tensor::from_slice(o, (n, d), &Device::Cpu)?;
            let mean = vecs_of(&self.policy.net.forward(&x)?)?;
            if self.dagger.is_some() {
                label_se += mean
                    .iter()
                    .zip(&labels)
                    .map(|(&m, &l)| ((gaussian::bound(m) - l) as f64).powi(2))
                    .sum::<f64>();
            }
            for i in 0..n {
                let row = t * n + i;
                for j in 0..a {
                    let u = mean[i * a + j] + std[j] * self.rng.normal();
                    ro.act_raw[row * a + j] = u;
                    ro.act_env[row * a + j] = gaussian::bound(u);
                }
                ro.logp[row] = gaussian::log_prob_scalar(
                    &mean[i * a..(i + 1) * a],
                    &log_std,
                    &ro.act_raw[row * a..(row + 1) * a],
                ) as f32;
            }
            let eps = self
                .env
                .step(
                    &ro.act_env[t * n * a..(t + 1) * n * a],
                    &mut next,
                    &mut fin,
                    &mut rew,
                    &mut term,
                    &mut trunc,
                )
                .map_err(TrainError::Env)?;
            ro.episodes.extend(eps);
            for i in 0..n {
                let row = t * n + i;
                ro.rewards[row] = rew[i];
                ro.terminated[row] = term[i];
                ro.truncated[row] = trunc[i] && !term[i];
                if ro.truncated[row] {
                    let mut f = fin[i * d..(i + 1) * d].to_vec();
                    self.obs_norm.normalize(&mut f);
                    final_rows.push(row);
                    final_obs.extend(f);
                }
            }
            self.obs.copy_from_slice(&next);
            self.env_steps += n as u64;
        }
        // The critic does not change during the rollout, so its values are taken afterwards
        // in a few large batches instead of one small forward per step.
        ro.values = self.values_of(&ro.obs)?;
        let mut last = self.obs.clone();
        self.obs_norm.normalize(&mut last);
        ro.last_values = self.values_of(&last)?;
        for (row, v) in final_rows.into_iter().zip(self.values_of(&final_obs)?) {
            ro.final_values[row] = v;
        }
        if self.dagger.is_some() {
            ro.label_mse = Some(label_se / (rows * a) as f64);
        }
        Ok(ro)
    }

    /// The critic's value of every row of `obs` (normalised), in chunks of a fixed size side
    /// by side: the same values on any number of threads.
    fn values_of(&self, obs: &[f32]) -> Result<Vec<f32>, TrainError> {
        const CHUNK_ROWS: usize = 256;
        let (d, critic) = (self.obs_dim, &self.critic);
        let chunks: Vec<&[f32]> = obs.chunks(CHUNK_ROWS * d).collect();
        let values = self
            .threads
            .map(chunks, |c| -> candle_core::Result<Vec<f32>> {
                let x = Tensor::from_slice(c, (c.len() / d, d), &Device::Cpu)?;
                vecs_of(&critic.forward(&x)?)
            });
        let mut out = Vec::with_capacity(obs.len() / d);
        for v in values {
            out.extend(v?);
        }
        Ok(out)
    }

    /// DAgger for IADRL and GAIL: `rollout_steps` steps of the deterministic policy on the
    /// evaluation environment, every state labelled by the demonstrator. Their PPO rollouts
    /// must sample, and a mean action can stall where sampling noise moves on, so without this
    /// the states the deployed policy reaches would never be labelled. These steps are not
    /// counted in `env_steps`; `charts/dagger_probe_steps` reports them.
    fn dagger_probe(&mut self, metrics: &mut Vec<(String, f64)>) -> Result<(), TrainError> {
        let (d, a) = (self.obs_dim, self.act_dim);
        let n = self.eval_env.num_agents();
        let mut obs = match self.probe_obs.take() {
            Some(o) => o,
            None => {
                let mut o = vec![0f32; n * d];
                let seed = Rng::derive(self.cfg.seed, 9 + self.iteration).next_u64();
                self.eval_env.reset(seed, &mut o).map_err(TrainError::Env)?;
                o
            }
        };
        let (mut fin, mut rew) = (vec![0f32; n * d], vec![0f32; n]);
        let (mut term, mut trunc) = (vec![false; n], vec![false; n]);
        let mut labels = vec![0f32; n * a];
        let steps = self.cfg.ppo.rollout_steps;
        for _ in 0..steps {
            self.eval_env
                .expert_actions(&mut labels)
                .map_err(TrainError::Env)?;
            if let Some(dagger) = &mut self.dagger {
                dagger.push(&obs, &labels);
            }
            let mut x = obs.clone();
            self.obs_norm.normalize(&mut x);
            let act = self.policy.act_deterministic(&x, n)?;
            self.eval_env
                .step(&act, &mut obs, &mut fin, &mut rew, &mut term, &mut trunc)
                .map_err(TrainError::Env)?;
        }
        self.probe_obs = Some(obs);
        metrics.push((keys::DAGGER_PROBE_STEPS.into(), (steps * n) as f64));
        Ok(())
    }

    /// Discriminator inputs `[obs ‖ action]` for the given rows.
    fn disc_rows(obs: &[f32], act: &[f32], d: usize, a: usize, rows: &[usize]) -> Vec<f32> {
        let mut x = Vec::with_capacity(rows.len() * (d + a));
        for &r in rows {
            x.extend_from_slice(&obs[r * d..(r + 1) * d]);
            x.extend_from_slice(&act[r * a..(r + 1) * a]);
        }
        x
    }

    /// Discriminator inputs `[obs ‖ action]` for τ_E's rows `idx`, observations normalised.
    /// Only these rows are normalised: normalising all of τ_E every iteration took a twentieth
    /// of a training run, and normalisation is row by row, so the inputs are the same.
    fn expert_disc_rows(norm: &ObsNormalizer, expert: &ExpertData, idx: &[usize]) -> Vec<f32> {
        let (d, a) = (expert.obs_dim, expert.act_dim);
        let mut obs = Vec::with_capacity(idx.len() * d);
        for &r in idx {
            obs.extend_from_slice(&expert.obs[r * d..(r + 1) * d]);
        }
        norm.normalize(&mut obs);
        let mut x = Vec::with_capacity(idx.len() * (d + a));
        for (k, &r) in idx.iter().enumerate() {
            x.extend_from_slice(&obs[k * d..(k + 1) * d]);
            x.extend_from_slice(&expert.actions[r * a..(r + 1) * a]);
        }
        x
    }

    /// Algorithm 1 line 4, then the imitation reward of every rollout row (eq. 6).
    fn discriminator_update(
        &mut self,
        ro: &Rollout,
        metrics: &mut Vec<(String, f64)>,
    ) -> Result<Vec<f32>, TrainError> {
        let (d, a) = (self.obs_dim, self.act_dim);
        let shards = self.gradient_shards();
        let expert = self
            .expert
            .as_ref()
            .ok_or_else(|| TrainError::Dataset("no demonstrations".into()))?;
        let m = expert.len();
        let rows = ro.logp.len();
        let dc = &self.cfg.discriminator;
        let mb = rows.div_ceil(dc.num_minibatches).max(1);
        let gp_w = dc.gradient_penalty;
        let disc = self.disc.as_mut().expect("discriminator present");
        let mut perm: Vec<usize> = (0..rows).collect();
        let (mut loss, mut gp, mut es, mut ps, mut k) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for _ in 0..dc.update_epochs {
            self.rng.shuffle(&mut perm);
            for chunk in perm.chunks(mb) {
                let b = chunk.len();
                let eidx: Vec<usize> = (0..b).map(|_| self.rng.below(m)).collect();
                let alpha: Vec<f32> = (0..b).map(|_| self.rng.next_f64() as f32).collect();
                let shards = shard_ranges(b, shards)
                    .into_iter()
                    .map(|r| -> Result<DiscShard, TrainError> {
                        let xp = Self::disc_rows(&ro.obs, &ro.act_env, d, a, &chunk[r.clone()]);
                        let xe = Self::expert_disc_rows(&self.obs_norm, expert, &eidx[r.clone()]);
                        let rows = r.len();
                        Ok(DiscShard {
                            policy_x: Tensor::from_vec(xp, (rows, d + a), &Device::Cpu)?,
                            expert_x: Tensor::from_vec(xe, (rows, d + a), &Device::Cpu)?,
                            alpha: alpha[r].to_vec(),
                        })
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                let s = disc.train_sharded(&shards, gp_w, &self.threads)?;
                check_finite(keys::DISC_LOSS, s.loss, self.iteration)?;
                check_finite(keys::GRADIENT_PENALTY, s.gradient_penalty, self.iteration)?;
                loss += s.loss;
                gp += s.gradient_penalty;
                es += s.expert_score;
                ps += s.policy_score;
                k += 1.0;
            }
        }
        metrics.push((keys::DISC_LOSS.into(), loss / k));
        metrics.push((keys::GRADIENT_PENALTY.into(), gp / k));
        metrics.push((keys::DISC_EXPERT_SCORE.into(), es / k));
        metrics.push((keys::DISC_POLICY_SCORE.into(), ps / k));
        let form = dc.reward_form;
        let mut r_im = Vec::with_capacity(rows);
        let all: Vec<usize> = (0..rows).collect();
        for chunk in all.chunks(4096) {
            let x = Self::disc_rows(&ro.obs, &ro.act_env, d, a, chunk);
            let x = Tensor::from_vec(x, (chunk.len(), d + a), &Device::Cpu)?;
            r_im.extend(
                disc.logits(&x)?
                    .into_iter()
                    .map(|z| gail::imitation_reward(z, form)),
            );
        }
        Ok(r_im)
    }

    /// Algorithm 1 lines 5–6: GAE, then epochs × minibatches of the PPO loss.
    /// τ_E and DAgger's rows feed only the BC term (`bc.regularization`).
    fn ppo_update(
        &mut self,
        ro: &Rollout,
        metrics: &mut Vec<(String, f64)>,
    ) -> Result<(), TrainError> {
        let (n, d, a) = (self.agents, self.obs_dim, self.act_dim);
        let p = self.cfg.ppo.clone();
        let (adv, ret) = ppo::gae(
            &ro.rewards,
            &ro.values,
            &ro.final_values,
            &ro.last_values,
            &ro.terminated,
            &ro.truncated,
            n,
            p.gamma,
            p.gae_lambda,
        );
        let rows = adv.len();
        let mb = rows.div_ceil(p.num_minibatches).max(1);
        let mut perm: Vec<usize> = (0..rows).collect();
        let it = self.iteration;
        let bc_coef = self.cfg.bc.regularization;
        let bc_term = bc_coef > 0.0 && self.expert.is_some();
        let shards = self.gradient_shards();
        let mut acc = [0f64; 6];
        let mut k = 0.0;
        for _ in 0..p.update_epochs {
            self.rng.shuffle(&mut perm);
            for chunk in perm.chunks(mb) {
                let b = chunk.len();
                let mut xo = Vec::with_capacity(b * d);
                let mut xa = Vec::with_capacity(b * a);
                let (mut lp, mut ad, mut rt, mut vo) = (
                    Vec::with_capacity(b),
                    Vec::with_capacity(b),
                    Vec::with_capacity(b),
                    Vec::with_capacity(b),
                );
                for &r in chunk {
                    xo.extend_from_slice(&ro.obs[r * d..(r + 1) * d]);
                    xa.extend_from_slice(&ro.act_raw[r * a..(r + 1) * a]);
                    lp.push(ro.logp[r]);
                    ad.push(adv[r]);
                    rt.push(ret[r]);
                    vo.push(ro.values[r]);
                }
                if p.norm_adv {
                    ppo::normalize_advantages(&mut ad);
                }
                let expert = if bc_term {
                    Some(self.expert_rows(b)?)
                } else {
                    None
                };
                // Shards of the minibatch, expert rows cut at the same places.
                let dev = &Device::Cpu;
                let shards = shard_ranges(b, shards)
                    .into_iter()
                    .map(|r| -> candle_core::Result<ppo::Minibatch> {
                        let rows = r.len();
                        let part = |v: &[f32], w: usize| v[r.start * w..r.end * w].to_vec();
                        Ok(ppo::Minibatch {
                            expert: match &expert {
                                Some((eo, ea)) => Some((
                                    Tensor::from_vec(part(eo, d), (rows, d), dev)?,
                                    Tensor::from_vec(part(ea, a), (rows, a), dev)?,
                                    bc_coef,
                                )),
                                None => None,
                            },
                            obs: Tensor::from_vec(part(&xo, d), (rows, d), dev)?,
                            actions: Tensor::from_vec(part(&xa, a), (rows, a), dev)?,
                            old_logp: Tensor::from_vec(part(&lp, 1), rows, dev)?,
                            adv: Tensor::from_vec(part(&ad, 1), rows, dev)?,
                            returns: Tensor::from_vec(part(&rt, 1), rows, dev)?,
                            old_values: Tensor::from_vec(part(&vo, 1), rows, dev)?,
                        })
                    })
                    .collect::<candle_core::Result<Vec<_>>>()?;
                let st = ppo::update_sharded(
                    &self.policy,
                    &self.critic,
                    &mut self.opt,
                    &shards,
                    &p,
                    &self.threads,
                )?;
                check_finite(keys::POLICY_LOSS, st.policy_loss, it)?;
                check_finite(keys::VALUE_LOSS, st.value_loss, it)?;
                check_finite(keys::GRAD_NORM, st.grad_norm, it)?;
                acc[0] += st.policy_loss;
                acc[1] += st.value_loss;
                acc[2] += st.entropy;
                acc[3] += st.approx_kl;
                acc[4] += st.clip_frac;
                acc[5] += st.grad_norm;
                k += 1.0;
            }
        }
        let var = |x: &mut dyn Iterator<Item = f64>| {
            let v: Vec<f64> = x.collect();
            let m = v.iter().sum::<f64>() / v.len() as f64;
            v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64
        };
        let var_y = var(&mut ret.iter().map(|&x| x as f64));
        let var_res = var(&mut ret.iter().zip(&ro.values).map(|(&r, &v)| (r - v) as f64));
        let ev = if var_y == 0.0 {
            f64::NAN
        } else {
            1.0 - var_res / var_y
        };
        metrics.push((keys::POLICY_LOSS.into(), acc[0] / k));
        metrics.push((keys::VALUE_LOSS.into(), acc[1] / k));
        metrics.push((keys::ENTROPY.into(), acc[2] / k));
        metrics.push((keys::APPROX_KL.into(), acc[3] / k));
        metrics.push((keys::CLIPFRAC.into(), acc[4] / k));
        metrics.push((keys::GRAD_NORM.into(), acc[5] / k));
        if ev.is_finite() {
            metrics.push((keys::EXPLAINED_VARIANCE.into(), ev));
        }
        Ok(())
    }

    fn demonstrations(&self) -> Result<&ExpertData, TrainError> {
        self.expert
            .as_ref()
            .ok_or_else(|| TrainError::Dataset("no demonstrations".into()))
    }

    /// τ_E's observations, normalised (what D sees as the expert's).
    fn normalized_expert_obs(&self) -> Result<Vec<f32>, TrainError> {
        let mut obs = self.demonstrations()?.obs.clone();
        self.obs_norm.normalize(&mut obs);
        Ok(obs)
    }

    /// How many rows the BC losses sample: τ_E's, then DAgger's labelled rollout states.
    fn bc_row_count(&self) -> Result<usize, TrainError> {
        Ok(self.demonstrations()?.len() + self.dagger.as_ref().map_or(0, |g| g.len()))
    }

    /// A random minibatch of `b` of the BC rows (τ_E, then DAgger's): normalised observations
    /// `[b, obs]` and the expert actions (as a tensor `[b, act]` and as a vector).
    fn expert_batch(&mut self, b: usize) -> Result<(Tensor, Tensor, Vec<f32>), TrainError> {
        let (d, a) = (self.obs_dim, self.act_dim);
        let (xo, xa) = self.expert_rows(b)?;
        let xo = Tensor::from_vec(xo, (b, d), &Device::Cpu)?;
        let xa_t = Tensor::from_slice(&xa, (b, a), &Device::Cpu)?;
        Ok((xo, xa_t, xa))
    }

    /// [`expert_batch`](Self::expert_batch) as row-major vectors. Only the minibatch is
    /// normalised: DAgger's rows run to hundreds of thousands, and copying and normalising
    /// all of them every iteration took half of a training run's time.
    fn expert_rows(&mut self, b: usize) -> Result<(Vec<f32>, Vec<f32>), TrainError> {
        let (d, a) = (self.obs_dim, self.act_dim);
        let m = self.bc_row_count()?;
        let expert = self.expert.as_ref().expect("bc_row_count checked it");
        let (dagger_obs, dagger_actions) = self
            .dagger
            .as_ref()
            .map_or((&[][..], &[][..]), |g| g.rows());
        let e = expert.len();
        let mut xo = Vec::with_capacity(b * d);
        let mut xa = Vec::with_capacity(b * a);
        for _ in 0..b {
            let r = self.rng.below(m);
            let (obs, actions, k) = if r < e {
                (&expert.obs[..], &expert.actions[..], r)
            } else {
                (dagger_obs, dagger_actions, r - e)
            };
            xo.extend_from_slice(&obs[k * d..(k + 1) * d]);
            xa.extend_from_slice(&actions[k * a..(k + 1) * a]);
        }
        self.obs_norm.normalize(&mut xo);
        Ok((xo, xa))
    }

    /// BC warm start (`bc.pretrain_updates`, IADRL and GAIL): least-squares fit of the policy
    /// mean to τ_E before the first rollout. log σ keeps its initial value, so PPO still
    /// explores around the demonstrator's behaviour; before any rollout the normaliser applies
    /// τ_E's statistics alone. Its optimiser is thrown away afterwards: PPO's AdamW starts
    /// fresh, as without a warm start.
    fn pretrain(&mut self, metrics: &mut Vec<(String, f64)>) -> Result<(), TrainError> {
        let updates = self.cfg.bc.pretrain_updates;
        let b = self.cfg.bc.batch_size.min(self.demonstrations()?.len());
        let mut opt = AdamW::for_vars(
            &self.policy.net.vars(),
            self.cfg.bc.learning_rate,
            self.cfg.ppo.adam_eps,
            0.0,
        );
        let mut mse = 0.0;
        for _ in 0..updates {
            let (xo, xa, _) = self.expert_batch(b)?;
            let loss = (self.policy.net.forward(&xo)? - xa)?.sqr()?.mean_all()?;
            mse = check_finite(keys::BC_PRETRAIN_MSE, loss.to_scalar::<f32>()? as f64, 0)?;
            let grads = loss.backward()?;
            opt.step(
                &self.policy.net.vars(),
                &grads,
                Some(self.cfg.ppo.max_grad_norm),
            )?;
        }
        metrics.push((keys::BC_PRETRAIN_MSE.into(), mse));
        Ok(())
    }

    /// BC: `updates_per_iteration` minibatch steps of the negative log-likelihood on τ_E.
    fn bc_update(&mut self, metrics: &mut Vec<(String, f64)>) -> Result<(), TrainError> {
        let b = self.cfg.bc.batch_size.min(self.bc_row_count()?);
        let bcfg = self.cfg.bc.clone();
        let it = self.iteration;
        let (mut loss_acc, mut mse_acc) = (0.0, 0.0);
        for _ in 0..bcfg.updates_per_iteration {
            let (xo, xa_t, xa) = self.expert_batch(b)?;
            let mean = self.policy.net.forward(&xo)?;
            let loss = bc::bc_loss(&mean, self.policy.log_std.as_tensor(), &xa_t)?;
            let lv = check_finite(keys::BC_LOSS, loss.to_scalar::<f32>()? as f64, it)?;
            mse_acc += bc::action_mse(&vecs_of(&mean)?, &xa);
            let grads = loss.backward()?;
            let vars = self.policy.vars();
            let gn = self
                .opt
                .step(&vars, &grads, Some(self.cfg.ppo.max_grad_norm))?;
            check_finite(keys::GRAD_NORM, gn, it)?;
            loss_acc += lv;
        }
        let k = bcfg.updates_per_iteration as f64;
        metrics.push((keys::BC_LOSS.into(), loss_acc / k));
        metrics.push((keys::BC_ACTION_MSE.into(), mse_acc / k));
        Ok(())
    }

    /// Action MSE of the deterministic policy on all of τ_E (the BC learning test's figure).
    pub fn expert_action_mse(&self) -> Result<f64, TrainError> {
        let expert = self.demonstrations()?;
        let e_obs = self.normalized_expert_obs()?;
        let means = self.policy.means(&e_obs, expert.len())?;
        Ok(bc::action_mse(&means, &expert.actions))
    }

    /// Mean D(o, a) on τ_E and on `k` uniformly random actions at τ_E's observations (the
    /// discriminator learning test's figure). `None` without a discriminator.
    pub fn discriminator_scores(&mut self, k: usize) -> Result<Option<(f64, f64)>, TrainError> {
        let (Some(disc), Some(expert)) = (&self.disc, &self.expert) else {
            return Ok(None);
        };
        let (d, a) = (self.obs_dim, self.act_dim);
        let e_obs = self.normalized_expert_obs()?;
        let m = expert.len();
        let mut rng = Rng::derive(self.cfg.seed, 99);
        let idx: Vec<usize> = (0..k).map(|_| rng.below(m)).collect();
        let xe = Self::disc_rows(&e_obs, &expert.actions, d, a, &idx);
        let rand_act: Vec<f32> = (0..m * a)
            .map(|_| rng.next_f64() as f32 * 2.0 - 1.0)
            .collect();
        let xr = Self::disc_rows(&e_obs, &rand_act, d, a, &idx);
        let score = |x: Vec<f32>| -> Result<f64, TrainError> {
            let t = Tensor::from_vec(x, (k, d + a), &Device::Cpu)?;
            let z = disc.logits(&t)?;
            Ok(z.iter().map(|&z| gail::prob(z)).sum::<f64>() / k as f64)
        };
        Ok(Some((score(xe)?, score(xr)?)))
    }

    /// Evaluates the deterministic policy on the trainer's evaluation environment.
    pub fn evaluate(
        &mut self,
        episodes: usize,
        seed: u64,
        record: bool,
    ) -> Result<EvalReport, TrainError> {
        // The evaluation resets the environment DAgger's probe runs on.
        self.probe_obs = None;
        eval::run_deterministic(
            self.eval_env.as_mut(),
            &self.policy,
            &self.obs_norm,
            episodes,
            seed,
            record,
        )
    }

    /// Evaluates the deterministic policy on another environment with the same widths (e.g.
    /// the `complex` layout).
    pub fn evaluate_on(
        &self,
        env: &mut dyn VecEnv,
        episodes: usize,
        seed: u64,
        record: bool,
    ) -> Result<EvalReport, TrainError> {
        eval::run_deterministic(env, &self.policy, &self.obs_norm, episodes, seed, record)
    }

    /// Writes the policy file of [`super::policy`].
    pub fn export_policy(&self, path: &Path) -> Result<(), TrainError> {
        policy::export(
            path,
            &self.policy,
            &self.obs_norm,
            &self.cfg.env,
            &[
                ("algorithm", self.cfg.algorithm.name().to_string()),
                ("name", self.cfg.name.clone()),
                ("env_steps", self.env_steps.to_string()),
                ("iteration", self.iteration.to_string()),
            ],
        )
    }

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
            gradient_shards: self.gradient_shards,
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
        let header: CheckpointHeader = meta
            .get("state")
            .and_then(|s| serde_json::from_str(s).ok())
            .ok_or_else(|| {
                TrainError::Checkpoint(format!("{}: no `state` header", path.display()))
            })?;
        if header.format != CHECKPOINT_FORMAT {
            return Err(TrainError::Checkpoint(format!(
                "format `{}`, expected `{CHECKPOINT_FORMAT}`",
                header.format
            )));
        }
        let comparable = |c: &ExperimentConfig| {
            let mut c = c.clone();
            c.budget_env_steps = 0;
            c.eval_interval = 0;
            c.eval_episodes = 1;
            c.checkpoint_interval = 0;
            c.name = String::new();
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
        // A checkpoint from before gradient shards existed was made with one.
        self.gradient_shards = Some(header.gradient_shards.unwrap_or(1));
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
