//! The driver behind all four algorithms: one iteration in Algorithm 1's order — the rollout
//! (`rollout.rs`), DAgger's probe, D and the reward relabelling (`gail.rs`, eq. 3, 5, 6), the
//! PPO update (`ppo.rs`) or the BC one (`bc.rs`) — with its schedules and metrics. The
//! algorithm modules take their inputs and return named records; none imports this one.
//! Construction is in `build.rs`, the checkpoint state in `resume.rs`, evaluation and export
//! in `report.rs`.

use std::time::Instant;

use candle_core::{Device, Tensor};

use super::bc;
use super::config::ExperimentConfig;
use super::dagger::Relabelled;
use super::env::VecEnv;
use super::error::{TrainError, check_finite};
use super::eval::EvalReport;
use super::expert::BcRows;
pub use super::expert::ExpertData;
use super::gail::{self, Discriminator};
use super::iadrl;
use super::metrics::{EpisodeSummary, MetricSink, keys};
use super::nn::Mlp;
use super::normalizer::{ObsNormalizer, RewardScaler};
use super::optim::AdamW;
use super::policy::Policy;
use super::ppo;
use super::replicas;
use super::rng::Rng;
use super::rollout::{self, Rollout};
use crate::threads::Threads;

mod build;
mod report;
mod resume;
pub use resume::{CHECKPOINT_FORMAT, checkpoint_config};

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
    /// Compute threads: groups of worlds and gradient shards side by side.
    threads: Threads,
    /// Shards per PPO and D minibatch and groups of worlds per rollout: the thread count when
    /// the run started, then kept (the checkpoint stores it), so that a run resumed on other
    /// threads continues the same curve.
    shards: Option<usize>,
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

/// A `timers/` metric: the seconds since `start`.
fn seconds_since(key: &str, start: Instant) -> (String, f64) {
    (key.into(), start.elapsed().as_secs_f64())
}

/// τ_E, or the error of a run that has none.
fn expert_of(expert: &Option<ExpertData>) -> Result<&ExpertData, TrainError> {
    expert
        .as_ref()
        .ok_or_else(|| TrainError::Dataset("no demonstrations".into()))
}

/// The rows the BC losses sample: τ_E, then DAgger's.
fn bc_rows<'a>(
    expert: &'a Option<ExpertData>,
    dagger: &'a Option<Relabelled>,
    norm: &'a ObsNormalizer,
) -> Result<BcRows<'a>, TrainError> {
    Ok(BcRows {
        expert: expert_of(expert)?,
        dagger: dagger.as_ref(),
        norm,
    })
}

impl Trainer {
    /// Runs on `threads` from now on: from the first iteration of a fresh run, rollouts split
    /// into one group of worlds per thread and minibatches into one gradient shard per thread
    /// (results depend on the shard count only); evaluation steps its worlds side by side
    /// (same results as one thread).
    pub fn set_threads(&mut self, threads: Threads) {
        self.env.set_threads(&threads);
        self.eval_env.set_threads(&threads);
        self.threads = threads;
    }

    /// Fixes the run's shards instead of taking the thread count (tests: runs on different
    /// thread counts with equal shards give equal results).
    pub fn set_shards(&mut self, shards: usize) {
        self.shards = Some(shards.max(1));
    }

    /// The run's shards, fixed at its first iteration: the gradient shards of every minibatch
    /// and the groups of worlds of every rollout and DAgger probe.
    fn shards(&mut self) -> usize {
        *self.shards.get_or_insert(self.threads.count())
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
        if self.cfg.ppo.anneal_lr && alg.trains_on_reward() {
            let frac = 1.0 - it as f64 / self.cfg.num_iterations() as f64;
            self.opt.lr = frac.max(0.0) * self.cfg.ppo.learning_rate;
        }
        metrics.push((keys::LEARNING_RATE.into(), self.opt.lr));
        if let Some(last) = self.cfg.ppo.final_log_std
            && alg.trains_on_reward()
        {
            // Scheduled, not learned: whatever the last update did to log σ is overwritten.
            let frac = (it as f64 / self.cfg.num_iterations() as f64).min(1.0);
            let init = self.cfg.ppo.init_log_std;
            let v = init + frac * (last - init);
            self.policy
                .log_std
                .set(&Tensor::full(v as f32, self.act_dim, &Device::Cpu)?)?;
        }
        if it == 0 && self.cfg.bc.pretrain_updates > 0 && alg.trains_on_reward() {
            let timer = Instant::now();
            let shards = self.shards();
            let rows = bc_rows(&self.expert, &self.dagger, &self.obs_norm)?;
            let mse = bc::pretrain(
                &self.policy,
                rows,
                &self.cfg.bc,
                (self.cfg.ppo.adam_eps, self.cfg.ppo.max_grad_norm),
                &mut self.rng,
                (shards, &self.threads),
            )?;
            metrics.push((keys::BC_PRETRAIN_MSE.into(), mse));
            metrics.push(seconds_since(keys::TIME_BC_PRETRAIN, timer));
        }

        // Algorithm 1 line 3: sample with π.
        let sample = alg.trains_on_reward() || self.dagger.is_none();
        let groups = self.shards();
        let timer = Instant::now();
        let mut ro = rollout::Sampler {
            env: self.env.as_mut(),
            obs: &mut self.obs,
            policy: &self.policy,
            critic: &self.critic,
            obs_norm: &mut self.obs_norm,
            freeze_norm: self.freeze_norm,
            rng: &mut self.rng,
            dagger: self.dagger.as_mut(),
            threads: &self.threads,
            groups,
        }
        .collect(self.cfg.ppo.rollout_steps, sample)?;
        metrics.push(seconds_since(keys::TIME_ROLLOUT, timer));
        self.env_steps += (self.cfg.ppo.rollout_steps * self.agents) as u64;
        let ep = EpisodeSummary::from_episodes(&ro.episodes);
        let r_ex_mean = ro.rewards.iter().map(|&r| r as f64).sum::<f64>() / ro.rewards.len() as f64;
        metrics.push((keys::REWARD_EXTRINSIC.into(), r_ex_mean));
        if let Some(m) = ro.label_mse {
            metrics.push((keys::DAGGER_LABEL_MSE.into(), m));
        }
        if alg.trains_on_reward() {
            self.reward_update(&mut ro, &mut metrics)?;
        } else {
            let timer = Instant::now();
            let rows = bc_rows(&self.expert, &self.dagger, &self.obs_norm)?;
            let (cfg, max_norm) = (&self.cfg.bc, self.cfg.ppo.max_grad_norm);
            let u = bc::update(
                &self.policy,
                &mut self.opt,
                rows,
                cfg,
                max_norm,
                &mut self.rng,
                it,
            )?;
            metrics.extend(u.metrics());
            metrics.push(seconds_since(keys::TIME_POLICY_UPDATE, timer));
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
            let timer = Instant::now();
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
            metrics.push(seconds_since(keys::TIME_EVAL, timer));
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

    fn demonstrations(&self) -> Result<&ExpertData, TrainError> {
        expert_of(&self.expert)
    }

    /// τ_E's observations, normalised (what D sees as the expert's).
    fn normalized_expert_obs(&self) -> Result<Vec<f32>, TrainError> {
        let mut obs = self.demonstrations()?.obs.clone();
        self.obs_norm.normalize(&mut obs);
        Ok(obs)
    }

    /// PPO, GAIL and IADRL after the rollout: DAgger's probe, D (Algorithm 1 line 4) and the
    /// rollout's rewards relabelled (eq. 5, 6), then the critic and policy (lines 5–6).
    fn reward_update(
        &mut self,
        ro: &mut Rollout,
        metrics: &mut Vec<(String, f64)>,
    ) -> Result<(), TrainError> {
        let it = self.iteration;
        let shards = self.shards();
        if let Some(dagger) = &mut self.dagger {
            let timer = Instant::now();
            let mut obs = match self.probe_obs.take() {
                Some(o) => o,
                None => {
                    let mut o = vec![0f32; self.eval_env.num_agents() * self.obs_dim];
                    let seed = Rng::derive(self.cfg.seed, 9 + it).next_u64();
                    self.eval_env.reset(seed, &mut o).map_err(TrainError::Env)?;
                    o
                }
            };
            let steps = self.cfg.ppo.rollout_steps;
            let env = self.eval_env.as_mut();
            metrics.push(rollout::dagger_probe(
                env,
                &mut obs,
                (&self.policy, &self.obs_norm),
                dagger,
                (steps, shards),
                &self.threads,
            )?);
            self.probe_obs = Some(obs);
            metrics.push(seconds_since(keys::TIME_DAGGER_PROBE, timer));
        }
        if let (Some(disc), Some(expert)) = (&mut self.disc, &self.expert) {
            let timer = Instant::now();
            let u = gail::update(
                disc,
                ro,
                expert,
                &self.obs_norm,
                &mut self.rng,
                &self.cfg.discriminator,
                shards,
                &self.threads,
                it,
            )?;
            metrics.extend(u.metrics());
            let r_im = &u.imitation_rewards;
            let m = r_im.iter().map(|&r| r as f64).sum::<f64>() / r_im.len() as f64;
            metrics.push((
                keys::REWARD_IMITATION.into(),
                check_finite(keys::REWARD_IMITATION, m, it)?,
            ));
            let beta = self.cfg.effective_beta();
            for (r, im) in ro.rewards.iter_mut().zip(r_im) {
                // eq. (5): r_au = β·r_im + (1−β)·r_ex
                *r = iadrl::augmented_reward(beta, *im, *r);
            }
            metrics.push(seconds_since(keys::TIME_DISCRIMINATOR, timer));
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
        let timer = Instant::now();
        let coef = self.cfg.bc.regularization;
        let bc = match bc_rows(&self.expert, &self.dagger, &self.obs_norm) {
            Ok(rows) if coef > 0.0 => Some((rows, coef)),
            _ => None,
        };
        let learner = ppo::PpoLearner {
            policy: &self.policy,
            critic: &self.critic,
            opt: &mut self.opt,
            bc,
            shards,
            threads: &self.threads,
            replicate_up_to: replicas::MAX_PARAMS,
        };
        let u = ppo::update(learner, ro, self.agents, &self.cfg.ppo, &mut self.rng, it)?;
        metrics.extend(u.metrics());
        metrics.push(seconds_since(keys::TIME_POLICY_UPDATE, timer));
        Ok(())
    }
}
