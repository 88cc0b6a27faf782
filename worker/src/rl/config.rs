//! The experiment spec: one serde struct (TOML spec files are exactly its serde form) with
//! documented defaults and a `validate()` that names the offending field by its dotted path.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::gail::RewardForm;
use super::iadrl::Algorithm;
use crate::sim::SimConfig;
use crate::sim::config_error::{integer_in, number_in, parse_toml};

/// A whole experiment: algorithm, environment, networks, hyper-parameters, data, budget.
/// "Env steps" count coalition-steps: one step of one coalition (CleanRL's `global_step`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Run name, used in file names and logs. Default `"iadrl"`.
    pub name: String,
    /// `iadrl | gail | ppo | bc`. Default `iadrl` (paper §III).
    pub algorithm: Algorithm,
    /// β of eq. (5), in [0, 1]. Default 0.1 (paper §IV-A-2). Only IADRL reads it: GAIL
    /// forces 1, PPO 0, BC uses no reward.
    pub beta: f64,
    /// The simulator, reward table included. Default `SimConfig::default()`.
    pub env: SimConfig,
    /// Network sizes. Defaults from paper §IV-A-1.
    pub networks: NetworkConfig,
    /// PPO hyper-parameters. Defaults: ML-Agents' PPO trainer (which the paper ran) where it
    /// has one, else CleanRL `ppo_continuous_action`.
    pub ppo: PpoConfig,
    /// Discriminator hyper-parameters. Defaults: ML-Agents' GAIL reward provider.
    pub discriminator: DiscriminatorConfig,
    /// Behaviour-cloning hyper-parameters (algorithm `bc`).
    pub bc: BcConfig,
    /// Which τ_E to use.
    pub dataset: DatasetConfig,
    /// Training budget, env (coalition) steps. Default 2,000,000.
    pub budget_env_steps: u64,
    /// Master seed: network init, sampling, minibatches, environment resets. Default 0.
    pub seed: u64,
    /// Simulated worlds stepped together (each holds `env.coalitions` coalitions). Default 1.
    pub num_worlds: usize,
    /// Evaluate every this many iterations; 0 = only at the end. Default 10.
    pub eval_interval: u64,
    /// Evaluation episodes (deterministic policy). Default 10.
    pub eval_episodes: usize,
    /// Checkpoint every this many iterations; 0 = never. Environments are re-seeded at every
    /// checkpoint boundary so that a resumed run continues the same curve. Default 10.
    pub checkpoint_interval: u64,
}

impl Default for ExperimentConfig {
    fn default() -> Self {
        Self {
            name: "iadrl".into(),
            algorithm: Algorithm::Iadrl,
            beta: 0.1,
            env: SimConfig::default(),
            networks: NetworkConfig::default(),
            ppo: PpoConfig::default(),
            discriminator: DiscriminatorConfig::default(),
            bc: BcConfig::default(),
            dataset: DatasetConfig::default(),
            budget_env_steps: 2_000_000,
            seed: 0,
            num_worlds: 1,
            eval_interval: 10,
            eval_episodes: 10,
            checkpoint_interval: 10,
        }
    }
}

/// Hidden layers × units of one fully connected network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MlpConfig {
    /// Hidden layers (M in the paper).
    pub layers: usize,
    /// Units per hidden layer (N in the paper).
    pub units: usize,
}

impl MlpConfig {
    /// The hidden widths as a list.
    pub fn hidden(&self) -> Vec<usize> {
        vec![self.units; self.layers]
    }
}

/// The three networks (paper §IV-A-1).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NetworkConfig {
    /// Policy π: default 3 × 512 (M_π, N_π).
    pub policy: MlpConfig,
    /// Critic V: default 3 × 512 (M_Q, N_Q).
    pub critic: MlpConfig,
    /// Discriminator D: default 2 × 128 (M_D, N_D).
    pub discriminator: MlpConfig,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            policy: MlpConfig {
                layers: 3,
                units: 512,
            },
            critic: MlpConfig {
                layers: 3,
                units: 512,
            },
            discriminator: MlpConfig {
                layers: 2,
                units: 128,
            },
        }
    }
}

/// PPO hyper-parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    /// Adam learning rate. Default 3e-4 (ML-Agents, CleanRL).
    pub learning_rate: f64,
    /// Anneal the learning rate linearly to 0 over the budget. Default true (ML-Agents
    /// `learning_rate_schedule: linear`).
    pub anneal_lr: bool,
    /// Discount γ. Default 0.99 (ML-Agents).
    pub gamma: f64,
    /// GAE λ. Default 0.95 (ML-Agents).
    pub gae_lambda: f64,
    /// Ratio clip ε of eq. (9). Default 0.2 (ML-Agents; the paper: 0.1 or 0.2).
    pub clip_coef: f64,
    /// Value clip; 0 disables value clipping. Default 0.2 (CleanRL `clip_vloss`).
    pub vf_clip_coef: f64,
    /// Entropy bonus (λ of eq. 3). Default 0.005 (ML-Agents `beta`).
    pub ent_coef: f64,
    /// Value-loss weight. Default 0.5 (CleanRL).
    pub vf_coef: f64,
    /// Global gradient-norm clip. Default 0.5 (CleanRL).
    pub max_grad_norm: f64,
    /// Passes over each rollout. Default 3 (ML-Agents `num_epoch`).
    pub update_epochs: usize,
    /// Minibatches per pass. Default 10 (ML-Agents: buffer 10240 / batch 1024).
    pub num_minibatches: usize,
    /// Rollout length per agent, steps. Default 2048 (× 5 coalitions = ML-Agents'
    /// `buffer_size` 10240).
    pub rollout_steps: usize,
    /// Normalise advantages per minibatch. Default true (CleanRL).
    pub norm_adv: bool,
    /// Scale rewards by the running std of the discounted return. Default true (CleanRL
    /// `NormalizeReward`).
    pub norm_reward: bool,
    /// Clip normalised observations to ±this. Default 10 (CleanRL).
    pub obs_clip: f64,
    /// Smallest variance the observation normaliser divides by. Default 0.01 (σ ≥ 0.1: every
    /// observation feature is O(1) by construction, so a rare or rollout-constant feature
    /// moves a normalised input by at most 10 per unit instead of being blown up to the clip).
    /// CleanRL has none (0).
    pub obs_var_floor: f64,
    /// Adam ε. Default 1e-5 (CleanRL).
    pub adam_eps: f64,
    /// Initial log-std of the policy. Default 0 (σ = 1, CleanRL).
    pub init_log_std: f64,
    /// When set, log σ is not learned but annealed linearly from `init_log_std` to this value
    /// over the budget (the "action-std decay" of many PPO implementations), so that the mean
    /// action alone must do the task by the end: the deterministic policy is what `eval` and
    /// robots run. Unset: log σ is a learned parameter (CleanRL). Default unset.
    pub final_log_std: Option<f64>,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            learning_rate: 3e-4,
            anneal_lr: true,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip_coef: 0.2,
            vf_clip_coef: 0.2,
            ent_coef: 0.005,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            update_epochs: 3,
            num_minibatches: 10,
            rollout_steps: 2048,
            norm_adv: true,
            norm_reward: true,
            obs_clip: 10.0,
            obs_var_floor: 0.01,
            adam_eps: 1e-5,
            init_log_std: 0.0,
            final_log_std: None,
        }
    }
}

/// Discriminator hyper-parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DiscriminatorConfig {
    /// Adam learning rate. Default 3e-4 (ML-Agents GAIL).
    pub learning_rate: f64,
    /// Gradient-penalty weight; 0 disables it. Default 1. ML-Agents' GAIL uses 10, but with
    /// 10 our D barely told expert from random actions on the toy task (mean D 0.46 vs 0.51
    /// after 400 steps; 0.27 vs 0.71 with 1), see `tests/rl/learning_toy.rs`.
    pub gradient_penalty: f64,
    /// Passes over each rollout per iteration. Default 3 (ML-Agents: same as PPO's epochs).
    pub update_epochs: usize,
    /// Minibatches per pass (each paired with an equal expert batch). Default 10.
    pub num_minibatches: usize,
    /// `log1m_d` (eq. 6, r_im = ln(1 − D)) or `ml_agents` (r_im = −ln D). Default `log1m_d`.
    pub reward_form: RewardForm,
}

impl Default for DiscriminatorConfig {
    fn default() -> Self {
        Self {
            learning_rate: 3e-4,
            gradient_penalty: 1.0,
            update_epochs: 3,
            num_minibatches: 10,
            reward_form: RewardForm::Log1mD,
        }
    }
}

/// Behaviour cloning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BcConfig {
    /// Adam learning rate. Default 3e-4 (ML-Agents behavioral_cloning).
    pub learning_rate: f64,
    /// Minibatch size. Default 256.
    pub batch_size: usize,
    /// Gradient steps per iteration (between measuring rollouts). Default 200.
    pub updates_per_iteration: usize,
    /// IADRL and GAIL: BC warm-start steps (least squares on the policy mean, minibatch
    /// `batch_size`, rate `learning_rate`) before the first rollout; 0 starts from the random
    /// initialisation, the paper's Algorithm 1 as written. Default 0.
    pub pretrain_updates: usize,
    /// IADRL and GAIL: weight of a behaviour-cloning term `mean((μ(o_E) − a_E)²)` on an expert
    /// minibatch (as large as the PPO one) added to every PPO minibatch loss, so that the
    /// policy stays near τ_E where RL has not yet found better (DAPG, Rajeswaran et al. 2018).
    /// 0 = PPO's loss alone, the paper's Algorithm 1. Default 0.
    pub regularization: f64,
    /// DAgger (Ross et al. 2011): the scripted demonstrator labels every rollout state with
    /// the action it would take there, and the latest `dagger_rows` labelled states join τ_E
    /// in every BC loss (the BC algorithm's updates; IADRL and GAIL's `regularization` term),
    /// so the policy learns to recover from the states its own mistakes lead to. The
    /// discriminator still sees τ_E alone. 0 = off: τ_E is fixed, as in the paper. Default 0.
    pub dagger_rows: usize,
}

impl Default for BcConfig {
    fn default() -> Self {
        Self {
            learning_rate: 3e-4,
            batch_size: 256,
            updates_per_iteration: 200,
            pretrain_updates: 0,
            regularization: 0.0,
            dagger_rows: 0,
        }
    }
}

/// What the scripted demonstrator records for an experiment without a dataset file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DemoSource {
    /// The four Fig. 4 scenarios a–d (paper §IV-A-3).
    Fig4,
    /// The experiment's own task: `env.targets` and `env.spawn`.
    Task,
}

/// Which demonstrations τ_E to use.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DatasetConfig {
    /// A dataset file; when absent the default τ_E is recorded in-process with the scripted
    /// demonstrator for `env`. Default absent.
    pub path: Option<PathBuf>,
    /// Episodes per Fig. 4 scenario when recording. Default 10 (paper §IV-A-3: 40 in all).
    pub episodes_per_scenario: usize,
    /// What the demonstrator records when no `path` is given: `fig4` (scenarios a–d, the
    /// paper's τ_E) or `task` (`episodes_per_scenario` episodes of `env`'s own targets and
    /// spawn). Default `fig4`.
    pub record: DemoSource,
    /// Recording seed. Default 0.
    pub seed: u64,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        Self {
            path: None,
            episodes_per_scenario: 10,
            record: DemoSource::Fig4,
            seed: 0,
        }
    }
}

pub use crate::sim::ConfigError;

fn open_above(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > lo && v <= hi {
        Ok(())
    } else {
        Err(ConfigError::new(
            field,
            format!("must be a finite number in ({lo}, {hi}] (got {v})"),
        ))
    }
}

fn mlp(field: &str, m: &MlpConfig) -> Result<(), ConfigError> {
    integer_in(&format!("{field}.layers"), m.layers as u64, 1, 16)?;
    integer_in(&format!("{field}.units"), m.units as u64, 1, 8192)
}

impl ExperimentConfig {
    /// Parses a TOML spec (unknown fields refused) and validates it.
    pub fn from_toml_str(s: &str) -> Result<Self, ConfigError> {
        let cfg: Self = parse_toml(s, "spec")?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The spec as TOML.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Number of agents (coalitions over all worlds).
    pub fn num_agents(&self) -> usize {
        self.num_worlds * self.env.coalitions
    }

    /// Env steps per iteration.
    pub fn steps_per_iteration(&self) -> u64 {
        (self.ppo.rollout_steps * self.num_agents()) as u64
    }

    /// Iterations the budget allows (at least 1).
    pub fn num_iterations(&self) -> u64 {
        self.budget_env_steps
            .div_ceil(self.steps_per_iteration().max(1))
            .max(1)
    }

    /// The β eq. (5) uses for this algorithm.
    pub fn effective_beta(&self) -> f64 {
        self.algorithm.effective_beta(self.beta)
    }

    /// Checks every field; the error names the first offending one and its allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.name.is_empty() || self.name.chars().count() > 128 {
            return Err(ConfigError::new(
                "name",
                "must be 1 to 128 characters (got an empty or longer name)",
            ));
        }
        number_in("beta", self.beta, 0.0, 1.0)?;
        self.env.validate().map_err(|e| e.within("env"))?;
        mlp("networks.policy", &self.networks.policy)?;
        mlp("networks.critic", &self.networks.critic)?;
        mlp("networks.discriminator", &self.networks.discriminator)?;
        let p = &self.ppo;
        open_above("ppo.learning_rate", p.learning_rate, 0.0, 1.0)?;
        number_in("ppo.gamma", p.gamma, 0.0, 1.0)?;
        number_in("ppo.gae_lambda", p.gae_lambda, 0.0, 1.0)?;
        open_above("ppo.clip_coef", p.clip_coef, 0.0, 1.0)?;
        number_in("ppo.vf_clip_coef", p.vf_clip_coef, 0.0, 1.0e6)?;
        number_in("ppo.ent_coef", p.ent_coef, 0.0, 1.0)?;
        number_in("ppo.vf_coef", p.vf_coef, 0.0, 100.0)?;
        open_above("ppo.max_grad_norm", p.max_grad_norm, 0.0, 1.0e6)?;
        integer_in("ppo.update_epochs", p.update_epochs as u64, 1, 100)?;
        integer_in("ppo.rollout_steps", p.rollout_steps as u64, 1, 1_000_000)?;
        let batch = (p.rollout_steps * self.num_agents().max(1)) as u64;
        integer_in("ppo.num_minibatches", p.num_minibatches as u64, 1, batch)?;
        open_above("ppo.obs_clip", p.obs_clip, 0.0, 1.0e6)?;
        number_in("ppo.obs_var_floor", p.obs_var_floor, 0.0, 100.0)?;
        open_above("ppo.adam_eps", p.adam_eps, 0.0, 1.0)?;
        number_in("ppo.init_log_std", p.init_log_std, -5.0, 2.0)?;
        if let Some(f) = p.final_log_std {
            number_in("ppo.final_log_std", f, -5.0, 2.0)?;
        }
        let d = &self.discriminator;
        open_above("discriminator.learning_rate", d.learning_rate, 0.0, 1.0)?;
        number_in(
            "discriminator.gradient_penalty",
            d.gradient_penalty,
            0.0,
            1.0e4,
        )?;
        integer_in(
            "discriminator.update_epochs",
            d.update_epochs as u64,
            1,
            100,
        )?;
        integer_in(
            "discriminator.num_minibatches",
            d.num_minibatches as u64,
            1,
            batch,
        )?;
        let b = &self.bc;
        open_above("bc.learning_rate", b.learning_rate, 0.0, 1.0)?;
        integer_in("bc.batch_size", b.batch_size as u64, 1, 1_000_000)?;
        integer_in(
            "bc.updates_per_iteration",
            b.updates_per_iteration as u64,
            1,
            1_000_000,
        )?;
        integer_in(
            "bc.pretrain_updates",
            b.pretrain_updates as u64,
            0,
            1_000_000,
        )?;
        number_in("bc.regularization", b.regularization, 0.0, 1.0e4)?;
        // Both learn from τ_E beside the discriminator; PPO has no τ_E and BC is only the fit.
        let imitation_only = |field: &str, what: &str, set: bool, got: String| {
            if set && !self.algorithm.uses_discriminator() {
                return Err(ConfigError::new(
                    field,
                    format!(
                        "is {what} for iadrl and gail; `{}` must leave it 0 (got {got})",
                        self.algorithm.name()
                    ),
                ));
            }
            Ok(())
        };
        imitation_only(
            "bc.regularization",
            "a behaviour-cloning term",
            b.regularization > 0.0,
            b.regularization.to_string(),
        )?;
        integer_in("bc.dagger_rows", b.dagger_rows as u64, 0, 10_000_000)?;
        // Labels feed a BC loss: BC's own, or IADRL/GAIL's regularization term.
        let no_bc_loss = match self.algorithm {
            Algorithm::Bc => None,
            Algorithm::Ppo => Some("`ppo` has no BC loss"),
            _ if b.regularization == 0.0 => Some("set bc.regularization > 0 to use them"),
            _ => None,
        };
        if let (true, Some(why)) = (b.dagger_rows > 0, no_bc_loss) {
            return Err(ConfigError::new(
                "bc.dagger_rows",
                format!("feeds a BC loss: {why} (got {})", b.dagger_rows),
            ));
        }
        imitation_only(
            "bc.pretrain_updates",
            "a warm start from τ_E",
            b.pretrain_updates > 0,
            b.pretrain_updates.to_string(),
        )?;
        integer_in(
            "dataset.episodes_per_scenario",
            self.dataset.episodes_per_scenario as u64,
            1,
            10_000,
        )?;
        integer_in(
            "budget_env_steps",
            self.budget_env_steps,
            1,
            100_000_000_000,
        )?;
        integer_in("num_worlds", self.num_worlds as u64, 1, 1024)?;
        integer_in("eval_episodes", self.eval_episodes as u64, 1, 100_000)?;
        Ok(())
    }
}

/// A TOML document's leaves as dotted paths (`ppo.learning_rate`) and their values in TOML,
/// floats in the shortest form that reads back as the same f32 (spec floats are f32: `0.05`,
/// not the f64 widening `0.05000000074505806`). What the reproduction report's departures and
/// the dashboard's spec comparison list.
pub fn dotted_fields(v: &toml::Value) -> std::collections::BTreeMap<String, String> {
    fn walk(prefix: &str, v: &toml::Value, out: &mut std::collections::BTreeMap<String, String>) {
        match v {
            toml::Value::Table(t) => {
                for (k, v) in t {
                    let key = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&key, v, out);
                }
            }
            toml::Value::Float(x) if f64::from(*x as f32) == *x => {
                out.insert(prefix.to_string(), format!("{:?}", *x as f32));
            }
            other => {
                out.insert(prefix.to_string(), other.to_string());
            }
        }
    }
    let mut out = std::collections::BTreeMap::new();
    walk("", v, &mut out);
    out
}
