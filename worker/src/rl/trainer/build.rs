//! Building a [`Trainer`]: its networks, optimisers and normalisers from the spec, on a
//! given environment or on the simulator, fresh or resumed from a checkpoint.

use std::path::Path;

use super::Trainer;
use crate::rl::config::ExperimentConfig;
use crate::rl::dagger::Relabelled;
use crate::rl::env::VecEnv;
use crate::rl::error::TrainError;
use crate::rl::expert::ExpertData;
use crate::rl::gail::Discriminator;
use crate::rl::nn::Mlp;
use crate::rl::normalizer::{ObsNormalizer, RewardScaler, RunningMeanStd};
use crate::rl::optim::AdamW;
use crate::rl::policy::Policy;
use crate::rl::rng::Rng;
use crate::rl::sim_env::SimEnv;
use crate::threads::Threads;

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
        let lr = if alg.trains_on_reward() {
            cfg.ppo.learning_rate
        } else {
            cfg.bc.learning_rate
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
        let freeze_norm = !alg.trains_on_reward();
        if let Some(e) = &expert {
            let mut anchor = RunningMeanStd::new(obs_dim);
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
            shards: None,
            cfg,
        })
    }

    /// A trainer on the simulator for `cfg`. τ_E is `dataset` when given (checked against the
    /// observation layout), else the spec's `dataset.path`, else recorded in-process with the
    /// scripted demonstrator; PPO needs none. It records and trains on `threads`.
    pub fn new(
        cfg: ExperimentConfig,
        dataset: Option<crate::demo::Dataset>,
        threads: &Threads,
    ) -> Result<Self, TrainError> {
        cfg.validate()?;
        let expert = match dataset {
            Some(ds) if cfg.algorithm.needs_dataset() => {
                Some(crate::rl::data::from_dataset(&ds, &cfg.env)?)
            }
            Some(_) => None,
            None => crate::rl::data::load_expert(&cfg, threads)?,
        };
        let mut t = Self::for_sim(cfg, expert)?;
        t.set_threads(threads.clone());
        Ok(t)
    }

    /// [`Trainer::new`] (recording or loading τ_E as it does), then the state of the
    /// checkpoint at `path`.
    pub fn resume(
        cfg: ExperimentConfig,
        path: &Path,
        threads: &Threads,
    ) -> Result<Self, TrainError> {
        let mut t = Self::new(cfg, None, threads)?;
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
}
