//! Minibatch steps of small networks on all threads as a team, each thread with a replica of
//! its own: the BC warm start's policy, the discriminator, and PPO's policy and critic below
//! [`MAX_PARAMS`].
//!
//! A step's minibatch is cut into gradient pieces run side by side ([`Threads::team_steps`]);
//! then every thread sums all pieces' gradients in piece order and takes the same AdamW step
//! on its own copy of the networks (the caller's on the first thread), so the copies stay
//! equal bit for bit and only the gradients cross between cores. When one thread stepped the
//! one shared copy while the others waited, the step took twice one thread's (at
//! `specs/quick.toml`'s sizes, 38–40 µs for the policy's 18,000 weights against 17–20),
//! most likely as every weight it wrote had been read into the other threads' caches by
//! their forwards, which then read them all back (BENCHMARKS.md, stop 37).

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};

use super::nn::Mlp;
use super::optim::AdamW;
use super::policy::Policy;
use crate::threads::Threads;

/// The most parameters for which every thread taking the whole step on a replica of its own
/// beats one copy whose step the threads split (the PPO networks at the paper's sizes have
/// 1.3 million): a replica's step repeats the loops over all parameters on every thread, so
/// past this it costs more than the cache traffic it saves.
pub(crate) const MAX_PARAMS: usize = 1 << 17;

/// Networks a team can replicate.
pub(crate) trait Nets: Send + Sync + Sized {
    /// The same networks, their parameters shared (the caller's, for the first thread).
    fn sharing(&self) -> Self;
    /// Networks whose parameters are variables of their own, holding the same values.
    fn copied(&self) -> candle_core::Result<Self>;
    /// The parameters, in the order the optimiser's moments follow.
    fn vars(&self) -> Vec<&Var>;
}

impl Nets for Mlp {
    fn sharing(&self) -> Self {
        Mlp::sharing(self)
    }

    fn copied(&self) -> candle_core::Result<Self> {
        self.replica()
    }

    fn vars(&self) -> Vec<&Var> {
        Mlp::vars(self)
    }
}

/// PPO's networks: the policy, then the critic.
pub(crate) struct ActorCritic {
    pub policy: Policy,
    pub critic: Mlp,
}

impl ActorCritic {
    /// `policy` and `critic` themselves (their parameters shared).
    pub fn of(policy: &Policy, critic: &Mlp) -> Self {
        Self {
            policy: Policy {
                net: policy.net.sharing(),
                log_std: policy.log_std.clone(),
            },
            critic: critic.sharing(),
        }
    }
}

impl Nets for ActorCritic {
    fn sharing(&self) -> Self {
        Self::of(&self.policy, &self.critic)
    }

    fn copied(&self) -> candle_core::Result<Self> {
        let log_std = self.policy.log_std.as_tensor().detach();
        Ok(Self {
            policy: Policy {
                net: self.policy.net.replica()?,
                log_std: Var::from_tensor(&log_std)?,
            },
            critic: self.critic.replica()?,
        })
    }

    fn vars(&self) -> Vec<&Var> {
        let mut v = self.policy.vars();
        v.extend(self.critic.vars());
        v
    }
}

/// One thread's networks and optimiser.
pub(crate) struct Replica<N> {
    nets: N,
    /// The first thread's: its networks share the caller's parameters.
    first: bool,
    vars: Vec<Var>,
    /// This replica's AdamW (the first replica's is the one to keep).
    pub opt: AdamW,
}

impl<N: Nets> Replica<N> {
    /// One replica per thread of `threads`: the first on `nets`' own parameters, the others
    /// on copies; every one starts from a copy of `opt`.
    pub fn team(nets: &N, opt: &AdamW, threads: &Threads) -> candle_core::Result<Vec<Self>> {
        (0..threads.count())
            .map(|i| {
                let nets = if i == 0 {
                    nets.sharing()
                } else {
                    nets.copied()?
                };
                Ok(Self {
                    vars: nets.vars().into_iter().cloned().collect(),
                    nets,
                    first: i == 0,
                    opt: opt.clone(),
                })
            })
            .collect()
    }

    /// The gradients of this replica's parameters in `grads`, in [`Nets::vars`] order.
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
pub(crate) fn steps<N, P, F, E>(
    threads: &Threads,
    (steps, pieces): (usize, usize),
    team: Vec<Replica<N>>,
    max_grad_norm: Option<f64>,
    prepare: impl FnMut(usize) -> Result<P, E> + Send,
    piece: impl Fn(&N, &P, usize) -> candle_core::Result<Option<(GradStore, F)>> + Sync,
    on_step: impl FnMut(usize, Vec<&F>, f64) -> Result<(), E> + Send,
) -> Result<Vec<Replica<N>>, E>
where
    N: Nets,
    P: Send + Sync,
    F: Send + Sync,
    E: Send + From<candle_core::Error>,
{
    let on_step = std::sync::Mutex::new(on_step);
    threads.team_steps(
        (steps, pieces),
        team,
        prepare,
        |r: &Replica<N>, p: &P, s| -> PieceResult<F> {
            Ok(piece(&r.nets, p, s)?.map(|(g, f)| (r.grads_of(&g), f)))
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
            if r.first {
                (on_step.lock().expect("the first replica's"))(k, figures, norm)?;
            }
            Ok(())
        },
    )
}
