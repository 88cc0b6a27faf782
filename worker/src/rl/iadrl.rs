//! IADRL (the paper, §III-A-2, Algorithm 1): PPO generator + GAIL discriminator on the
//! augmented reward of eq. (5); GAIL and PPO are its β = 1 and β = 0 ends.
//!
//! Algorithm 1 per iteration, as [`super::Trainer::run_iteration`] runs it: sample a rollout
//! with π (line 3); update D by ascending eq. (3) (line 4, [`super::gail`]); relabel the
//! rollout with `r_au` (eq. 5, 6) and update the critic (line 5, eq. 7 with GAE returns) and
//! the policy (line 6, eq. 8) together ([`super::ppo`]). With several coalitions (§III-B,
//! eq. 10) every coalition acts with the same π on its own observation and all their steps go
//! into one buffer; the system value is the sum of the coalition values, so no coalition needs
//! another's observation.

use serde::{Deserialize, Serialize};

/// The four algorithms of the paper's comparison.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Algorithm {
    /// PPO + discriminator on `r_au` with the configured β (default 0.1).
    #[default]
    Iadrl,
    /// The same with β = 1 (imitation reward only).
    Gail,
    /// β = 0 (extrinsic reward only); no discriminator.
    Ppo,
    /// Supervised fit to τ_E; rollouts only measure it.
    Bc,
}

impl Algorithm {
    /// The β that eq. (5) uses: the configured one for IADRL, 1 for GAIL, 0 for PPO (and BC,
    /// which uses no reward).
    pub fn effective_beta(self, configured: f64) -> f64 {
        match self {
            Algorithm::Iadrl => configured,
            Algorithm::Gail => 1.0,
            Algorithm::Ppo | Algorithm::Bc => 0.0,
        }
    }

    /// Whether a discriminator is trained.
    pub fn uses_discriminator(self) -> bool {
        matches!(self, Algorithm::Iadrl | Algorithm::Gail)
    }

    /// Whether the policy is trained by PPO on a reward (with its learning-rate annealing and
    /// σ schedule); BC instead fits τ_E by likelihood.
    pub fn trains_on_reward(self) -> bool {
        !matches!(self, Algorithm::Bc)
    }

    /// Whether it needs demonstrations τ_E (all but PPO).
    pub fn needs_dataset(self) -> bool {
        !matches!(self, Algorithm::Ppo)
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Algorithm::Iadrl => "iadrl",
            Algorithm::Gail => "gail",
            Algorithm::Ppo => "ppo",
            Algorithm::Bc => "bc",
        }
    }
}

/// Eq. (5): `r_au = β·r_im + (1 − β)·r_ex`.
pub fn augmented_reward(beta: f64, r_im: f32, r_ex: f32) -> f32 {
    (beta * r_im as f64 + (1.0 - beta) * r_ex as f64) as f32
}
