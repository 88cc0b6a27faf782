//! Networks and optimiser: a tanh MLP on candle `Var`s with orthogonal init, its input
//! gradient (for the discriminator's gradient penalty), and AdamW with moments we own so that
//! they checkpoint exactly.
//!
//! Weights are stored `[in, out]` so that a layer is `x · W + b` with no transpose; the policy
//! export transposes them to PyTorch's `[out, in]`.

use candle_core::{
    CpuStorage, CustomOp1, DType, Device, Layout, Shape, Tensor, Var, backprop::GradStore,
};

use super::rng::Rng;

/// One affine layer.
#[derive(Debug)]
pub struct Linear {
    /// Weight, `[in, out]`.
    pub w: Var,
    /// Bias, `[out]`.
    pub b: Var,
}

/// Fully connected network: `hidden.len()` tanh layers, then a linear output layer.
#[derive(Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
    in_dim: usize,
    out_dim: usize,
    hidden: Vec<usize>,
}

/// Orthogonal matrix `[rows, cols]` scaled by `gain` (Saxe et al. 2014; PyTorch's
/// `nn.init.orthogonal_`): Gram–Schmidt on a Gaussian matrix; rows (or columns, whichever
/// are fewer) are orthonormal.
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut Rng) -> Vec<f32> {
    let (n, len) = if rows <= cols {
        (rows, cols)
    } else {
        (cols, rows)
    };
    // n vectors of length `len`, orthonormalised in turn (modified Gram–Schmidt).
    let mut q: Vec<Vec<f64>> = Vec::with_capacity(n);
    while q.len() < n {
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
    out
}

/// tanh as one vectorisable pass (Eigen's `generic_fast_tanh_float` rational approximation,
/// within a few ulp of `f32::tanh`); candle's own CPU `tanh` is a scalar libm call per
/// element, ≈ 19 % of a 3 × 512 PPO update in `perf` (see BENCHMARKS.md). Backward:
/// `grad · (1 − tanh²)`.
#[derive(Debug, Clone, Copy)]
pub struct FastTanh;

/// The rational approximation of [`FastTanh`] for one value.
#[inline]
pub fn fast_tanh(x: f32) -> f32 {
    const A: [f32; 7] = [
        4.893_524_6e-3,
        6.372_619_3e-4,
        1.485_722_4e-5,
        5.122_297e-8,
        -8.604_672e-11,
        2.000_188e-13,
        -2.760_768_5e-16,
    ];
    const B: [f32; 4] = [4.893_525e-3, 2.268_434_6e-3, 1.185_347_1e-4, 1.198_258_4e-6];
    let x = x.clamp(-7.905_311, 7.905_311);
    let x2 = x * x;
    let mut p = x2 * A[6] + A[5];
    p = x2 * p + A[4];
    p = x2 * p + A[3];
    p = x2 * p + A[2];
    p = x2 * p + A[1];
    p = x2 * p + A[0];
    p *= x;
    let mut q = x2 * B[3] + B[2];
    q = x2 * q + B[1];
    q = x2 * q + B[0];
    p / q
}

impl CustomOp1 for FastTanh {
    fn name(&self) -> &'static str {
        "fast-tanh"
    }

    fn cpu_fwd(
        &self,
        storage: &CpuStorage,
        layout: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let CpuStorage::F32(data) = storage else {
            candle_core::bail!("fast-tanh: f32 only");
        };
        let Some((start, end)) = layout.contiguous_offsets() else {
            candle_core::bail!("fast-tanh: contiguous input only");
        };
        let out: Vec<f32> = data[start..end].iter().map(|&x| fast_tanh(x)).collect();
        Ok((CpuStorage::F32(out), layout.shape().clone()))
    }

    fn bwd(
        &self,
        _arg: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        Ok(Some((grad_res * res.sqr()?.affine(-1.0, 1.0)?)?))
    }
}

impl Mlp {
    /// A new network with orthogonal weights (gain √2 on hidden layers, `out_gain` on the
    /// output layer, the CleanRL choice) and zero biases.
    pub fn new(
        in_dim: usize,
        hidden: &[usize],
        out_dim: usize,
        out_gain: f64,
        rng: &mut Rng,
    ) -> candle_core::Result<Self> {
        let mut layers = Vec::new();
        let mut prev = in_dim;
        let sizes: Vec<(usize, f64)> = hidden
            .iter()
            .map(|&h| (h, std::f64::consts::SQRT_2))
            .chain(std::iter::once((out_dim, out_gain)))
            .collect();
        for (n, gain) in sizes {
            let w = orthogonal(prev, n, gain, rng);
            layers.push(Linear {
                w: Var::from_tensor(&Tensor::from_vec(w, (prev, n), &Device::Cpu)?)?,
                b: Var::zeros(n, DType::F32, &Device::Cpu)?,
            });
            prev = n;
        }
        Ok(Self {
            layers,
            in_dim,
            out_dim,
            hidden: hidden.to_vec(),
        })
    }

    /// Input width.
    pub fn in_dim(&self) -> usize {
        self.in_dim
    }

    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.out_dim
    }

    /// Hidden layer widths.
    pub fn hidden(&self) -> &[usize] {
        &self.hidden
    }

    /// The layers, input first.
    pub fn layers(&self) -> &[Linear] {
        &self.layers
    }

    /// `x [B, in] → [B, out]`.
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        Ok(self.forward_with_hidden(x)?.0)
    }

    /// Forward pass that also returns each hidden activation (for [`Mlp::input_grad`]).
    pub fn forward_with_hidden(&self, x: &Tensor) -> candle_core::Result<(Tensor, Vec<Tensor>)> {
        let mut h = x.clone();
        let mut hs = Vec::with_capacity(self.hidden.len());
        let last = self.layers.len() - 1;
        for (i, l) in self.layers.iter().enumerate() {
            let z = h.matmul(l.w.as_tensor())?.broadcast_add(l.b.as_tensor())?;
            if i == last {
                return Ok((z, hs));
            }
            h = z.apply_op1(FastTanh)?;
            hs.push(h.clone());
        }
        unreachable!("an Mlp always has an output layer")
    }

    /// Gradient of the (single) output with respect to the input, `[B, in]`, written as tensor
    /// ops so that it is itself differentiable in the weights (candle has no double backward).
    /// `hs` are the hidden activations from [`Mlp::forward_with_hidden`] on the same input of
    /// `batch` rows.
    ///
    /// Chain rule for `y = w_Lᵀ h_{L−1} + b`, `h_k = tanh(h_{k−1} W_k + b_k)`:
    /// `g_{L−1} = w_Lᵀ`, `g_{k−1} = (g_k ⊙ (1 − h_k²)) W_kᵀ`, and `∂y/∂x = g_0`.
    pub fn input_grad(&self, batch: usize, hs: &[Tensor]) -> candle_core::Result<Tensor> {
        assert_eq!(self.out_dim, 1, "input_grad is for scalar-output networks");
        let last = &self.layers[self.layers.len() - 1];
        // [B, n]: every row is w_Lᵀ.
        let mut g = last
            .w
            .as_tensor()
            .t()?
            .broadcast_as((batch, last.w.dim(0)?))?;
        for k in (0..hs.len()).rev() {
            let dtanh = hs[k].sqr()?.affine(-1.0, 1.0)?;
            g = (g * dtanh)?.matmul(&self.layers[k].w.as_tensor().t()?)?;
        }
        Ok(g)
    }

    /// Named parameters, `l{i}.weight` (`[in, out]`) and `l{i}.bias`.
    pub fn named_vars(&self) -> Vec<(String, &Var)> {
        let mut v = Vec::new();
        for (i, l) in self.layers.iter().enumerate() {
            v.push((format!("l{i}.weight"), &l.w));
            v.push((format!("l{i}.bias"), &l.b));
        }
        v
    }

    /// The parameters in a fixed order.
    pub fn vars(&self) -> Vec<&Var> {
        self.named_vars().into_iter().map(|(_, v)| v).collect()
    }
}

/// AdamW (Loshchilov & Hutter 2019) with decoupled weight decay, as `torch.optim.AdamW`; the
/// moments are plain vectors so that a checkpoint restores them bit for bit.
#[derive(Debug, Clone, PartialEq)]
pub struct AdamW {
    /// Learning rate (changed by annealing).
    pub lr: f64,
    /// First-moment decay.
    pub beta1: f64,
    /// Second-moment decay.
    pub beta2: f64,
    /// Denominator ε (CleanRL uses 1e-5).
    pub eps: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
    /// Steps taken.
    pub t: u64,
    /// First moments, one vector per parameter.
    pub m: Vec<Vec<f32>>,
    /// Second moments.
    pub v: Vec<Vec<f32>>,
}

impl AdamW {
    /// An optimiser for parameters with the given element counts.
    pub fn new(sizes: &[usize], lr: f64, eps: f64, weight_decay: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps,
            weight_decay,
            t: 0,
            m: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            v: sizes.iter().map(|&n| vec![0.0; n]).collect(),
        }
    }

    /// An optimiser sized for `vars`.
    pub fn for_vars(vars: &[&Var], lr: f64, eps: f64, weight_decay: f64) -> Self {
        let sizes: Vec<usize> = vars.iter().map(|v| v.elem_count()).collect();
        Self::new(&sizes, lr, eps, weight_decay)
    }

    /// One step on `vars` from `grads`, with the global gradient norm clipped to
    /// `max_grad_norm` first (`torch.nn.utils.clip_grad_norm_`). Parameters without a
    /// gradient are treated as having a zero gradient. Returns the norm before clipping.
    pub fn step(
        &mut self,
        vars: &[&Var],
        grads: &GradStore,
        max_grad_norm: Option<f64>,
    ) -> candle_core::Result<f64> {
        let mut gs: Vec<Option<Vec<f32>>> = Vec::with_capacity(vars.len());
        let mut sq = 0f64;
        for v in vars {
            let g = match grads.get(v.as_tensor()) {
                Some(g) => Some(g.flatten_all()?.to_vec1::<f32>()?),
                None => None,
            };
            if let Some(g) = &g {
                sq += g.iter().map(|x| (*x as f64) * (*x as f64)).sum::<f64>();
            }
            gs.push(g);
        }
        let norm = sq.sqrt();
        let scale = match max_grad_norm {
            Some(max) if norm > max => (max / (norm + 1e-6)) as f32,
            _ => 1.0,
        };
        self.t += 1;
        let t = self.t as i32;
        let (b1, b2) = (self.beta1 as f32, self.beta2 as f32);
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2 = 1.0 - self.beta2.powi(t);
        let step_size = (self.lr / bc1) as f32;
        let bc2_sqrt = bc2.sqrt() as f32;
        let eps = self.eps as f32;
        let decay = (1.0 - self.lr * self.weight_decay) as f32;
        for (i, v) in vars.iter().enumerate() {
            let mut p = v.flatten_all()?.to_vec1::<f32>()?;
            let (m, s) = (&mut self.m[i], &mut self.v[i]);
            match &gs[i] {
                Some(g) => {
                    for j in 0..p.len() {
                        let gj = g[j] * scale;
                        m[j] = b1 * m[j] + (1.0 - b1) * gj;
                        s[j] = b2 * s[j] + (1.0 - b2) * gj * gj;
                        p[j] = p[j] * decay - step_size * m[j] / (s[j].sqrt() / bc2_sqrt + eps);
                    }
                }
                None => {
                    for j in 0..p.len() {
                        m[j] *= b1;
                        s[j] *= b2;
                        p[j] = p[j] * decay - step_size * m[j] / (s[j].sqrt() / bc2_sqrt + eps);
                    }
                }
            }
            v.set(&Tensor::from_vec(p, v.shape(), &Device::Cpu)?)?;
        }
        Ok(norm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_tanh_matches_libm() {
        let mut worst = 0f32;
        for i in -20_000..=20_000 {
            let x = i as f32 * 1e-3;
            worst = worst.max((fast_tanh(x) - x.tanh()).abs());
        }
        assert!(worst < 2e-6, "max error {worst}");
    }

    #[test]
    fn orthogonal_rows_are_orthonormal() {
        let mut rng = Rng::new(1);
        let (r, c) = (4, 9);
        let w = orthogonal(r, c, 1.0, &mut rng);
        for i in 0..r {
            for j in 0..r {
                let d: f32 = (0..c).map(|k| w[i * c + k] * w[j * c + k]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((d - want).abs() < 1e-5, "({i},{j}) {d}");
            }
        }
    }

    #[test]
    fn input_grad_matches_finite_differences() -> candle_core::Result<()> {
        let mut rng = Rng::new(3);
        let net = Mlp::new(3, &[5, 4], 1, 1.0, &mut rng)?;
        let x = vec![0.3f32, -0.7, 1.1];
        let xt = Tensor::from_vec(x.clone(), (1, 3), &Device::Cpu)?;
        let (_, hs) = net.forward_with_hidden(&xt)?;
        let g = net.input_grad(1, &hs)?.flatten_all()?.to_vec1::<f32>()?;
        for i in 0..3 {
            let h = 1e-3f32;
            let mut xp = x.clone();
            xp[i] += h;
            let mut xm = x.clone();
            xm[i] -= h;
            let f = |v: Vec<f32>| -> candle_core::Result<f32> {
                net.forward(&Tensor::from_vec(v, (1, 3), &Device::Cpu)?)?
                    .flatten_all()?
                    .to_vec1::<f32>()
                    .map(|o| o[0])
            };
            let fd = (f(xp)? - f(xm)?) / (2.0 * h);
            assert!((fd - g[i]).abs() < 2e-3, "dim {i}: fd {fd} vs {}", g[i]);
        }
        Ok(())
    }

    #[test]
    fn adamw_first_step_moves_each_weight_by_lr() -> candle_core::Result<()> {
        // With bias correction, Adam's first step is lr · g/|g| = ±lr per coordinate
        // (ε negligible); weight decay 0.
        let v = Var::from_tensor(&Tensor::new(&[1.0f32, -2.0], &Device::Cpu)?)?;
        let loss = v.as_tensor().sqr()?.sum_all()?; // grad = 2v = [2, -4]
        let grads = loss.backward()?;
        let mut opt = AdamW::for_vars(&[&v], 0.1, 1e-8, 0.0);
        let norm = opt.step(&[&v], &grads, None)?;
        assert!((norm - 20f64.sqrt()).abs() < 1e-5);
        let p = v.as_tensor().to_vec1::<f32>()?;
        assert!(
            (p[0] - 0.9).abs() < 1e-6 && (p[1] + 1.9).abs() < 1e-6,
            "{p:?}"
        );
        Ok(())
    }
}
