//! Orthogonal weight initialisation.

use crate::interrupt;
use crate::rl::rng::Rng;

/// Orthogonal matrix `[rows, cols]` scaled by `gain` (Saxe et al. 2014; PyTorch's
/// `nn.init.orthogonal_`): Gram–Schmidt on a Gaussian matrix; rows (or columns, whichever
/// are fewer) are orthonormal.
/// Gives up with an error when [`interrupt::requested`] (a large layer takes seconds).
pub fn orthogonal(
    rows: usize,
    cols: usize,
    gain: f64,
    rng: &mut Rng,
) -> candle_core::Result<Vec<f32>> {
    let (n, len) = if rows <= cols {
        (rows, cols)
    } else {
        (cols, rows)
    };
    // n vectors of length `len`, orthonormalised in turn (modified Gram–Schmidt).
    let mut q: Vec<Vec<f64>> = Vec::with_capacity(n);
    while q.len() < n {
        if q.len().is_multiple_of(64) && interrupt::requested() {
            return Err(candle_core::Error::Msg(interrupt::MESSAGE.into()));
        }
        let mut v: Vec<f64> = (0..len).map(|_| rng.normal() as f64).collect();
        for u in &q {
            let d: f64 = v.iter().zip(u).map(|(a, b)| a * b).sum();
            v.iter_mut().zip(u).for_each(|(a, b)| *a -= d * b);
        }
        let norm = v.iter().map(|a| a * a).sum::<f64>().sqrt();
        if norm > 1e-8 {
            v.iter_mut().for_each(|a| *a /= norm);
            q.push(v);
        }
    }
    let mut out = vec![0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            let x = if rows <= cols { q[r][c] } else { q[c][r] };
            out[r * cols + c] = (gain * x) as f32;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orthogonal_rows_are_orthonormal() {
        let mut rng = Rng::new(1);
        let (r, c) = (4, 9);
        let w = orthogonal(r, c, 1.0, &mut rng).unwrap();
        for i in 0..r {
            for j in 0..r {
                let d: f32 = (0..c).map(|k| w[i * c + k] * w[j * c + k]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((d - want).abs() < 1e-5, "({i},{j}) {d}");
            }
        }
    }
}
