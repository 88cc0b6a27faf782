//! Minibatch steps of small networks on all threads as a team, each thread with a replica of
//! its own: the BC warm start's policy, the discriminator, and PPO's policy and critic below
//! [`MAX_PARAMS`].
//!
//! A step's minibatch is cut into gradient pieces run side by side ([`Threads::team_steps`]);
//! then the threads share the optimiser step: each sums the pieces' gradients of its own
//! elements (in piece order), the gradient norm is added up from every thread's partial sums
//! in a fixed order, and each thread takes the AdamW step of its elements and writes their
//! new values into the other replicas — so the copies (the caller's on the first thread) stay
//! equal bit for bit, and a step's result does not depend on the thread count. When one
//! thread stepped the one shared copy while the others waited, the step took twice one
//! thread's (at `specs/quick.toml`'s sizes, 38–40 µs for the policy's 18,000 weights against
//! 17–20), most likely as every weight it wrote had been read into the other threads' caches
//! by their forwards; when every thread stepped all of its own copy, the step was repeated on
//! every thread (24 µs on two threads against one thread's 17; BENCHMARKS.md, stops 37–38).

use std::cell::RefCell;
use std::ops::Range;
use std::sync::atomic::{AtomicU64, Ordering};

use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, InplaceOp1, Layout, Storage, Tensor, Var};

use super::nn::{Mlp, f32_slice};
use super::optim::{self, AdamConsts, AdamW, NORM_BLOCK, block_sum_squares, f32_slice_mut};
use super::policy::Policy;
use crate::simd::{self, Kernel};
use crate::threads::Threads;

/// The most parameters for which replicas beat one copy whose step the threads split (the
/// PPO networks at the paper's sizes have 1.3 million). Set when every replica took the whole
/// step, repeating its loops over all parameters on every thread; with the step shared what
/// remains per thread is a copy of the networks per update and every step's new values
/// written into the other replicas (not measured past this size).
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

/// Which parameter elements each thread steps: every parameter cut into blocks of
/// [`NORM_BLOCK`] (the blocks of the gradient norm's partial sums), in parameter order, and a
/// run of consecutive blocks for each thread, about equal in elements.
struct Blocks {
    /// (parameter, its elements) of every block, in order.
    all: Vec<(usize, Range<usize>)>,
    /// Each thread's run of `all`.
    runs: Vec<Range<usize>>,
}

impl Blocks {
    fn new(sizes: &[usize], threads: usize) -> Self {
        let mut all = Vec::new();
        for (i, &n) in sizes.iter().enumerate() {
            all.extend(
                (0..n)
                    .step_by(NORM_BLOCK)
                    .map(|a| (i, a..(a + NORM_BLOCK).min(n))),
            );
        }
        let total: usize = sizes.iter().sum();
        let (mut next, mut done) = (0, 0);
        let runs = (0..threads)
            .map(|t| {
                let (start, goal) = (next, (t + 1) * total / threads);
                // A block goes to the thread whose share holds most of it; the last takes the rest.
                while next < all.len() && (t + 1 == threads || done + all[next].1.len() / 2 < goal)
                {
                    done += all[next].1.len();
                    next += 1;
                }
                start..next
            })
            .collect();
        Self { all, runs }
    }

    /// Thread `t`'s elements, one (parameter, elements, offset in the thread's own buffers)
    /// per parameter it has blocks of.
    fn spans(&self, t: usize) -> Vec<(usize, Range<usize>, usize)> {
        let mut spans: Vec<(usize, Range<usize>, usize)> = Vec::new();
        let mut at = 0;
        for (i, r) in &self.all[self.runs[t].clone()] {
            match spans.last_mut() {
                Some((j, span, _)) if j == i => span.end = r.end,
                _ => spans.push((*i, r.clone(), at)),
            }
            at += r.len();
        }
        spans
    }
}

/// One thread's networks and optimiser.
pub(crate) struct Replica<N> {
    nets: N,
    /// The thread's place in the team; the first replica's networks share the caller's
    /// parameters.
    index: usize,
    vars: Vec<Var>,
    /// This replica's AdamW (the first replica's is the one to keep). Its moments are kept up
    /// to date for this replica's own elements only, until [`steps`] gathers them.
    pub opt: AdamW,
    /// The elements this replica steps ([`Blocks::spans`]), where each span's summed gradient
    /// is, the sums of the spans several pieces have gradients of, and the spans' new values
    /// for the other replicas.
    spans: Vec<(usize, Range<usize>, usize)>,
    sums: Vec<f32>,
    sources: Vec<Source>,
    fresh: Vec<f32>,
}

impl<N: Nets> Replica<N> {
    /// One replica per thread of `threads`: the first on `nets`' own parameters, the others
    /// on copies; every one starts from a copy of `opt`.
    pub fn team(nets: &N, opt: &AdamW, threads: &Threads) -> candle_core::Result<Vec<Self>> {
        (0..threads.count())
            .map(|index| {
                let nets = if index == 0 {
                    nets.sharing()
                } else {
                    nets.copied()?
                };
                Ok(Self {
                    vars: nets.vars().into_iter().cloned().collect(),
                    nets,
                    index,
                    opt: opt.clone(),
                    spans: Vec::new(),
                    sums: Vec::new(),
                    sources: Vec::new(),
                    fresh: Vec::new(),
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

    /// Sums the pieces' gradients of this replica's elements in piece order (where more than
    /// one piece has them), and stores each of its blocks' `Σ g²` in `partials`.
    fn sum_own(
        &mut self,
        pieces: &[&Vec<Option<Tensor>>],
        blocks: &Blocks,
        partials: &[AtomicU64],
    ) -> candle_core::Result<()> {
        // A span starts at a block's start, so its chunks of `NORM_BLOCK` are its blocks: the
        // partials of this replica's run, in order.
        let mut block = blocks.runs[self.index].start;
        let mut store = |sq: f64| {
            partials[block].store(sq.to_bits(), Ordering::Relaxed);
            block += 1;
        };
        for (k, (i, span, at)) in self.spans.iter().enumerate() {
            let mut with = (0..pieces.len()).filter(|&p| pieces[p][*i].is_some());
            self.sources[k] = match (with.next(), with.next()) {
                (None, _) => {
                    span.clone().step_by(NORM_BLOCK).for_each(|_| store(0.0));
                    Source::None
                }
                (Some(p), None) => {
                    let g = pieces[p][*i].as_ref().expect("a gradient");
                    with_f32(g, |g| block_sum_squares(&g[span.clone()], &mut store))?;
                    Source::Piece(p)
                }
                (Some(_), Some(_)) => {
                    let out = &mut self.sums[*at..*at + span.len()];
                    for (n, g) in pieces.iter().filter_map(|p| p[*i].as_ref()).enumerate() {
                        with_f32(g, |g| match n {
                            0 => out.copy_from_slice(&g[span.clone()]),
                            _ => simd::dispatch(KAdd, (&mut *out, &g[span.clone()])),
                        })?;
                    }
                    block_sum_squares(out, &mut store);
                    Source::Own
                }
            };
        }
        debug_assert_eq!(block, blocks.runs[self.index].end, "a partial per block");
        Ok(())
    }

    /// The AdamW step of this replica's elements, then their new values written into the
    /// other replicas (`team`: every replica's parameters, in team order).
    fn step_own(
        &mut self,
        k: AdamConsts,
        pieces: &[&Vec<Option<Tensor>>],
        team: &[Vec<Var>],
    ) -> candle_core::Result<()> {
        let others = team.len() > 1;
        for (n, (i, span, at)) in self.spans.iter().enumerate() {
            let len = span.len();
            let step = |grad: Option<&[f32]>, fresh: Option<&mut [f32]>, opt: &mut AdamW| {
                let op = StepSpan {
                    k,
                    span: span.clone(),
                    moments: RefCell::new(opt.moments(*i, span.clone())),
                    grad,
                    fresh: RefCell::new(fresh),
                };
                self.vars[*i].as_tensor().inplace_op1(&op)
            };
            let fresh = others.then(|| &mut self.fresh[*at..at + len]);
            match self.sources[n] {
                Source::None => step(None, fresh, &mut self.opt)?,
                Source::Piece(p) => {
                    let g = pieces[p][*i].as_ref().expect("a gradient");
                    with_f32(g, |g| step(Some(&g[span.clone()]), fresh, &mut self.opt))??
                }
                Source::Own => step(Some(&self.sums[*at..at + len]), fresh, &mut self.opt)?,
            }
        }
        for vars in team.iter().enumerate().filter(|(j, _)| *j != self.index) {
            for (i, span, at) in &self.spans {
                let write = WriteSpan(span.clone(), &self.fresh[*at..at + span.len()]);
                vars.1[*i].as_tensor().inplace_op1(&write)?;
            }
        }
        Ok(())
    }
}

/// Where the summed gradient of one of a replica's spans is.
#[derive(Debug, Clone, Copy)]
enum Source {
    /// No piece has a gradient of the parameter: AdamW's zero-gradient step.
    None,
    /// One piece's alone (no copy).
    Piece(usize),
    /// The replica's own sum of several pieces'.
    Own,
}

/// `f` of a CPU tensor's elements (a read lock on its storage while `f` runs).
fn with_f32<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> candle_core::Result<R> {
    let (storage, layout) = t.storage_and_layout();
    let Storage::Cpu(cpu) = &*storage else {
        candle_core::bail!("replicas: gradients on the CPU only");
    };
    Ok(f(f32_slice(cpu, layout, "replicas")?))
}

/// `out += g` per element.
struct KAdd;

impl<'a> Kernel<(&'a mut [f32], &'a [f32])> for KAdd {
    type Output = ();

    #[inline(always)]
    fn run((out, g): (&'a mut [f32], &'a [f32])) {
        for (o, &x) in out.iter_mut().zip(g) {
            *o += x;
        }
    }
}

/// AdamW on a span of a parameter, in place, its new values copied out.
struct StepSpan<'a> {
    k: AdamConsts,
    span: Range<usize>,
    moments: RefCell<(&'a mut [f32], &'a mut [f32])>,
    grad: Option<&'a [f32]>,
    /// Where the new values go (`None`: no other replica to write them into).
    fresh: RefCell<Option<&'a mut [f32]>>,
}

impl InplaceOp1 for StepSpan<'_> {
    fn name(&self) -> &'static str {
        "adamw-span"
    }

    fn cpu_fwd(&self, s: &mut CpuStorage, l: &Layout) -> candle_core::Result<()> {
        let p = &mut f32_slice_mut(s, l, "adamw-span")?[self.span.clone()];
        let mut moments = self.moments.borrow_mut();
        let (m, v) = &mut *moments;
        optim::update(self.k, p, (m, v), self.grad);
        if let Some(fresh) = self.fresh.borrow_mut().as_mut() {
            fresh.copy_from_slice(p);
        }
        Ok(())
    }
}

/// Writes values into a span of a parameter.
struct WriteSpan<'a>(Range<usize>, &'a [f32]);

impl InplaceOp1 for WriteSpan<'_> {
    fn name(&self) -> &'static str {
        "write-span"
    }

    fn cpu_fwd(&self, s: &mut CpuStorage, l: &Layout) -> candle_core::Result<()> {
        f32_slice_mut(s, l, "write-span")?[self.0.clone()].copy_from_slice(self.1);
        Ok(())
    }
}

/// What a piece gives back: its gradients (in the replica's parameter order) and figures.
type PieceResult<F> = candle_core::Result<Option<(Vec<Option<Tensor>>, F)>>;

/// `steps` minibatch steps of up to `pieces` pieces each on `team` (one replica per thread of
/// `threads`, from [`Replica::team`]), handed back at the end. Before step `k` the first
/// thread runs `prepare(k)`; piece `s` runs `piece(net, &prepared, s)` on the replica of
/// thread `s % count` and gives its loss's gradients and its figures, or `None` when the step
/// has fewer pieces; then the replicas take the step together, and the first thread hands
/// `on_step(k, figures, gradient norm)` the pieces' figures in piece order.
///
/// The step is split: each replica sums the pieces' gradients of its own run of [`Blocks`]
/// and their blocks' `Σ g²`; after one more crossing every replica adds all the blocks'
/// partials in block order (so the norm, and the clipping, have the same bits on any number
/// of threads), steps its own elements and writes their new values into the others.
pub(crate) fn steps<N, P, F, E>(
    threads: &Threads,
    (steps, pieces): (usize, usize),
    mut team: Vec<Replica<N>>,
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
    let sizes: Vec<usize> = team[0].vars.iter().map(|v| v.elem_count()).collect();
    let team_size = team.len();
    let blocks = Blocks::new(&sizes, team_size);
    for r in &mut team {
        r.spans = blocks.spans(r.index);
        let own: usize = r.spans.iter().map(|(_, span, _)| span.len()).sum();
        r.sources = vec![Source::None; r.spans.len()];
        r.sums = vec![0.0; own];
        r.fresh = if team_size > 1 {
            vec![0.0; own]
        } else {
            Vec::new()
        };
    }
    let params: Vec<Vec<Var>> = team.iter().map(|r| r.vars.clone()).collect();
    let partials: Vec<AtomicU64> = blocks.all.iter().map(|_| AtomicU64::new(0)).collect();
    let on_step = std::sync::Mutex::new(on_step);
    let mut team = threads.team_steps(
        (steps, pieces),
        team,
        prepare,
        |r: &Replica<N>, p: &P, s| -> PieceResult<F> {
            Ok(piece(&r.nets, p, s)?.map(|(g, f)| (r.grads_of(&g), f)))
        },
        |r, k, done, cross| {
            let mut grads = Vec::with_capacity(done.len());
            let mut figures = Vec::with_capacity(done.len());
            let mut failed = None;
            for d in done {
                match d {
                    Ok(Some((g, f))) => {
                        grads.push(g);
                        figures.push(f);
                    }
                    Ok(None) => {}
                    // Every replica sees the same error; each reports it in its own words.
                    Err(e) => failed = Some(candle_core::Error::msg(format!("a piece: {e}"))),
                }
            }
            let summed = match failed {
                None => r.sum_own(&grads, &blocks, &partials),
                Some(e) => Err(e),
            };
            // Every replica crosses here, whatever its sums gave, or the others would wait.
            cross();
            summed?;
            let sq =
                (partials.iter()).fold(0.0, |sq, p| sq + f64::from_bits(p.load(Ordering::Relaxed)));
            let norm = sq.sqrt();
            let consts = r.opt.begin_step(norm, max_grad_norm);
            r.step_own(consts, &grads, &params)?;
            if r.index == 0 {
                (on_step.lock().expect("the first replica's"))(k, figures, norm)?;
            }
            Ok(())
        },
    )?;
    // The first replica's moments of the others' elements are where their steps left them.
    let (first, others) = team.split_first_mut().expect("a team has a first");
    for r in others {
        for (i, span, _) in &r.spans {
            let (m, v) = r.opt.moments(*i, span.clone());
            let (fm, fv) = first.opt.moments(*i, span.clone());
            fm.copy_from_slice(m);
            fv.copy_from_slice(v);
        }
    }
    Ok(team)
}
