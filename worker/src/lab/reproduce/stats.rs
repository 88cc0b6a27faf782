//! The statistics of the report: Student's-t intervals over seeds and tail means of curves.

use crate::lab::Metrics;

/// Mean and the half-width of its 95 % confidence interval (Student's t) over seeds; the
/// half-width is NaN for one seed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Interval {
    pub(super) mean: f64,
    pub(super) half: f64,
}

impl Interval {
    pub(super) fn of(xs: &[f64]) -> Self {
        let n = xs.len();
        let mean = xs.iter().sum::<f64>() / n.max(1) as f64;
        if n < 2 {
            return Self {
                mean,
                half: f64::NAN,
            };
        }
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        // Two-sided 97.5 % quantiles of Student's t for 1–10 degrees of freedom.
        const T: [f64; 10] = [
            12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
        ];
        let t = T.get(n - 2).copied().unwrap_or(1.96);
        Self {
            mean,
            half: t * (var / n as f64).sqrt(),
        }
    }
    // `f64::max` drops a NaN: one seed's interval is its mean.
    pub(super) fn lo(&self) -> f64 {
        self.mean - self.half.max(0.0)
    }
    pub(super) fn hi(&self) -> f64 {
        self.mean + self.half.max(0.0)
    }
    /// `0.93 ± 0.05`, or `0.93` for one seed; `{p}` digits.
    pub(super) fn show(&self, p: usize) -> String {
        if self.half.is_nan() {
            format!("{:.p$}", self.mean)
        } else {
            format!("{:.p$} ± {:.p$}", self.mean, self.half)
        }
    }
}

pub(super) fn last_mean(m: &Metrics, key: &str, frac: f64) -> Option<(f64, f64)> {
    let v = m.get(key)?;
    if v.is_empty() {
        return None;
    }
    let k = ((v.len() as f64 * frac).ceil() as usize).clamp(1, v.len());
    let tail: Vec<f64> = v[v.len() - k..].iter().map(|p| p.1).collect();
    let mean = tail.iter().sum::<f64>() / k as f64;
    let sd = (tail.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / k as f64).sqrt();
    Some((mean, sd))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intervals_use_students_t() {
        let i = Interval::of(&[1.0, 2.0, 3.0]);
        assert_eq!(i.mean, 2.0);
        assert!((i.half - 4.303 * (1.0f64 / 3.0).sqrt()).abs() < 1e-9);
        let one = Interval::of(&[0.5]);
        assert_eq!(
            (one.lo(), one.hi(), one.show(2)),
            (0.5, 0.5, "0.50".to_string())
        );
    }
}
