//! What the host gives a process's threads, measured beside the thread-scaling figures: how
//! far apart two vCPUs sit (a cache line's round trip) and what a loop with nothing to share
//! gains on all threads over one (the parallel ceiling).

use crate::simd::{self, Kernel};
use crate::threads::Threads;

/// The mean time a cache line takes from the first of `threads` to the second and back (an
/// atomic ping-pong); `None` on one thread. A small VM's two vCPUs sit now on one of the
/// host's core complexes, now on two, and the two-thread figures follow: on the 2-vCPU Zen 4
/// of stop 36 the round trip was 50–60 ns or 325–340 ns, and `specs/quick.toml`'s time to
/// completion on two threads 1.48–1.61 s or 1.93–2.09 s with it (BENCHMARKS.md).
pub fn core_round_trip_ns(threads: &Threads) -> Option<f64> {
    use std::sync::atomic::{AtomicU64, Ordering};
    const ROUNDS: u64 = 100_000;
    if threads.count() < 2 {
        return None;
    }
    let ball = AtomicU64::new(0);
    // Thread 0 serves 2r + 1 and waits for 2r + 2; thread 1 returns each; any others idle.
    let pass = |i: usize| {
        let started = std::time::Instant::now();
        if i < 2 {
            for r in 0..ROUNDS {
                let (serve, back) = (2 * r + 1, 2 * r + 2);
                if i == 0 {
                    ball.store(serve, Ordering::Release);
                }
                let want = if i == 0 { back } else { serve };
                while ball.load(Ordering::Acquire) != want {
                    std::hint::spin_loop();
                }
                if i == 1 {
                    ball.store(back, Ordering::Release);
                }
            }
        }
        started.elapsed().as_secs_f64()
    };
    let secs = threads.team(pass)[0];
    Some(secs * 1e9 / ROUNDS as f64)
}

/// Multiply-add rounds of one [`parallel_ceiling`] run: ≈ 50 ms on one Zen 5 vCPU.
const CEILING_ROUNDS: u64 = 8_000_000;

/// What every thread of `threads` running [`KBusy`] at once gains over one thread running it alone:
/// `count × t₁ / max tᵢ`, where each thread does the one thread's work and times its own loop
/// (`None` on one thread). The loop keeps its lanes in registers (AVX-512) or its own L1 and shares
/// nothing, so on cores of their own the threads gain `count` ×; what they fall short of is the
/// host's doing (two vCPUs on one physical core's SMT pair, or sharing one hardware thread, a clock
/// that drops with both busy). On the 2-vCPU Zen 5 of stop 44 it read 1.36–2.14 × within minutes,
/// with no steal time counted (BENCHMARKS.md), so a trainer's two-thread ratio is to be read
/// against it.
pub fn parallel_ceiling(threads: &Threads) -> Option<f64> {
    let n = threads.count();
    if n < 2 {
        return None;
    }
    let timed = || {
        let start = std::time::Instant::now();
        std::hint::black_box(simd::dispatch(KBusy, std::hint::black_box(CEILING_ROUNDS)));
        start.elapsed().as_secs_f64()
    };
    let alone = threads.install(timed);
    let slowest = threads.team(|_| timed()).into_iter().fold(0.0, f64::max);
    Some(n as f64 * alone / slowest)
}

/// `rounds` rounds of `x ← 0.99999·x + 10⁻⁵` on 192 independent lanes (twelve AVX-512
/// registers; with AVX2's sixteen some live in L1, still the thread's own); their sum.
struct KBusy;

impl Kernel<u64> for KBusy {
    type Output = f32;

    #[inline(always)]
    fn run(rounds: u64) -> f32 {
        let mut lanes = [1.0f32; 192];
        for _ in 0..rounds {
            for x in &mut lanes {
                *x = *x * 0.999_99 + 1e-5;
            }
        }
        lanes.iter().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The ceiling is a positive speedup on two threads and absent on one; the round trip too.
    #[test]
    fn the_host_figures_exist_on_two_threads_only() {
        let (one, two) = (Threads::single(), Threads::new(2).unwrap());
        assert!(parallel_ceiling(&two).is_some_and(|s| s > 0.0 && s.is_finite()));
        assert_eq!(parallel_ceiling(&one), None);
        assert!(core_round_trip_ns(&two).is_some_and(|ns| ns > 0.0));
        assert_eq!(core_round_trip_ns(&one), None);
    }
}
