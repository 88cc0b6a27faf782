//! Networks and optimiser: a tanh MLP on candle `Var`s with orthogonal init, its input
//! gradient (for the discriminator's gradient penalty), and AdamW with moments we own so that
//! they checkpoint exactly.
//!
//! Weights are stored `[in, out]` so that a layer is `x · W + b` with no transpose; the policy
//! export transposes them to PyTorch's `[out, in]`.

use std::cell::{Cell, RefCell};

use candle_core::{
    CpuStorage, CustomOp1, CustomOp2, CustomOp3, DType, Device, InplaceOp1, InplaceOp2, Layout,
    Shape, Tensor, Var, backend::BackendStorage, backprop::GradStore,
};

use super::rng::Rng;
use crate::simd;
use crate::threads::Threads;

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
        let out = simd::dispatch(k_tanh, &data[start..end]);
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

#[inline(always)]
fn k_tanh(x: &[f32]) -> Vec<f32> {
    x.iter().map(|&x| fast_tanh(x)).collect()
}

#[inline(always)]
fn k_bias_act((z, bias, tanh): (&mut [f32], &[f32], bool)) {
    for row in z.chunks_exact_mut(bias.len()) {
        for (v, &c) in row.iter_mut().zip(bias) {
            let a = *v + c;
            *v = if tanh { fast_tanh(a) } else { a };
        }
    }
}

#[inline(always)]
fn k_tanh_grad((g, y): (&[f32], &[f32])) -> Vec<f32> {
    g.iter()
        .zip(y)
        .map(|(&g, &y)| g * (-(y * y) + 1.0))
        .collect()
}

#[inline(always)]
fn k_column_sum((d, n): (&[f32], usize)) -> Vec<f32> {
    let mut acc = vec![0f32; n];
    for row in d.chunks_exact(n) {
        for (a, &v) in acc.iter_mut().zip(row) {
            *a += v;
        }
    }
    acc
}

#[inline(always)]
fn k_sum_squares(g: &[f32]) -> f64 {
    // Eight partial sums (vectorisable); f64 accumulation keeps it as exact as one.
    let mut acc = [0f64; 8];
    let mut chunks = g.chunks_exact(8);
    for c in &mut chunks {
        for (a, &x) in acc.iter_mut().zip(c) {
            *a += (x as f64) * (x as f64);
        }
    }
    for (a, &x) in acc.iter_mut().zip(chunks.remainder()) {
        *a += (x as f64) * (x as f64);
    }
    acc.iter().sum()
}

/// The AdamW kernel's operands: parameter, first and second moments, gradient (`None`: zero).
type AdamArgs<'a> = (
    &'a mut [f32],
    &'a mut [f32],
    &'a mut [f32],
    Option<&'a [f32]>,
    AdamConsts,
);

#[inline(always)]
fn k_adam((p, m, s, g, k): AdamArgs<'_>) {
    match g {
        Some(g) => {
            for (((p, m), s), &g) in p.iter_mut().zip(m.iter_mut()).zip(s.iter_mut()).zip(g) {
                let gj = g * k.scale;
                *m = k.b1 * *m + (1.0 - k.b1) * gj;
                *s = k.b2 * *s + (1.0 - k.b2) * gj * gj;
                *p = *p * k.decay - k.step_size * *m / (s.sqrt() / k.bc2_sqrt + k.eps);
            }
        }
        None => {
            for ((p, m), s) in p.iter_mut().zip(m.iter_mut()).zip(s.iter_mut()) {
                *m *= k.b1;
                *s *= k.b2;
                *p = *p * k.decay - k.step_size * *m / (s.sqrt() / k.bc2_sqrt + k.eps);
            }
        }
    }
}

/// The contiguous f32 slice of a CPU storage.
fn f32_slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(d) = s else {
        candle_core::bail!("{what}: f32 only");
    };
    let Some((a, b)) = l.contiguous_offsets() else {
        candle_core::bail!("{what}: contiguous input only");
    };
    Ok(&d[a..b])
}

/// One affine layer `x · W + b`, optionally followed by [`fast_tanh`], as a single candle op:
/// the forward writes the bias and the activation into the matmul's output in place (no
/// broadcast tensor, no second pass), and the backward is `dz = g·(1 − y²)` in one pass,
/// `dW = xᵀ·dz`, `db = Σ_rows dz` (in row order, as candle's `sum` over dim 0) and `dx = dz·Wᵀ`
/// only when `x` needs a gradient — candle's own matmul backward always computes `dx`, which
/// for a first layer on observations is wasted work. Bit-for-bit the same values as
/// `x.matmul(W)?.broadcast_add(b)?` (then `FastTanh`) and their autograd.
#[derive(Debug, Clone, Copy)]
pub struct LinearOp {
    /// Apply tanh after the affine map.
    pub tanh: bool,
}

impl CustomOp3 for LinearOp {
    fn name(&self) -> &'static str {
        if self.tanh { "linear-tanh" } else { "linear" }
    }

    fn cpu_fwd(
        &self,
        x: &CpuStorage,
        xl: &Layout,
        w: &CpuStorage,
        wl: &Layout,
        b: &CpuStorage,
        bl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (m, k) = xl.shape().dims2()?;
        let (k2, n) = wl.shape().dims2()?;
        if k != k2 || bl.shape().dims() != [n] {
            candle_core::bail!(
                "{}: shapes {:?} · {:?} + {:?}",
                self.name(),
                xl.shape(),
                wl.shape(),
                bl.shape()
            );
        }
        let bias = f32_slice(b, bl, self.name())?;
        let CpuStorage::F32(mut z) = x.matmul(w, (1, m, n, k), xl, wl)? else {
            candle_core::bail!("{}: f32 only", self.name());
        };
        simd::dispatch(k_bias_act, (&mut z[..], bias, self.tanh));
        Ok((CpuStorage::F32(z), Shape::from((m, n))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let dz = if self.tanh {
            grad.contiguous()?
                .apply_op2_no_bwd(&res.contiguous()?, &TanhGrad)?
        } else {
            grad.contiguous()?
        };
        let dw = x.t()?.matmul(&dz)?;
        let db = dz.apply_op1_no_bwd(&ColumnSum)?;
        let dx = if x.track_op() {
            Some(dz.matmul(&w.t()?)?)
        } else {
            None
        };
        Ok((dx, Some(dw), Some(db)))
    }
}

/// `(g, y) ↦ g·(1 − y²)`, the tanh backward in one pass (the same rounding as candle's
/// `g * y.sqr().affine(-1, 1)`).
#[derive(Debug, Clone, Copy)]
struct TanhGrad;

impl CustomOp2 for TanhGrad {
    fn name(&self) -> &'static str {
        "tanh-grad"
    }

    fn cpu_fwd(
        &self,
        g: &CpuStorage,
        gl: &Layout,
        y: &CpuStorage,
        yl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (g, y) = (
            f32_slice(g, gl, "tanh-grad")?,
            f32_slice(y, yl, "tanh-grad")?,
        );
        if g.len() != y.len() {
            candle_core::bail!("tanh-grad: {} vs {} elements", g.len(), y.len());
        }
        let out = simd::dispatch(k_tanh_grad, (g, y));
        Ok((CpuStorage::F32(out), gl.shape().clone()))
    }
}

/// `[m, n] ↦ [n]`, the sum over rows, accumulated row by row (the order of candle's
/// contiguous `sum_keepdim(0)`), vectorised across columns.
#[derive(Debug, Clone, Copy)]
struct ColumnSum;

impl CustomOp1 for ColumnSum {
    fn name(&self) -> &'static str {
        "column-sum"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let (_, n) = l.shape().dims2()?;
        let d = f32_slice(s, l, "column-sum")?;
        let acc = simd::dispatch(k_column_sum, (d, n));
        Ok((CpuStorage::F32(acc), Shape::from(n)))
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
            let op = LinearOp { tanh: i != last };
            h = h.apply_op3(l.w.as_tensor(), l.b.as_tensor(), op)?;
            if i == last {
                return Ok((h, hs));
            }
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
        self.step_on(vars, grads, max_grad_norm, &Threads::single())
    }

    /// [`step`](Self::step) with the parameters updated side by side on `threads` (each
    /// parameter's update is independent, so the result is one thread's bit for bit).
    pub fn step_on(
        &mut self,
        vars: &[&Var],
        grads: &GradStore,
        max_grad_norm: Option<f64>,
        threads: &Threads,
    ) -> candle_core::Result<f64> {
        // Pass 1: the global norm, read straight from the gradients' storage (no copies).
        let sq = Cell::new(0f64);
        for v in vars {
            if let Some(g) = grads.get(v.as_tensor()) {
                g.inplace_op1(&SumSquares(&sq))?;
            }
        }
        let norm = sq.get().sqrt();
        let scale = match max_grad_norm {
            Some(max) if norm > max => (max / (norm + 1e-6)) as f32,
            _ => 1.0,
        };
        self.t += 1;
        let t = self.t as i32;
        let (b1, b2) = (self.beta1 as f32, self.beta2 as f32);
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2 = 1.0 - self.beta2.powi(t);
        let k = AdamConsts {
            scale,
            b1,
            b2,
            step_size: (self.lr / bc1) as f32,
            bc2_sqrt: bc2.sqrt() as f32,
            eps: self.eps as f32,
            decay: (1.0 - self.lr * self.weight_decay) as f32,
        };
        // Pass 2: one fused loop per parameter, writing the parameter in place.
        let jobs: Vec<_> = vars
            .iter()
            .zip(self.m.iter_mut().zip(self.v.iter_mut()))
            .collect();
        threads
            .map(jobs, |(v, (m, s))| {
                let op = AdamUpdate {
                    k,
                    moments: RefCell::new((m, s)),
                };
                match grads.get(v.as_tensor()) {
                    Some(g) => v.as_tensor().inplace_op2(g, &op),
                    None => v.as_tensor().inplace_op1(&op),
                }
            })
            .into_iter()
            .collect::<candle_core::Result<()>>()?;
        Ok(norm)
    }
}

/// Adds `Σ g²` (in f64) of a tensor to the cell; reads only (an in-place op just to reach the
/// storage without copying it out).
struct SumSquares<'a>(&'a Cell<f64>);

impl InplaceOp1 for SumSquares<'_> {
    fn name(&self) -> &'static str {
        "sum-squares"
    }

    fn cpu_fwd(&self, s: &mut CpuStorage, l: &Layout) -> candle_core::Result<()> {
        let g = f32_slice(s, l, "sum-squares")?;
        self.0.set(self.0.get() + simd::dispatch(k_sum_squares, g));
        Ok(())
    }
}

/// The per-step constants of [`AdamW::step`].
#[derive(Debug, Clone, Copy)]
struct AdamConsts {
    scale: f32,
    b1: f32,
    b2: f32,
    step_size: f32,
    bc2_sqrt: f32,
    eps: f32,
    decay: f32,
}

/// The AdamW update of one parameter, in place on its storage, with its moments; as an
/// [`InplaceOp2`] with the gradient, or an [`InplaceOp1`] for a parameter without one (zero
/// gradient).
struct AdamUpdate<'a> {
    k: AdamConsts,
    moments: RefCell<(&'a mut Vec<f32>, &'a mut Vec<f32>)>,
}

fn f32_slice_mut<'a>(
    s: &'a mut CpuStorage,
    l: &Layout,
    what: &str,
) -> candle_core::Result<&'a mut [f32]> {
    let CpuStorage::F32(d) = s else {
        candle_core::bail!("{what}: f32 only");
    };
    let Some((a, b)) = l.contiguous_offsets() else {
        candle_core::bail!("{what}: contiguous input only");
    };
    Ok(&mut d[a..b])
}

impl AdamUpdate<'_> {
    fn run(&self, p: &mut [f32], g: Option<&[f32]>) -> candle_core::Result<()> {
        let mut guard = self.moments.borrow_mut();
        let (m, s) = &mut *guard;
        if m.len() != p.len() || s.len() != p.len() || g.is_some_and(|g| g.len() != p.len()) {
            candle_core::bail!("adamw: moment or gradient size does not match the parameter");
        }
        simd::dispatch(k_adam, (p, &mut m[..], &mut s[..], g, self.k));
        Ok(())
    }
}

impl InplaceOp2 for AdamUpdate<'_> {
    fn name(&self) -> &'static str {
        "adamw"
    }

    fn cpu_fwd(
        &self,
        p: &mut CpuStorage,
        pl: &Layout,
        g: &CpuStorage,
        gl: &Layout,
    ) -> candle_core::Result<()> {
        let g = f32_slice(g, gl, "adamw")?;
        self.run(f32_slice_mut(p, pl, "adamw")?, Some(g))
    }
}

impl InplaceOp1 for AdamUpdate<'_> {
    fn name(&self) -> &'static str {
        "adamw"
    }

    fn cpu_fwd(&self, p: &mut CpuStorage, pl: &Layout) -> candle_core::Result<()> {
        self.run(f32_slice_mut(p, pl, "adamw")?, None)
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
    fn linear_op_matches_the_unfused_graph_bit_for_bit() -> candle_core::Result<()> {
        let mut rng = Rng::new(5);
        let dev = &Device::Cpu;
        let mut r = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.normal()).collect() };
        let x = Var::from_tensor(&Tensor::from_vec(r(7 * 9), (7, 9), dev)?)?;
        let w = Var::from_tensor(&Tensor::from_vec(r(9 * 6), (9, 6), dev)?)?;
        let b = Var::from_tensor(&Tensor::from_vec(r(6), 6, dev)?)?;
        let up = Tensor::from_vec(r(7 * 6), (7, 6), dev)?;
        for tanh in [true, false] {
            let fused = x
                .as_tensor()
                .apply_op3(w.as_tensor(), b.as_tensor(), LinearOp { tanh })?;
            let z = x
                .as_tensor()
                .matmul(w.as_tensor())?
                .broadcast_add(b.as_tensor())?;
            let plain = if tanh { z.apply_op1(FastTanh)? } else { z };
            let v = |t: &Tensor| t.flatten_all()?.to_vec1::<f32>();
            assert_eq!(v(&fused)?, v(&plain)?);
            let gf = (&fused * &up)?.sum_all()?.backward()?;
            let gp = (&plain * &up)?.sum_all()?.backward()?;
            for var in [&x, &w, &b] {
                let (a, e) = (gf.get(var.as_tensor()), gp.get(var.as_tensor()));
                assert_eq!(v(a.expect("fused grad"))?, v(e.expect("plain grad"))?);
            }
        }
        Ok(())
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
