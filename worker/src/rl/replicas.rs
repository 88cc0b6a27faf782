//! Minibatch steps of one small network on all threads as a team, each thread with a replica
//! of its own: the BC warm start's policy and the discriminator.
//!
//! A step's minibatch is cut into gradient pieces run side by side ([`Threads::team_steps`]);
//! then every thread sums all pieces' gradients in piece order and takes the same AdamW step
//! on its own copy of the network (the caller's on the first thread), so the copies stay
//! equal bit for bit and only the gradients cross between cores. When one thread stepped the
//! one shared network while the others waited, the step took twice one thread's (at
//! `specs/quick.toml`'s sizes, 38–40 µs for the policy's 18,000 weights against 17–20),
//! most likely as every weight it wrote had been read into the other threads' caches by
//! their forwards, which then read them all back (BENCHMARKS.md, stop 37). Every thread doing
//! the whole step is cheap only while the network is small: the PPO networks, 1.3 million
//! parameters at the paper's sizes, share one copy and split the step instead.

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};

use super::nn::Mlp;
use super::optim::AdamW;
use crate::threads::Threads;

/// One thread's network and optimiser.
pub(crate) struct Replica<'a> {
    own: Option<Mlp>,
    shared: &'a Mlp,
    vars: Vec<Var>,
    /// This replica's AdamW (the first replica's is the one to keep).
    pub opt: AdamW,
}

impl<'a> Replica<'a> {
    /// One replica per thread of `threads`: the first runs `net` itself, the others copies
    /// of it; every one starts from a copy of `opt`.
    pub fn team(net: &'a Mlp, opt: &AdamW, threads: &Threads) -> candle_core::Result<Vec<Self>> {
        (0..threads.count())
            .map(|i| {
                let own = if i == 0 { None } else { Some(net.replica()?) };
                let vars = own.as_ref().unwrap_or(net).vars().into_iter().cloned();
                Ok(Self {
                    vars: vars.collect(),
                    own,
                    shared: net,
                    opt: opt.clone(),
                })
            })
            .collect()
    }

    /// The network this replica runs.
    pub fn net(&self) -> &Mlp {
        self.own.as_ref().unwrap_or(self.shared)
    }

    /// The gradients of this replica's parameters in `grads`, in [`Mlp::vars`] order.
    fn grads_of(&self, grads: &GradStore) -> Vec<Option<Tensor>> {
        self.vars
            .iter()
            .map(|v| grads.get(v.as_tensor()).cloned())
            .collect()
    }

    /// The AdamW step on `pieces`' gradients summed in order, on this thread; returns the
    /// gradient norm before clipping to `max_grad_norm`.
    fn step(
        &mut self,
        pieces: &[&Vec<Option<Tensor>>],
        max_grad_norm: Option<f64>,
    ) -> candle_core::Result<f64> {
        let mut sums: Vec<Option<Tensor>> = vec![None; self.vars.len()];
        for piece in pieces {
            for (sum, g) in sums.iter_mut().zip(piece.iter()) {
                if let Some(g) = g {
                    *sum = Some(match sum.take() {
                        Some(s) => (s + g)?,
                        None => g.clone(),
                    });
                }
            }
        }
        let mut grads = GradStore::default();
        for (v, sum) in self.vars.iter().zip(sums) {
            if let Some(sum) = sum {
                grads.insert(v.as_tensor(), sum);
            }
        }
        let vars: Vec<&Var> = self.vars.iter().collect();
        self.opt
            .step_on(&vars, &grads, max_grad_norm, &Threads::single())
    }
}

/// What a piece gives back: its gradients (in the replica's parameter order) and figures.
type PieceResult<F> = candle_core::Result<Option<(Vec<Option<Tensor>>, F)>>;

/// `steps` minibatch steps of up to `pieces` pieces each on `team` (one replica per thread of
/// `threads`, from [`Replica::team`]), handed back at the end. Before step `k` the first
/// thread runs `prepare(k)`; piece `s` runs `piece(net, &prepared, s)` on the replica of
/// thread `s % count` and gives its loss's gradients and its figures, or `None` when the step
/// has fewer pieces; then every replica takes the step, and the first thread hands
/// `on_step(k, figures, gradient norm)` the pieces' figures in piece order.
#[allow(clippy::too_many_arguments)]
pub(crate) fn steps<'a, P, F, E>(
    threads: &Threads,
    (steps, pieces): (usize, usize),
    team: Vec<Replica<'a>>,
    max_grad_norm: Option<f64>,
    prepare: impl FnMut(usize) -> Result<P, E> + Send,
    piece: impl Fn(&Mlp, &P, usize) -> candle_core::Result<Option<(GradStore, F)>> + Sync,
    on_step: impl FnMut(usize, Vec<&F>, f64) -> Result<(), E> + Send,
) -> Result<Vec<Replica<'a>>, E>
where
    P: Send + Sync,
    F: Send + Sync,
    E: Send + From<candle_core::Error>,
{
    let on_step = std::sync::Mutex::new(on_step);
    threads.team_steps(
        (steps, pieces),
        team,
        prepare,
        |r: &Replica<'a>, p: &P, s| -> PieceResult<F> {
            Ok(piece(r.net(), p, s)?.map(|(g, f)| (r.grads_of(&g), f)))
        },
        |r, k, done| {
            let mut grads = Vec::with_capacity(done.len());
            let mut figures = Vec::with_capacity(done.len());
            for d in done {
                match d {
                    Ok(Some((g, f))) => {
                        grads.push(g);
                        figures.push(f);
                    }
                    Ok(None) => {}
                    // Every replica sees the same error; each reports it in its own words.
                    Err(e) => return Err(candle_core::Error::msg(format!("a piece: {e}")).into()),
                }
            }
            let norm = r.step(&grads, max_grad_norm)?;
            if r.own.is_none() {
                (on_step.lock().expect("the first replica's"))(k, figures, norm)?;
            }
            Ok(())
        },
    )
}
