//! The compute threads of one training process (`--threads`): a rayon pool for data-parallel
//! work — groups of worlds through whole rollouts, worlds stepped side by side in evaluation,
//! gradient shards of a minibatch, a team of all threads for the BC warm start's steps, two
//! independent serial loops side by side — while every matmul runs on the thread that calls
//! it.
//!
//! Why not rayon inside each matmul (candle's default, sized by `RAYON_NUM_THREADS`): at
//! these layer sizes splitting one matmul costs more than it gains (BENCHMARKS.md: a PPO
//! update took 22.5 ms on one thread and 27.4 ms on two). Splitting the work above the
//! matmuls keeps each thread on whole, cache-sized problems.

use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind, panic_any, resume_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, Once, RwLock};

use rayon::prelude::*;

use crate::interrupt;

/// The threads of one process. Cheap to clone (the pool is shared).
#[derive(Clone)]
pub struct Threads {
    /// `None`: one thread, everything runs on the caller.
    pool: Option<Arc<rayon::ThreadPool>>,
}

impl std::fmt::Debug for Threads {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Threads({})", self.count())
    }
}

/// The machine's logical cores (1 if unknown): `--threads`' default for local runs.
pub fn machine_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Process-wide settings for training, made once by the first [`Threads`] (every trainer has
/// one) and by the binary at start:
///
/// - candle's matmuls stay single-threaded whatever `RAYON_NUM_THREADS` says: gemm splits a
///   product across threads only above its threading threshold, and this sets it out of
///   reach. Results do not change: the split is over output blocks, never the summed dimension.
/// - glibc's malloc keeps freed memory instead of mapping every allocation over its (adaptive)
///   threshold afresh and unmapping it on free. A training step frees and reallocates
///   megabytes of tensors, so each step paid page faults and, in a process with several
///   threads, a TLB shootdown per unmap: a 2-thread PPO update at the paper's sizes took
///   16.6 ms, with the heap kept 13.6 ms (mimalloc was slower still). Test processes, which
///   run several trainers on threads, gain the most.
pub fn tune_for_training() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        gemm::set_threading_threshold(usize::MAX);
        keep_heap();
    });
}

#[allow(unsafe_code)]
fn keep_heap() {
    // SAFETY: plain libc calls with constant arguments; glibc serialises mallopt with the
    // allocator's own locks, so other threads may be allocating meanwhile.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 256 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}

impl Threads {
    /// One thread: no pool.
    pub fn single() -> Self {
        tune_for_training();
        Self { pool: None }
    }

    /// `n` threads (`n` ≥ 1; 1 is [`Threads::single`]).
    pub fn new(n: usize) -> Result<Self, String> {
        if n <= 1 {
            return Ok(Self::single());
        }
        tune_for_training();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .thread_name(|i| format!("coalition-compute-{i}"))
            .build()
            .map_err(|e| format!("cannot start {n} compute threads: {e}"))?;
        Ok(Self {
            pool: Some(Arc::new(pool)),
        })
    }

    /// How many threads.
    pub fn count(&self) -> usize {
        self.pool.as_ref().map_or(1, |p| p.current_num_threads())
    }

    /// Runs `f` on one of the pool's threads (inline without a pool). A trainer runs whole
    /// iterations this way, so that its serial parts and its [`map`](Self::map)s share the
    /// pool's threads: called from outside, the caller's thread would be one more thread
    /// competing for the cores with pool threads that spin between parallel sections (a
    /// paper-setting run on two threads was slower than on one).
    ///
    /// Work handed to the pool — here, in [`team`](Self::team) and in [`map`](Self::map) —
    /// sees the caller's interrupt probe ([`crate::interrupt::scoped`]) on whichever thread
    /// runs it, so that a long loop there gives up when the caller's job is stopped.
    pub fn install<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        match &self.pool {
            Some(pool) => {
                let probe = interrupt::current();
                pool.install(|| interrupt::scoped(probe, f))
            }
            None => f(),
        }
    }

    /// `f(i)` on every thread at once, `i` = 0..[`count`](Self::count), each on its own thread
    /// (the caller's is one of them), so that the calls may wait for each other at a
    /// [`SpinBarrier`]; returns when all have, each thread's waits added to
    /// [`barrier_wait_seconds`]. Without a pool, `f(0)` on the caller (one thread never waits).
    pub fn team<R: Send>(&self, f: impl Fn(usize) -> R + Sync) -> Vec<R> {
        match &self.pool {
            Some(pool) => {
                let probe = interrupt::current();
                pool.broadcast(|ctx| {
                    let r = interrupt::scoped(probe.clone(), || f(ctx.index()));
                    report_waits();
                    r
                })
            }
            None => vec![f(0)],
        }
    }

    /// `steps` steps, each cut into `pieces` pieces of parallel work, on all threads as one
    /// [`team`](Self::team) for the whole loop (a sequence of optimiser steps, say), each
    /// thread with a member state of its own (`members`, one per thread, handed back in order
    /// at the end): before step `k` the first thread runs `prepare(k)`, whose result every
    /// thread then reads; the pieces run side by side (piece `s` on thread `s % count` with
    /// that thread's member, all of a thread's in order); then every thread hands `finish` its
    /// member, step `k`, all the pieces' results in piece order and a crossing of the team's
    /// barrier: a `finish` may cross it (to share partial results of its own with the others'
    /// `finish`), as long as every member's does so equally often, errors or not. The threads
    /// meet at a [`SpinBarrier`] twice a step instead of a pool section's sleep and wake-up.
    /// Stops at
    /// the first error of `prepare` or of any thread's `finish` (a piece's own errors are its
    /// results, for `finish` to judge); a panic on any thread poisons the barrier, so the
    /// others stop too and the panic reaches the caller (a thread waiting for a member that
    /// will never arrive would spin for ever, holding its job's lease).
    pub fn team_steps<M: Send, P: Send + Sync, S: Send + Sync, E: Send>(
        &self,
        (steps, pieces): (usize, usize),
        members: Vec<M>,
        prepare: impl FnMut(usize) -> Result<P, E> + Send,
        piece: impl Fn(&M, &P, usize) -> S + Sync,
        finish: impl Fn(&mut M, usize, &[&S], &dyn Fn()) -> Result<(), E> + Sync,
    ) -> Result<Vec<M>, E> {
        let team = self.count();
        assert_eq!(members.len(), team, "one member state per thread");
        let barrier = SpinBarrier::new(team);
        let seats: Vec<Mutex<Option<M>>> =
            members.into_iter().map(|m| Mutex::new(Some(m))).collect();
        let lead = Mutex::new(Some(prepare));
        let current: RwLock<Option<P>> = RwLock::new(None);
        let results: Vec<RwLock<Option<S>>> = (0..pieces).map(|_| RwLock::new(None)).collect();
        let stop = AtomicBool::new(false);
        let member = |i: usize| -> Result<M, E> {
            let mut own = seats[i]
                .lock()
                .expect("team seat")
                .take()
                .expect("one seat each");
            let mut prepare = if i == 0 {
                lead.lock().expect("team lead").take()
            } else {
                None
            };
            for k in 0..steps {
                if let Some(prepare) = prepare.as_mut() {
                    match prepare(k) {
                        Ok(p) => *current.write().expect("team step") = Some(p),
                        Err(e) => {
                            stop.store(true, Ordering::Relaxed);
                            barrier.wait();
                            return Err(e);
                        }
                    }
                }
                barrier.wait();
                if stop.load(Ordering::Relaxed) {
                    return Ok(own);
                }
                {
                    let p = current.read().expect("team step");
                    let p = p.as_ref().expect("prepared before the barrier");
                    for s in (i..pieces).step_by(team) {
                        // The last step's result goes first (every member has read it by now),
                        // so that the piece's allocations can reuse its memory, still in cache.
                        drop(results[s].write().expect("team piece").take());
                        let done = piece(&own, p, s);
                        *results[s].write().expect("team piece") = Some(done);
                    }
                }
                barrier.wait();
                // Read, not taken: every member reads every piece. The next writes come after
                // the next step's first crossing, which each member reaches only when done here.
                let finished = {
                    let done: Vec<_> = results
                        .iter()
                        .map(|r| r.read().expect("team piece"))
                        .collect();
                    let done: Vec<&S> = done
                        .iter()
                        .map(|r| r.as_ref().expect("every piece ran"))
                        .collect();
                    finish(&mut own, k, &done, &|| barrier.wait())
                };
                if let Err(e) = finished {
                    stop.store(true, Ordering::Relaxed);
                    if k + 1 < steps {
                        barrier.wait();
                    }
                    return Err(e);
                }
            }
            Ok(own)
        };
        let ends = self.team(|i| {
            catch_unwind(AssertUnwindSafe(|| member(i))).inspect_err(|_| barrier.poison())
        });
        let mut kept = Vec::with_capacity(team);
        let mut outcome = Ok(());
        let mut first_panic: Option<Box<dyn Any + Send>> = None;
        for end in ends {
            match end {
                Ok(Ok(m)) => kept.push(m),
                Ok(Err(e)) if outcome.is_ok() => outcome = Err(e),
                Ok(Err(_)) => {}
                // The members that only saw the poison are not news; the first real panic is.
                Err(p) if first_panic.is_none() && !p.is::<Poisoned>() => first_panic = Some(p),
                Err(_) => {}
            }
        }
        if let Some(p) = first_panic {
            resume_unwind(p);
        }
        outcome.map(|()| kept)
    }

    /// `a` and `b` side by side (on the pool when there is one; one after the other without).
    pub fn join<A: Send, B: Send>(
        &self,
        a: impl FnOnce() -> A + Send,
        b: impl FnOnce() -> B + Send,
    ) -> (A, B) {
        match &self.pool {
            Some(pool) => {
                let pa = interrupt::current();
                let pb = pa.clone();
                pool.install(|| {
                    rayon::join(|| interrupt::scoped(pa, a), || interrupt::scoped(pb, b))
                })
            }
            None => (a(), b()),
        }
    }

    /// `f` of every item, the results in the items' order; on the pool when there is one.
    pub fn map<T: Send, R: Send>(&self, items: Vec<T>, f: impl Fn(T) -> R + Sync + Send) -> Vec<R> {
        match &self.pool {
            Some(pool) if items.len() > 1 => {
                let probe = interrupt::current();
                let f = |item| interrupt::scoped(probe.clone(), || f(item));
                pool.install(|| items.into_par_iter().map(f).collect())
            }
            _ => items.into_iter().map(f).collect(),
        }
    }
}

/// A barrier for the threads of a [`Threads::team`] that spins instead of sleeping: a team
/// meets at it thousands of times a second (two or three times a minibatch step), and every
/// wake of a sleeping thread is a round trip through the kernel, at ≈ 0.1 ms of work per
/// crossing a large part of it (BENCHMARKS.md, the BC warm start). After a while of spinning
/// it yields, so that more threads than cores still progress. Every thread of the team must
/// cross it equally often, or [`poison`](Self::poison) it.
#[derive(Debug)]
pub struct SpinBarrier {
    threads: usize,
    arrived: AtomicUsize,
    generation: AtomicUsize,
    poisoned: AtomicBool,
}

/// The panic of a [`SpinBarrier::wait`] on a poisoned barrier.
#[derive(Debug)]
pub struct Poisoned;

/// Nanoseconds the threads of this process have waited at a [`SpinBarrier`] for the others in
/// the [`Threads::team`]s that have ended, summed: what a team's lockstep cost while one member
/// was slower (a vCPU the host runs slower, a serial part), read by `bench train`'s
/// `thread_scaling` ([`barrier_wait_seconds`]).
static BARRIER_WAIT_NS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    /// This thread's waits since its last team ended: a wait adds here, not to the shared
    /// count, so that the barrier's hot path moves no cache line between cores.
    static WAITED_NS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

/// Adds this thread's waits to the process's count (at the end of its part of a team).
fn report_waits() {
    let ns = WAITED_NS.with(|w| w.replace(0));
    if ns > 0 {
        BARRIER_WAIT_NS.fetch_add(ns, Ordering::Relaxed);
    }
}

/// The seconds the threads of this process have waited at [`SpinBarrier`]s in the teams that
/// have ended, summed (never reset: callers take differences).
pub fn barrier_wait_seconds() -> f64 {
    BARRIER_WAIT_NS.load(Ordering::Relaxed) as f64 * 1e-9
}

/// About 50 µs of `spin_loop` on this decade's cores: longer than a warm start's serial part
/// between two crossings (the optimiser step), shorter than a scheduler tick.
const SPINS_BEFORE_YIELDING: u32 = 2_000;

impl SpinBarrier {
    /// A barrier for `threads` threads.
    pub fn new(threads: usize) -> Self {
        Self {
            threads: threads.max(1),
            arrived: AtomicUsize::new(0),
            generation: AtomicUsize::new(0),
            poisoned: AtomicBool::new(false),
        }
    }

    /// Marks that a member will never arrive (it panicked): every wait, now or later, panics
    /// with [`Poisoned`] instead of waiting for it.
    pub fn poison(&self) {
        self.poisoned.store(true, Ordering::Release);
    }

    /// Returns once all `threads` have called it (each call is one crossing; the barrier is
    /// reused for the next). Everything a thread wrote before is visible to all after. Panics
    /// with [`Poisoned`] once the barrier is poisoned.
    pub fn wait(&self) {
        let generation = self.generation.load(Ordering::Acquire);
        if self.arrived.fetch_add(1, Ordering::AcqRel) + 1 == self.threads {
            self.arrived.store(0, Ordering::Relaxed);
            self.generation.fetch_add(1, Ordering::Release);
            return;
        }
        let arrived = std::time::Instant::now();
        let mut spins = 0u32;
        while self.generation.load(Ordering::Acquire) == generation {
            if self.poisoned.load(Ordering::Acquire) {
                panic_any(Poisoned);
            }
            if spins < SPINS_BEFORE_YIELDING {
                std::hint::spin_loop();
                spins += 1;
            } else {
                std::thread::yield_now();
            }
        }
        let waited = arrived.elapsed().as_nanos() as u64;
        WAITED_NS.with(|w| w.set(w.get() + waited));
    }
}

/// Splits `0..len` into `parts` contiguous ranges whose lengths differ by at most one (the
/// first ones longer), for the shards of a batch. Empty ranges are dropped.
pub fn split_ranges(len: usize, parts: usize) -> Vec<std::ops::Range<usize>> {
    let parts = parts.clamp(1, len.max(1));
    let (base, extra) = (len / parts, len % parts);
    let mut start = 0;
    (0..parts)
        .map(|i| {
            let l = base + usize::from(i < extra);
            let r = start..start + l;
            start += l;
            r
        })
        .filter(|r| !r.is_empty())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Whichever pool thread runs a piece of work sees the caller's interrupt probe: a
    /// team's lead need not be the thread the caller's iteration runs on (the BC warm start
    /// once missed a cancel that way, now and then).
    #[test]
    fn work_on_the_pool_sees_the_callers_interrupt_probe() {
        let threads = Threads::new(2).unwrap();
        let stop: interrupt::Probe = Arc::new(|| true);
        interrupt::scoped(Some(stop), || {
            for _ in 0..20 {
                assert!(threads.install(interrupt::requested), "install");
                assert_eq!(
                    threads.team(|_| interrupt::requested()),
                    [true, true],
                    "team"
                );
                let seen = threads.map((0..8).collect(), |_: usize| interrupt::requested());
                assert!(seen.iter().all(|&s| s), "map: {seen:?}");
            }
        });
        assert_eq!(threads.team(|_| interrupt::requested()), [false, false]);
    }

    #[test]
    fn map_keeps_the_order_on_any_pool() {
        let items: Vec<u64> = (0..100).collect();
        let expect: Vec<u64> = items.iter().map(|x| x * x).collect();
        for n in [1, 2, 3] {
            let t = Threads::new(n).unwrap();
            assert_eq!(t.count(), n);
            assert_eq!(t.map(items.clone(), |x| x * x), expect);
        }
    }

    #[test]
    fn a_team_meets_at_its_barrier_in_step() {
        for n in [1, 2, 3] {
            let t = Threads::new(n).unwrap();
            let barrier = SpinBarrier::new(n);
            let counter = AtomicUsize::new(0);
            // Every round, each thread adds one and then, past the barrier, sees all n.
            // (Collected, not short-circuited: every thread must cross every barrier.)
            let seen = t.team(|_| {
                let rounds: Vec<bool> = (0..200)
                    .map(|round| {
                        counter.fetch_add(1, Ordering::SeqCst);
                        barrier.wait();
                        let c = counter.load(Ordering::SeqCst);
                        barrier.wait();
                        c == n * (round + 1)
                    })
                    .collect();
                rounds.iter().all(|&ok| ok)
            });
            assert_eq!(seen, vec![true; n], "{n} threads");
        }
    }

    /// A member that arrives late makes the others' wait count: two threads, one sleeping 20 ms
    /// before each of three crossings, add at least 60 ms (less a margin) to the waits.
    #[test]
    fn waiting_at_the_barrier_is_counted() {
        let t = Threads::new(2).unwrap();
        let barrier = SpinBarrier::new(2);
        let before = barrier_wait_seconds();
        t.team(|i| {
            for _ in 0..3 {
                if i == 1 {
                    std::thread::sleep(std::time::Duration::from_millis(20));
                }
                barrier.wait();
            }
        });
        let waited = barrier_wait_seconds() - before;
        assert!(waited >= 0.05, "waited {waited} s");
    }

    #[test]
    fn team_steps_hand_every_member_every_step_its_pieces_in_order_and_stop_at_an_error() {
        for n in [1, 2, 3] {
            let t = Threads::new(n).unwrap();
            // Step k's pieces see k and their member and return (k, piece, member): every
            // member's finish gets them all in piece order, piece s from member s % n.
            let members: Vec<(usize, Vec<usize>)> = (0..n).map(|i| (i, Vec::new())).collect();
            let ends: Result<_, String> = t.team_steps(
                (50, 5),
                members,
                Ok,
                |m, &k, s| (k, s, m.0),
                |m, k, pieces, cross| {
                    // Crossing once more is every member's to make: it returns for all.
                    cross();
                    let want: Vec<_> = (0..5).map(|s| (k, s, s % n)).collect();
                    assert_eq!(pieces.iter().map(|&&p| p).collect::<Vec<_>>(), want);
                    m.1.push(k);
                    Ok(())
                },
            );
            let every: Vec<_> = (0..n).map(|i| (i, (0..50).collect())).collect();
            assert_eq!(ends, Ok(every), "{n} threads");
            // A failing prepare (the first step's and the last's too), the last member's finish
            // (another thread's than the first, from two threads on), at the last step too.
            for (fail_prepare, fail_finish) in [
                (Some(0), None),
                (Some(7), None),
                (Some(49), None),
                (None, Some(7)),
                (None, Some(49)),
            ] {
                let finished = AtomicUsize::new(0);
                let r = t.team_steps(
                    (50, 3),
                    (0..n).collect(),
                    |k| {
                        if Some(k) == fail_prepare {
                            Err(k)
                        } else {
                            Ok(k)
                        }
                    },
                    |_, _, s| s,
                    |&mut m, k, _, _| {
                        finished.fetch_add(1, Ordering::Relaxed);
                        if Some(k) == fail_finish && m == n - 1 {
                            Err(k)
                        } else {
                            Ok(())
                        }
                    },
                );
                let at = fail_prepare.or(fail_finish).unwrap();
                assert_eq!(r, Err(at), "{n} threads");
                let steps = at + usize::from(fail_finish.is_some());
                assert_eq!(finished.into_inner(), n * steps, "{n} threads");
            }
        }
    }

    #[test]
    fn a_panic_on_any_thread_of_a_team_reaches_the_caller() {
        for n in [1, 2, 3] {
            let t = Threads::new(n).unwrap();
            for (piece_at, finish_at) in
                [(Some((5, 1)), None), (Some((5, 0)), None), (None, Some(5))]
            {
                let run = catch_unwind(AssertUnwindSafe(|| {
                    t.team_steps(
                        (20, 3),
                        vec![(); n],
                        Ok::<usize, ()>,
                        |_, &k, s| {
                            if Some((k, s)) == piece_at {
                                panic!("piece failed");
                            }
                        },
                        |_, k, _, _| {
                            if Some(k) == finish_at {
                                panic!("finish failed");
                            }
                            Ok(())
                        },
                    )
                }));
                let what = run.expect_err("the panic reaches the caller");
                let want = if piece_at.is_some() {
                    "piece failed"
                } else {
                    "finish failed"
                };
                assert_eq!(what.downcast_ref::<&str>(), Some(&want), "{n} threads");
            }
            // The pool is still usable afterwards.
            assert_eq!(t.map(vec![1, 2], |x| x * 2), vec![2, 4]);
        }
    }

    #[test]
    fn split_ranges_cover_the_batch_once_and_evenly() {
        for (len, parts) in [(10, 3), (320, 2), (5, 8), (0, 2), (7, 1)] {
            let r = split_ranges(len, parts);
            let covered: Vec<usize> = r.iter().flat_map(|r| r.clone()).collect();
            assert_eq!(covered, (0..len).collect::<Vec<_>>(), "{len} in {parts}");
            let (lo, hi) = r
                .iter()
                .map(|r| r.len())
                .fold((usize::MAX, 0), |(a, b), l| (a.min(l), b.max(l)));
            assert!(r.is_empty() || hi - lo <= 1, "{len} in {parts}: {r:?}");
        }
    }
}
