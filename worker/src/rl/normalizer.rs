//! Running mean/variance normalisers: observations (shared by policy, critic and
//! discriminator) and the discounted-return scale used to normalise rewards (both as in
//! CleanRL's `NormalizeObservation` / `NormalizeReward` wrappers).

use serde::{Deserialize, Serialize};

use crate::simd::{self, Kernel};

/// Per-component running mean and variance, merged batch by batch (Chan et al.'s parallel
/// algorithm, as `RunningMeanStd` in CleanRL / Stable-Baselines3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunningMeanStd {
    /// Mean per component.
    pub(crate) mean: Vec<f64>,
    /// Population variance per component.
    pub(crate) var: Vec<f64>,
    /// Samples seen (starts at 1e-4 to avoid division by zero, as SB3).
    pub(crate) count: f64,
}

impl RunningMeanStd {
    /// Fresh statistics for `dim` components: mean 0, variance 1.
    pub fn new(dim: usize) -> Self {
        Self {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 1e-4,
        }
    }

    /// Merges a batch of rows (`data.len()` is a multiple of the dimension).
    pub fn update(&mut self, data: &[f32]) {
        let dim = self.mean.len();
        if dim == 0 || data.is_empty() {
            return;
        }
        let n = (data.len() / dim) as f64;
        let mut bmean = vec![0f64; dim];
        simd::dispatch(KColumnSums, (&mut bmean[..], data));
        bmean.iter_mut().for_each(|m| *m /= n);
        let mut bvar = vec![0f64; dim];
        simd::dispatch(KColumnSquares, (&mut bvar[..], data, &bmean[..]));
        bvar.iter_mut().for_each(|v| *v /= n);
        let tot = self.count + n;
        for i in 0..dim {
            let delta = bmean[i] - self.mean[i];
            let m_a = self.var[i] * self.count;
            let m_b = bvar[i] * n;
            let m2 = m_a + m_b + delta * delta * self.count * n / tot;
            self.mean[i] += delta * n / tot;
            self.var[i] = m2 / tot;
        }
        self.count = tot;
    }
}

/// Observation normaliser: `clip((o − mean) / sqrt(var + 1e-8), −clip, clip)` with the
/// *effective* statistics of [`ObsNormalizer::effective`].
///
/// Why not the rollout statistics alone (CleanRL): for IADRL and GAIL the same normalised
/// inputs feed the discriminator, and a feature that is constant in rollouts (a target's
/// "reached" flag, "docked") gets σ ≈ 0, so an expert row that differs on it is mapped to
/// ±clip and D separates expert from policy on a feature the policy cannot control (DESIGN §4:
/// the statistics must see expert and policy data alike, with a variance floor). So τ_E's
/// statistics, when given, are an `anchor` mixed in with weight ½ whatever the number of
/// rollout rows, and every variance is at least `var_floor`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObsNormalizer {
    /// Running statistics of the rows seen in rollouts (what a checkpoint stores).
    pub stats: RunningMeanStd,
    /// Fixed statistics of τ_E, mixed in with weight ½; `None` for PPO and loaded policies.
    pub anchor: Option<RunningMeanStd>,
    /// Smallest variance used (0 = none).
    pub var_floor: f64,
    /// Clip bound after normalisation (CleanRL: 10).
    pub clip: f64,
}

/// Added to the variance before the square root.
pub const NORM_EPS: f64 = 1e-8;

impl ObsNormalizer {
    /// Fresh normaliser for `dim` components, no anchor, no floor.
    pub fn new(dim: usize, clip: f64) -> Self {
        Self {
            stats: RunningMeanStd::new(dim),
            anchor: None,
            var_floor: 0.0,
            clip,
        }
    }

    /// The mean and variance `normalize` applies: the equal mixture of the rollout and anchor
    /// distributions when there is an anchor and rollout rows (mean `(m₁ + m₂)/2`, variance
    /// `(v₁ + v₂)/2 + (m₁ − m₂)²/4`), else the rollout statistics; variances floored.
    pub fn effective(&self) -> (Vec<f64>, Vec<f64>) {
        let s = &self.stats;
        let (mean, var): (Vec<f64>, Vec<f64>) = match &self.anchor {
            // Before the first rollout (a BC warm start) τ_E is all there is.
            Some(e) if s.count < 1.0 => (e.mean.clone(), e.var.clone()),
            Some(e) => (0..s.mean.len())
                .map(|i| {
                    let d = s.mean[i] - e.mean[i];
                    (
                        0.5 * (s.mean[i] + e.mean[i]),
                        0.5 * (s.var[i] + e.var[i]) + 0.25 * d * d,
                    )
                })
                .unzip(),
            None => (s.mean.clone(), s.var.clone()),
        };
        let var = var.into_iter().map(|v| v.max(self.var_floor)).collect();
        (mean, var)
    }

    /// Normalises rows in place with the effective statistics.
    pub fn normalize(&self, data: &mut [f32]) {
        self.frozen().apply(data);
    }

    /// The normalisation of the current statistics, kept fixed while they move on (a rollout
    /// normalises all its steps with the statistics it started with).
    pub fn frozen(&self) -> FrozenNorm {
        let (mean, var) = self.effective();
        let scale = var.iter().map(|v| 1.0 / (v + NORM_EPS).sqrt()).collect();
        FrozenNorm {
            mean,
            scale,
            clip: self.clip,
        }
    }
}

/// One fixed normalisation `clip((o − mean) · scale)` ([`ObsNormalizer::frozen`]).
#[derive(Debug, Clone)]
pub struct FrozenNorm {
    mean: Vec<f64>,
    scale: Vec<f64>,
    clip: f64,
}

impl FrozenNorm {
    /// Normalises rows in place.
    pub fn apply(&self, data: &mut [f32]) {
        assert!(self.clip >= 0.0, "a clip bound of {}", self.clip);
        simd::dispatch(KApply, (data, &self.mean[..], &self.scale[..], self.clip));
    }
}

// The kernels below run with the machine's widest vectors (`simd::dispatch`; the build's
// baseline is SSE2, two f64 lanes): normalising a BC minibatch was a tenth of a warm-start
// step. Each component's arithmetic and summation order is the scalar loop's, so the values
// are the same bit for bit.

/// `sums[j] += row[j]` for every row of `data`, in row order.
struct KColumnSums;

impl<'a> Kernel<(&'a mut [f64], &'a [f32])> for KColumnSums {
    type Output = ();

    #[inline(always)]
    fn run((sums, data): (&'a mut [f64], &'a [f32])) {
        for row in data.chunks_exact(sums.len()) {
            for (m, &x) in sums.iter_mut().zip(row) {
                *m += x as f64;
            }
        }
    }
}

/// `sq[j] += (row[j] − mean[j])²` for every row of `data`, in row order.
struct KColumnSquares;

impl<'a> Kernel<(&'a mut [f64], &'a [f32], &'a [f64])> for KColumnSquares {
    type Output = ();

    #[inline(always)]
    fn run((sq, data, mean): (&'a mut [f64], &'a [f32], &'a [f64])) {
        for row in data.chunks_exact(sq.len()) {
            for ((v, &x), m) in sq.iter_mut().zip(row).zip(mean) {
                let d = x as f64 - m;
                *v += d * d;
            }
        }
    }
}

/// `x ↦ clamp((x − mean)·scale, −clip, clip)` per component, as `f64::clamp` (NaN stays NaN).
struct KApply;

impl<'a> Kernel<(&'a mut [f32], &'a [f64], &'a [f64], f64)> for KApply {
    type Output = ();

    #[inline(always)]
    fn run((data, mean, scale, clip): (&'a mut [f32], &'a [f64], &'a [f64], f64)) {
        for row in data.chunks_exact_mut(mean.len()) {
            for ((x, &m), &s) in row.iter_mut().zip(mean).zip(scale) {
                let v = (*x as f64 - m) * s;
                let v = if v < -clip { -clip } else { v };
                *x = (if v > clip { clip } else { v }) as f32;
            }
        }
    }
}

/// Reward scaling by the running standard deviation of each agent's discounted return
/// (CleanRL `NormalizeReward`: `r / sqrt(var(G) + ε)`, no mean shift).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RewardScaler {
    /// Statistics of the discounted return.
    pub stats: RunningMeanStd,
    /// Per-agent discounted return so far.
    pub returns: Vec<f64>,
    /// Discount.
    pub gamma: f64,
}

impl RewardScaler {
    /// Fresh scaler for `agents` agents.
    pub fn new(agents: usize, gamma: f64) -> Self {
        Self {
            stats: RunningMeanStd::new(1),
            returns: vec![0.0; agents],
            gamma,
        }
    }

    /// Scales one step of rewards in place; `done` resets an agent's return afterwards.
    pub fn scale(&mut self, rewards: &mut [f32], done: &[bool]) {
        let g: Vec<f32> = self
            .returns
            .iter_mut()
            .zip(rewards.iter())
            .map(|(ret, &r)| {
                *ret = *ret * self.gamma + r as f64;
                *ret as f32
            })
            .collect();
        self.stats.update(&g);
        let s = 1.0 / (self.stats.var[0] + NORM_EPS).sqrt();
        rewards.iter_mut().for_each(|r| *r = (*r as f64 * s) as f32);
        for (ret, &d) in self.returns.iter_mut().zip(done) {
            if d {
                *ret = 0.0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vectorised kernels give the plain loops' values bit for bit: column sums and
    /// squared deviations of rows with a large offset (where summation order shows), and
    /// normalised values inside and beyond the clip bound, a NaN left NaN.
    #[test]
    fn the_vectorised_kernels_are_the_scalar_loops() {
        let (dim, rows) = (13, 37);
        let mut rng = crate::rl::rng::Rng::new(7);
        let mut data: Vec<f32> = (0..dim * rows).map(|_| 1e4 + 50.0 * rng.normal()).collect();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let (mut sums, mut expected) = (vec![0f64; dim], vec![0f64; dim]);
        simd::dispatch(KColumnSums, (&mut sums[..], &data[..]));
        for row in data.chunks_exact(dim) {
            row.iter()
                .zip(&mut expected)
                .for_each(|(&x, m)| *m += x as f64);
        }
        assert_eq!(bits(&sums), bits(&expected), "column sums");
        let mean: Vec<f64> = sums.iter().map(|s| s / rows as f64).collect();
        let (mut sq, mut expected) = (vec![0f64; dim], vec![0f64; dim]);
        simd::dispatch(KColumnSquares, (&mut sq[..], &data[..], &mean[..]));
        for row in data.chunks_exact(dim) {
            for ((&x, v), m) in row.iter().zip(&mut expected).zip(&mean) {
                *v += (x as f64 - m) * (x as f64 - m);
            }
        }
        assert_eq!(bits(&sq), bits(&expected), "squared deviations");
        let mut norm = ObsNormalizer::new(dim, 1.5);
        norm.stats.update(&data);
        data[5] = f32::NAN;
        let frozen = norm.frozen();
        let expected: Vec<f32> = (data.chunks_exact(dim))
            .flat_map(|row| {
                let f = &frozen;
                row.iter().enumerate().map(move |(j, &x)| {
                    ((x as f64 - f.mean[j]) * f.scale[j]).clamp(-f.clip, f.clip) as f32
                })
            })
            .collect();
        frozen.apply(&mut data);
        assert!(data[5].is_nan());
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&data), bits(&expected));
        assert!(
            data.iter().any(|&x| x.abs() == 1.5),
            "some values reach the clip bound"
        );
    }

    #[test]
    fn merged_statistics_equal_the_whole_batch() {
        let data: Vec<f32> = (0..40).map(|i| ((i * 7) % 11) as f32 * 0.5 - 2.0).collect();
        let mut a = RunningMeanStd::new(2);
        a.update(&data[..16]);
        a.update(&data[16..]);
        let mut b = RunningMeanStd::new(2);
        b.update(&data);
        for i in 0..2 {
            assert!((a.mean[i] - b.mean[i]).abs() < 1e-9);
            assert!((a.var[i] - b.var[i]).abs() < 1e-9);
        }
        // Column 0 holds the even entries; its population mean by direct computation:
        let col: Vec<f64> = data.iter().step_by(2).map(|&x| x as f64).collect();
        let m = col.iter().sum::<f64>() / 20.0;
        assert!((b.mean[0] - m).abs() < 1e-4);
    }

    #[test]
    fn an_expert_anchor_keeps_a_feature_constant_in_rollouts_off_the_clip() {
        // Feature 0 is 0 in every rollout row; τ_E has it 0 or 1 in equal parts.
        let mut n = ObsNormalizer::new(1, 10.0);
        n.stats.update(&[0.0; 100]);
        let mut alone = [1.0f32];
        n.normalize(&mut alone);
        assert_eq!(
            alone[0], 10.0,
            "without an anchor the expert row is clipped"
        );
        let mut e = RunningMeanStd::new(1);
        e.update(&[0.0, 1.0, 0.0, 1.0]);
        n.anchor = Some(e);
        // Mixture: mean (0 + 0.5)/2 = 0.25, var (0 + 0.25)/2 + 0.5²/4 = 0.1875 (to the 1e-4
        // prior count of `RunningMeanStd::new`).
        let (m, v) = n.effective();
        assert!(
            (m[0] - 0.25).abs() < 1e-4 && (v[0] - 0.1875).abs() < 1e-4,
            "{m:?} {v:?}"
        );
        let mut row = [1.0f32];
        n.normalize(&mut row);
        assert!(
            (row[0] as f64 - 0.75 / 0.1875f64.sqrt()).abs() < 1e-3,
            "{row:?}"
        );
    }

    #[test]
    fn the_variance_floor_bounds_a_rare_feature() {
        let mut n = ObsNormalizer::new(1, 10.0);
        let mut rows = vec![0.0f32; 10_000];
        rows[0] = 1.0;
        n.stats.update(&rows);
        n.var_floor = 0.04;
        let mut x = [1.0f32];
        n.normalize(&mut x);
        // (1 − 1e-4) / sqrt(0.04) ≈ 5, not the clip.
        assert!((x[0] - 5.0).abs() < 1e-2, "{x:?}");
    }
}
