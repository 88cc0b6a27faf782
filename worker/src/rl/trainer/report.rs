//! What a [`Trainer`]'s networks say, outside its iterations: deterministic evaluation,
//! the exported policy file, and the figures the learning tests assert on.

use std::path::Path;

use candle_core::{Device, Tensor};

use super::Trainer;
use crate::rl::bc;
use crate::rl::env::VecEnv;
use crate::rl::error::TrainError;
use crate::rl::eval::{self, EvalReport};
use crate::rl::expert::disc_rows;
use crate::rl::gail;
use crate::rl::policy;
use crate::rl::rng::Rng;

impl Trainer {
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
        let xe = disc_rows(&e_obs, &expert.actions, d, a, &idx);
        let rand_act: Vec<f32> = (0..m * a)
            .map(|_| rng.next_f64() as f32 * 2.0 - 1.0)
            .collect();
        let xr = disc_rows(&e_obs, &rand_act, d, a, &idx);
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
}
