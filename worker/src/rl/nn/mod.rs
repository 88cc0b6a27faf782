//! Networks: a tanh MLP on candle `Var`s with orthogonal init (`init.rs`) and fused custom ops
//! (`ops.rs`), and its input gradient (for the discriminator's gradient penalty). The
//! optimiser is `rl/optim.rs`.
//!
//! Weights are stored `[in, out]` so that a layer is `x · W + b` with no transpose; the policy
//! export transposes them to PyTorch's `[out, in]`.

use candle_core::{DType, Device, Tensor, Var};

use super::rng::Rng;

mod init;
mod ops;
pub use init::orthogonal;
pub(crate) use ops::f32_slice;
pub use ops::{FastTanh, LayerGrads, LinearOp, fast_tanh};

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
            let w = orthogonal(prev, n, gain, rng)?;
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

    /// [`forward`](Self::forward) whose backward leaves the layers' parameter gradients in
    /// `grads` (take the loss's gradients with [`LayerGrads::backward`]).
    pub fn forward_into(&self, x: &Tensor, grads: &LayerGrads) -> candle_core::Result<Tensor> {
        Ok(self.layers_forward(x, Some(grads))?.0)
    }

    /// Forward pass that also returns each hidden activation (for [`Mlp::input_grad`]).
    pub fn forward_with_hidden(&self, x: &Tensor) -> candle_core::Result<(Tensor, Vec<Tensor>)> {
        self.layers_forward(x, None)
    }

    fn layers_forward(
        &self,
        x: &Tensor,
        grads: Option<&LayerGrads>,
    ) -> candle_core::Result<(Tensor, Vec<Tensor>)> {
        let mut h = x.clone();
        let mut hs = Vec::with_capacity(self.hidden.len());
        let last = self.layers.len() - 1;
        for (i, l) in self.layers.iter().enumerate() {
            let op = LinearOp {
                tanh: i != last,
                grads: grads.cloned(),
            };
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

    /// The same network: its parameters are this one's (a step on either moves both).
    pub(crate) fn sharing(&self) -> Self {
        Self {
            layers: self
                .layers
                .iter()
                .map(|l| Linear {
                    w: l.w.clone(),
                    b: l.b.clone(),
                })
                .collect(),
            in_dim: self.in_dim,
            out_dim: self.out_dim,
            hidden: self.hidden.clone(),
        }
    }

    /// A copy whose parameters are variables of its own, holding the same values.
    pub fn replica(&self) -> candle_core::Result<Self> {
        let own = |v: &Var| Var::from_tensor(&v.as_tensor().detach());
        Ok(Self {
            layers: self
                .layers
                .iter()
                .map(|l| {
                    Ok(Linear {
                        w: own(&l.w)?,
                        b: own(&l.b)?,
                    })
                })
                .collect::<candle_core::Result<_>>()?,
            in_dim: self.in_dim,
            out_dim: self.out_dim,
            hidden: self.hidden.clone(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A network forwarded twice into one loss: the gradients collected by its layers are
    /// candle's own (summed over both uses in the same order), and a loss that reaches a
    /// weight through plain tensor ops as well is refused.
    #[test]
    fn layer_gradients_are_candles_and_refuse_other_paths() -> candle_core::Result<()> {
        let mut rng = Rng::new(4);
        let net = Mlp::new(6, &[5, 4], 3, 1.0, &mut rng)?;
        let dev = &Device::Cpu;
        let mut r = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.normal()).collect() };
        let (x1, x2) = (r(7 * 6), r(9 * 6));
        let (x1, x2) = (
            Tensor::from_vec(x1, (7, 6), dev)?,
            Tensor::from_vec(x2, (9, 6), dev)?,
        );
        let (u1, u2) = (
            Tensor::from_vec(r(21), (7, 3), dev)?,
            Tensor::from_vec(r(27), (9, 3), dev)?,
        );
        let loss = |f1: &Tensor, f2: &Tensor| -> candle_core::Result<Tensor> {
            (f1 * &u1)?.sum_all()? + (f2.sqr()? * &u2)?.sum_all()?
        };
        let plain = loss(&net.forward(&x1)?, &net.forward(&x2)?)?.backward()?;
        let layer_grads = LayerGrads::default();
        let collected = loss(
            &net.forward_into(&x1, &layer_grads)?,
            &net.forward_into(&x2, &layer_grads)?,
        )?;
        let collected = layer_grads.backward(&collected)?;
        let v = |t: Option<&Tensor>| t.expect("a gradient").flatten_all()?.to_vec1::<f32>();
        for var in net.vars() {
            assert_eq!(
                v(collected.get(var.as_tensor()))?,
                v(plain.get(var.as_tensor()))?
            );
        }
        let w = net.layers()[0].w.as_tensor();
        let both = (net.forward_into(&x1, &layer_grads)?.sum_all()? + w.sum_all()?)?;
        assert!(
            layer_grads.backward(&both).is_err(),
            "a weight reached outside its layer"
        );
        Ok(())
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
}
