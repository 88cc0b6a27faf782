//! AdamW with moments we own, so that they checkpoint exactly, its global gradient-norm
//! clipping, and the parameters updated side by side on the compute threads.

use std::cell::RefCell;
use std::ops::Range;

use candle_core::{CpuStorage, InplaceOp1, InplaceOp2, Layout, Var, backprop::GradStore};

use super::nn::f32_slice;
use crate::simd::{self, Kernel};
use crate::threads::Threads;

/// `Σ x²` of a block, in f64.
struct KSumSquares;

impl<'a> Kernel<&'a [f32]> for KSumSquares {
    type Output = f64;

    #[inline(always)]
    fn run(g: &'a [f32]) -> f64 {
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
}

/// The AdamW kernel's operands: parameter, first and second moments, gradient (`None`: zero).
type AdamArgs<'a> = (
    &'a mut [f32],
    &'a mut [f32],
    &'a mut [f32],
    Option<&'a [f32]>,
    AdamConsts,
);

/// One AdamW update of a parameter and its moments, in place.
struct KAdam;

impl<'a> Kernel<AdamArgs<'a>> for KAdam {
    type Output = ();

    #[inline(always)]
    fn run((p, m, s, g, k): AdamArgs<'a>) {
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
}

/// AdamW (Loshchilov & Hutter 2019) with decoupled weight decay, as `torch.optim.AdamW`; the
/// moments are plain vectors so that a checkpoint restores them bit for bit.
#[derive(Debug, Clone, PartialEq)]
pub struct AdamW {
    /// Learning rate (changed by annealing).
    pub(crate) lr: f64,
    /// First-moment decay.
    pub(crate) beta1: f64,
    /// Second-moment decay.
    pub(crate) beta2: f64,
    /// Denominator ε (CleanRL uses 1e-5).
    pub(crate) eps: f64,
    /// Decoupled weight decay.
    pub(crate) weight_decay: f64,
    /// Steps taken.
    pub(crate) t: u64,
    /// First moments, one vector per parameter.
    pub(crate) m: Vec<Vec<f32>>,
    /// Second moments.
    pub(crate) v: Vec<Vec<f32>>,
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
        // Pass 1: the global norm, read straight from the gradients' storage (no copies): each
        // parameter's blocks' partial sums side by side (at the paper's sizes a quarter of a
        // millisecond a step on one thread), added up in parameter and block order.
        let partials = threads.map(vars.to_vec(), |v| -> candle_core::Result<Vec<f64>> {
            let blocks = RefCell::new(Vec::new());
            if let Some(g) = grads.get(v.as_tensor()) {
                g.inplace_op1(&SumSquares(&blocks))?;
            }
            Ok(blocks.into_inner())
        });
        let mut sq = 0f64;
        for blocks in partials {
            sq = blocks?.into_iter().fold(sq, |sq, x| sq + x);
        }
        let norm = sq.sqrt();
        let k = self.begin_step(norm, max_grad_norm);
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

    /// Counts a step whose gradients have the global norm `norm` and gives its constants:
    /// the clipping scale for `max_grad_norm` and the bias corrections of step `t`.
    pub(crate) fn begin_step(&mut self, norm: f64, max_grad_norm: Option<f64>) -> AdamConsts {
        let scale = match max_grad_norm {
            Some(max) if norm > max => (max / (norm + 1e-6)) as f32,
            _ => 1.0,
        };
        self.t += 1;
        let t = self.t as i32;
        let bc1 = 1.0 - self.beta1.powi(t);
        let bc2 = 1.0 - self.beta2.powi(t);
        AdamConsts {
            scale,
            b1: self.beta1 as f32,
            b2: self.beta2 as f32,
            step_size: (self.lr / bc1) as f32,
            bc2_sqrt: bc2.sqrt() as f32,
            eps: self.eps as f32,
            decay: (1.0 - self.lr * self.weight_decay) as f32,
        }
    }

    /// The moments of parameter `i`, elements `range`.
    pub(crate) fn moments(&mut self, i: usize, range: Range<usize>) -> (&mut [f32], &mut [f32]) {
        (&mut self.m[i][range.clone()], &mut self.v[i][range])
    }
}

/// Elements whose squares are summed as one f64 partial sum of the global gradient norm, the
/// partials then added in order: so the norm has the same bits whichever threads take which
/// blocks ([`super::replicas`]).
pub(crate) const NORM_BLOCK: usize = 1024;

/// `Σ g²` of `g` block by block of [`NORM_BLOCK`], each block's partial handed to `add` in
/// order.
pub(crate) fn block_sum_squares(g: &[f32], mut add: impl FnMut(f64)) {
    for block in g.chunks(NORM_BLOCK) {
        add(simd::dispatch(KSumSquares, block));
    }
}

/// One AdamW update of the parameter elements `p` with their moments and gradient
/// (`None`: zero), constants from [`AdamW::begin_step`].
pub(crate) fn update(
    k: AdamConsts,
    p: &mut [f32],
    (m, s): (&mut [f32], &mut [f32]),
    g: Option<&[f32]>,
) {
    simd::dispatch(KAdam, (p, m, s, g, k));
}

/// `Σ g²` (in f64) of a tensor's blocks of [`NORM_BLOCK`], in order; reads only (an in-place
/// op just to reach the storage without copying it out).
struct SumSquares<'a>(&'a RefCell<Vec<f64>>);

impl InplaceOp1 for SumSquares<'_> {
    fn name(&self) -> &'static str {
        "sum-squares"
    }

    fn cpu_fwd(&self, s: &mut CpuStorage, l: &Layout) -> candle_core::Result<()> {
        let g = f32_slice(s, l, "sum-squares")?;
        block_sum_squares(g, |x| self.0.borrow_mut().push(x));
        Ok(())
    }
}

/// The per-step constants of [`AdamW::step`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct AdamConsts {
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

pub(crate) fn f32_slice_mut<'a>(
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
        update(self.k, p, (&mut m[..], &mut s[..]), g);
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
    use candle_core::{Device, Tensor};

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
