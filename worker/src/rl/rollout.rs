//! Algorithm 1 line 3, "sample with π": the rollout of `T` steps of every agent with the
//! Gaussian policy (eq. 10) into one buffer, the critic's values of it, and DAgger's probe
//! with the deterministic policy. The algorithms' updates read the buffer; none writes it.

use candle_core::{Device, Tensor};

use super::dagger::Relabelled;
use super::env::{EpisodeStats, VecEnv};
use super::error::TrainError;
use super::gaussian;
use super::metrics::keys;
use super::nn::Mlp;
use super::normalizer::ObsNormalizer;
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

/// What a rollout reads and advances: the environment and its current observations, the
/// networks, the normaliser (updated per step unless `freeze_norm`), the noise stream and
/// DAgger's rows (labelled per step when present).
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
}

fn vecs_of(t: &Tensor) -> candle_core::Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

impl Sampler<'_> {
    /// `steps` steps of every agent. With `sample` off the noise is zero (DAgger's BC
    /// learner acts with the mean action it is evaluated and deployed with: sampling noise
    /// keeps a policy moving through states where its mean action would stall, so those states
    /// were never labelled); the noise is drawn either way, so the stream does not depend on it.
    pub fn collect(&mut self, steps: usize, sample: bool) -> Result<Rollout, TrainError> {
        let n = self.env.num_agents();
        let (d, a) = (self.env.obs_dim(), self.env.act_dim());
        let rows = steps * n;
        let mut ro = Rollout {
            obs: vec![0.0; rows * d],
            act_raw: vec![0.0; rows * a],
            act_env: vec![0.0; rows * a],
            logp: vec![0.0; rows],
            rewards: vec![0.0; rows],
            terminated: vec![false; rows],
            truncated: vec![false; rows],
            final_values: vec![0.0; rows],
            ..Rollout::default()
        };
        let log_std = vecs_of(self.policy.log_std.as_tensor())?;
        let noise = if sample { 1.0 } else { 0.0 };
        let std: Vec<f32> = log_std.iter().map(|l| noise * l.exp()).collect();
        let (mut next, mut fin) = (vec![0f32; n * d], vec![0f32; n * d]);
        let mut rew = vec![0f32; n];
        let (mut term, mut trunc) = (vec![false; n], vec![false; n]);
        let (mut final_rows, mut final_obs) = (Vec::new(), Vec::new());
        let mut labels = vec![0f32; if self.dagger.is_some() { n * a } else { 0 }];
        let mut label_se = 0.0;
        for t in 0..steps {
            if let Some(dagger) = self.dagger.as_deref_mut() {
                if !self
                    .env
                    .expert_actions(&mut labels)
                    .map_err(TrainError::Env)?
                {
                    return Err(TrainError::Env(
                        "bc.dagger_rows needs an environment with the scripted demonstrator".into(),
                    ));
                }
                dagger.push(self.obs, &labels);
            }
            if !self.freeze_norm {
                self.obs_norm.stats.update(self.obs);
            }
            let o = &mut ro.obs[t * n * d..(t + 1) * n * d];
            o.copy_from_slice(self.obs);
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
        }
        // The critic does not change during the rollout, so its values are taken afterwards
        // in a few large batches instead of one small forward per step.
        ro.values = values_of(self.critic, &ro.obs, d, self.threads)?;
        let mut last = self.obs.to_vec();
        self.obs_norm.normalize(&mut last);
        ro.last_values = values_of(self.critic, &last, d, self.threads)?;
        for (row, v) in
            final_rows
                .into_iter()
                .zip(values_of(self.critic, &final_obs, d, self.threads)?)
        {
            ro.final_values[row] = v;
        }
        if self.dagger.is_some() {
            ro.label_mse = Some(label_se / (rows * a) as f64);
        }
        Ok(ro)
    }
}

/// The critic's value of every row of `obs` (normalised, `d` wide), in chunks of a fixed size
/// side by side: the same values on any number of threads.
fn values_of(
    critic: &Mlp,
    obs: &[f32],
    d: usize,
    threads: &Threads,
) -> Result<Vec<f32>, TrainError> {
    const CHUNK_ROWS: usize = 256;
    let chunks: Vec<&[f32]> = obs.chunks(CHUNK_ROWS * d).collect();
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
/// every state labelled by the demonstrator into `dagger`. Their PPO rollouts must sample,
/// and a mean action can stall where sampling noise moves on, so without this the states the
/// deployed policy reaches would never be labelled. Returns the metric of the steps taken
/// (not counted in `env_steps`).
pub(crate) fn dagger_probe(
    env: &mut dyn VecEnv,
    obs: &mut [f32],
    policy: &Policy,
    obs_norm: &ObsNormalizer,
    dagger: &mut Relabelled,
    steps: usize,
) -> Result<(String, f64), TrainError> {
    let n = env.num_agents();
    let (d, a) = (env.obs_dim(), env.act_dim());
    let (mut fin, mut rew) = (vec![0f32; n * d], vec![0f32; n]);
    let (mut term, mut trunc) = (vec![false; n], vec![false; n]);
    let mut labels = vec![0f32; n * a];
    for _ in 0..steps {
        env.expert_actions(&mut labels).map_err(TrainError::Env)?;
        dagger.push(obs, &labels);
        let mut x = obs.to_vec();
        obs_norm.normalize(&mut x);
        let act = policy.act_deterministic(&x, n)?;
        env.step(&act, obs, &mut fin, &mut rew, &mut term, &mut trunc)
            .map_err(TrainError::Env)?;
    }
    Ok((keys::DAGGER_PROBE_STEPS.into(), (steps * n) as f64))
}
