//! The demonstrations τ_E as the trainer holds them, and the rows the algorithms draw from
//! them: BC minibatches (τ_E, then DAgger's labelled states) and discriminator inputs.

use super::dagger::Relabelled;
use super::error::TrainError;
use super::normalizer::ObsNormalizer;
use super::rng::Rng;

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

    /// Discriminator inputs `[obs ‖ action]` for rows `idx`, observations normalised with
    /// `norm`. Only these rows are normalised: normalising all of τ_E every iteration took a
    /// twentieth of a training run, and normalisation is row by row, so the inputs are the
    /// same.
    pub(crate) fn disc_rows(&self, norm: &ObsNormalizer, idx: &[usize]) -> Vec<f32> {
        let (d, a) = (self.obs_dim, self.act_dim);
        let mut obs = Vec::with_capacity(idx.len() * d);
        for &r in idx {
            obs.extend_from_slice(&self.obs[r * d..(r + 1) * d]);
        }
        norm.normalize(&mut obs);
        let mut x = Vec::with_capacity(idx.len() * (d + a));
        for (k, &r) in idx.iter().enumerate() {
            x.extend_from_slice(&obs[k * d..(k + 1) * d]);
            x.extend_from_slice(&self.actions[r * a..(r + 1) * a]);
        }
        x
    }
}

/// Discriminator inputs `[obs ‖ action]` for the given rows of row-major `obs` and `act`.
pub(crate) fn disc_rows(obs: &[f32], act: &[f32], d: usize, a: usize, rows: &[usize]) -> Vec<f32> {
    let mut x = Vec::with_capacity(rows.len() * (d + a));
    for &r in rows {
        x.extend_from_slice(&obs[r * d..(r + 1) * d]);
        x.extend_from_slice(&act[r * a..(r + 1) * a]);
    }
    x
}

/// The rows the behaviour-cloning losses sample (the BC baseline, the warm start and PPO's
/// BC term): τ_E's, then DAgger's labelled rollout states, observations normalised as the
/// policy sees them.
#[derive(Clone, Copy)]
pub(crate) struct BcRows<'a> {
    /// τ_E.
    pub expert: &'a ExpertData,
    /// DAgger's rows (`bc.dagger_rows` > 0).
    pub dagger: Option<&'a Relabelled>,
    /// The policy's observation normaliser.
    pub norm: &'a ObsNormalizer,
}

impl BcRows<'_> {
    /// How many rows there are to sample from.
    pub fn len(&self) -> usize {
        self.expert.len() + self.dagger.map_or(0, Relabelled::len)
    }

    /// `b` rows drawn uniformly with `rng`: normalised observations `[b, obs]` and expert
    /// actions `[b, act]`, row-major. Only the minibatch is normalised: DAgger's rows run to
    /// hundreds of thousands, and copying and normalising all of them every iteration took
    /// half of a training run's time.
    pub fn sample(&self, rng: &mut Rng, b: usize) -> (Vec<f32>, Vec<f32>) {
        self.rows(&self.draw(rng, b))
    }

    /// The draws of [`sample`](Self::sample): `b` row numbers, uniform over [`len`](Self::len).
    pub fn draw(&self, rng: &mut Rng, b: usize) -> Vec<usize> {
        let m = self.len();
        (0..b).map(|_| rng.below(m)).collect()
    }

    /// Rows `idx` (numbers from [`draw`](Self::draw)): normalised observations and actions.
    /// Normalisation is row by row, so rows fetched in parts equal rows fetched at once.
    pub fn rows(&self, idx: &[usize]) -> (Vec<f32>, Vec<f32>) {
        let (d, a) = (self.expert.obs_dim, self.expert.act_dim);
        let (dagger_obs, dagger_actions) = self.dagger.map_or((&[][..], &[][..]), |g| g.rows());
        let e = self.expert.len();
        let mut xo = Vec::with_capacity(idx.len() * d);
        let mut xa = Vec::with_capacity(idx.len() * a);
        for &r in idx {
            let (obs, actions, k) = if r < e {
                (&self.expert.obs[..], &self.expert.actions[..], r)
            } else {
                (dagger_obs, dagger_actions, r - e)
            };
            xo.extend_from_slice(&obs[k * d..(k + 1) * d]);
            xa.extend_from_slice(&actions[k * a..(k + 1) * a]);
        }
        self.norm.normalize(&mut xo);
        (xo, xa)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The training loop draws a minibatch's rows once and lets each gradient shard fetch its
    /// part: that must be the minibatch fetched at once, τ_E's rows and DAgger's alike.
    #[test]
    fn rows_fetched_in_parts_are_the_sample_fetched_at_once() {
        let (d, a) = (4, 2);
        let mut data = Rng::new(3);
        let mut r = |n: usize| -> Vec<f32> { (0..n).map(|_| data.normal()).collect() };
        let expert = ExpertData::new(r(10 * d), r(10 * a), d, a).unwrap();
        let mut dagger = Relabelled::new(8, d, a);
        for _ in 0..8 {
            dagger.push(&r(d), &r(a));
        }
        let mut norm = ObsNormalizer::new(d, 5.0);
        norm.stats.update(&r(6 * d));
        let rows = BcRows {
            expert: &expert,
            dagger: Some(&dagger),
            norm: &norm,
        };
        let whole = rows.sample(&mut Rng::new(9), 13);
        let idx = rows.draw(&mut Rng::new(9), 13);
        assert!(idx.iter().any(|&i| i < 10) && idx.iter().any(|&i| i >= 10));
        let (o1, a1) = rows.rows(&idx[..6]);
        let (o2, a2) = rows.rows(&idx[6..]);
        assert_eq!(whole.0, [o1, o2].concat());
        assert_eq!(whole.1, [a1, a2].concat());
    }
}
