//! The networks' fused candle ops and their vectorised kernels: tanh, affine + bias +
//! activation in one pass, the tanh backward, the bias gradient; the layers' products call
//! gemm directly.

use std::sync::{Arc, Mutex};

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Shape, Storage, Tensor};

use crate::simd::{self, Kernel};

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
        let out = simd::dispatch(KTanh, &data[start..end]);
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

/// `x ↦ tanh x` ([`fast_tanh`]) per element.
struct KTanh;

impl<'a> Kernel<&'a [f32]> for KTanh {
    type Output = Vec<f32>;

    #[inline(always)]
    fn run(x: &'a [f32]) -> Vec<f32> {
        x.iter().map(|&x| fast_tanh(x)).collect()
    }
}

/// `z ↦ z + b`, then tanh when asked, row by row, in place.
struct KBiasAct;

impl<'a> Kernel<(&'a mut [f32], &'a [f32], bool)> for KBiasAct {
    type Output = ();

    #[inline(always)]
    fn run((z, bias, tanh): (&'a mut [f32], &'a [f32], bool)) {
        for row in z.chunks_exact_mut(bias.len()) {
            for (v, &c) in row.iter_mut().zip(bias) {
                let a = *v + c;
                *v = if tanh { fast_tanh(a) } else { a };
            }
        }
    }
}

/// `(g, y) ↦ g·(1 − y²)` per element.
struct KTanhGrad;

impl<'a> Kernel<(&'a [f32], &'a [f32])> for KTanhGrad {
    type Output = Vec<f32>;

    #[inline(always)]
    fn run((g, y): (&'a [f32], &'a [f32])) -> Vec<f32> {
        g.iter()
            .zip(y)
            .map(|(&g, &y)| g * (-(y * y) + 1.0))
            .collect()
    }
}

/// The sum over rows of an `[m, n]` slice, row by row.
struct KColumnSum;

impl<'a> Kernel<(&'a [f32], usize)> for KColumnSum {
    type Output = Vec<f32>;

    #[inline(always)]
    fn run((d, n): (&'a [f32], usize)) -> Vec<f32> {
        let mut acc = vec![0f32; n];
        for row in d.chunks_exact(n) {
            for (a, &v) in acc.iter_mut().zip(row) {
                *a += v;
            }
        }
        acc
    }
}

/// The contiguous f32 slice of a CPU storage.
pub(crate) fn f32_slice<'a>(
    s: &'a CpuStorage,
    l: &Layout,
    what: &str,
) -> candle_core::Result<&'a [f32]> {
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
#[derive(Debug, Clone, Default)]
pub struct LinearOp {
    /// Apply tanh after the affine map.
    pub tanh: bool,
    /// Where the backward leaves `dW` and `db` instead of handing them to candle (`None`:
    /// candle's gradient store gets them).
    pub grads: Option<LayerGrads>,
}

/// The weight and bias gradients of layers whose [`LinearOp`]s hand them here rather than to
/// candle: candle adds every gradient it is handed into a zero tensor of its size first, two
/// extra passes over every weight of every step (a PPO update at the paper's sizes took
/// 13.6–14.8 ms on one thread that way, 12.9–13.5 without; BENCHMARKS.md, stop 42). Only for
/// a loss whose every path to a layer's parameters runs through its layers
/// ([`LayerGrads::backward`] refuses others): the discriminator's gradient penalty reaches its
/// weights through plain tensor ops as well.
#[derive(Debug, Clone, Default)]
pub struct LayerGrads(Arc<Mutex<Vec<(Tensor, Tensor)>>>);

impl LayerGrads {
    /// `loss.backward()`, with the collected gradients put into its store: a parameter's
    /// several uses summed in the order the backward reached them, the order in which candle
    /// sums them (a sum of one is the gradient itself, where candle's is `0 + g`: the same
    /// number but for a zero's sign, which no optimiser step sees).
    pub fn backward(&self, loss: &Tensor) -> candle_core::Result<GradStore> {
        let mut store = loss.backward()?;
        let collected = std::mem::take(&mut *self.0.lock().expect("layer gradients"));
        let mut ours = std::collections::HashSet::new();
        for (param, g) in collected {
            let sum = match store.remove(&param) {
                Some(before) if ours.contains(&param.id()) => (before + g)?,
                Some(_) => candle_core::bail!(
                    "layer gradients: a parameter also reached by plain tensor ops"
                ),
                None => g,
            };
            ours.insert(param.id());
            store.insert(&param, sum);
        }
        Ok(store)
    }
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
        let (x, w) = (View::of(x, xl)?, View::of(w, wl)?);
        let mut z = product(x, w)?;
        simd::dispatch(KBiasAct, (&mut z[..], bias, self.tanh));
        Ok((CpuStorage::F32(z), Shape::from((m, n))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let dz = if self.tanh {
            grad.contiguous()?
                .apply_op2_no_bwd(&res.contiguous()?, &TanhGrad)?
        } else {
            grad.contiguous()?
        };
        // dW = xᵀ·dz, dx = dz·Wᵀ: the products candle's `x.t()?.matmul(&dz)` and
        // `dz.matmul(&w.t()?)` take, on the same strides.
        let dw = Tensor::from_vec(
            tensor_product((x, true), (&dz, false))?,
            w.shape(),
            w.device(),
        )?;
        let db = dz.apply_op1_no_bwd(&ColumnSum)?;
        let (dw, db) = match &self.grads {
            Some(to) => {
                let mut to = to.0.lock().expect("layer gradients");
                to.push((w.clone(), dw));
                to.push((b.clone(), db));
                (None, None)
            }
            None => (Some(dw), Some(db)),
        };
        let dx = if x.track_op() {
            let dx = tensor_product((&dz, false), (w, true))?;
            Some(Tensor::from_vec(dx, x.shape(), x.device())?)
        } else {
            None
        };
        Ok((dx, dw, db))
    }
}

/// A matrix in a CPU storage: its elements from the first, and the strides of its rows and
/// columns (a transposed tensor's are swapped).
#[derive(Debug, Clone, Copy)]
struct View<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
    row_stride: usize,
    col_stride: usize,
}

impl<'a> View<'a> {
    /// The rank-2 f32 matrix of `s` under `l`.
    fn of(s: &'a CpuStorage, l: &Layout) -> candle_core::Result<Self> {
        let CpuStorage::F32(d) = s else {
            candle_core::bail!("matmul: f32 only");
        };
        let (rows, cols) = l.shape().dims2()?;
        let &[row_stride, col_stride] = l.stride() else {
            candle_core::bail!("matmul: a rank-2 layout");
        };
        Ok(Self {
            data: &d[l.start_offset()..],
            rows,
            cols,
            row_stride,
            col_stride,
        })
    }

    fn t(self) -> Self {
        Self {
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
            ..self
        }
    }

    /// Whether every element lies inside `data`.
    fn in_bounds(&self) -> bool {
        self.rows == 0
            || self.cols == 0
            || (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride
                < self.data.len()
    }
}

/// `a · b` of two CPU tensors, each transposed first where its flag says so.
fn tensor_product(
    (a, ta): (&Tensor, bool),
    (b, tb): (&Tensor, bool),
) -> candle_core::Result<Vec<f32>> {
    let ((sa, la), (sb, lb)) = (a.storage_and_layout(), b.storage_and_layout());
    let (a, b) = (View::of(cpu(&sa)?, la)?, View::of(cpu(&sb)?, lb)?);
    product(if ta { a.t() } else { a }, if tb { b.t() } else { b })
}

fn cpu(s: &Storage) -> candle_core::Result<&CpuStorage> {
    match s {
        Storage::Cpu(c) => Ok(c),
        _ => candle_core::bail!("matmul: CPU tensors only"),
    }
}

/// `lhs · rhs`, row-major: gemm called as candle's CPU matmul calls it (the same kernel, so
/// the same bits) but on one thread without asking candle for a thread count. Candle asks on
/// every matmul, reading `RAYON_NUM_THREADS` and, where it is unset, the CPU topology from
/// sysfs: a warm-start step took 550 µs instead of 212 in a process without the variable
/// (the Python package's, say).
#[allow(unsafe_code)]
fn product(lhs: View<'_>, rhs: View<'_>) -> candle_core::Result<Vec<f32>> {
    let (m, k, n) = (lhs.rows, lhs.cols, rhs.cols);
    if rhs.rows != k || !lhs.in_bounds() || !rhs.in_bounds() {
        candle_core::bail!("matmul: [{m}, {k}] · [{}, {n}] out of shape", rhs.rows);
    }
    let mut dst = vec![0f32; m * n];
    if m == 0 || n == 0 || k == 0 {
        return Ok(dst);
    }
    // SAFETY: `dst` holds m × n elements at row stride n; every element of `lhs` (m × k) and
    // `rhs` (k × n) at its strides lies inside its slice (`in_bounds`), and gemm reads only
    // those and writes only `dst`'s.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            lhs.data.as_ptr(),
            lhs.col_stride as isize,
            lhs.row_stride as isize,
            rhs.data.as_ptr(),
            rhs.col_stride as isize,
            rhs.row_stride as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
    Ok(dst)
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
        let out = simd::dispatch(KTanhGrad, (g, y));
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
        let acc = simd::dispatch(KColumnSum, (d, n));
        Ok((CpuStorage::F32(acc), Shape::from(n)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::rng::Rng;
    use candle_core::{Device, Var};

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
            let fused = x.as_tensor().apply_op3(
                w.as_tensor(),
                b.as_tensor(),
                LinearOp { tanh, grads: None },
            )?;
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
}
