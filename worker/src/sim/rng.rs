//! A small, seedable, serialisable random number generator (SplitMix64).
//!
//! The simulator and the trainer draw every random number from this type so that a run is
//! a pure function of its seeds, and so that the generator's state can be written into a
//! checkpoint (it is a single `u64`). SplitMix64 (Steele, Lea & Flood 2014, the seeder of
//! `xoshiro`) passes BigCrush, is branch-free and is more than good enough for resets,
//! exploration noise and minibatch shuffling. It is not cryptographic.

use serde::{Deserialize, Serialize};

/// SplitMix64 generator. Cloning it forks an identical stream.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Rng {
    state: u64,
}

const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

impl Rng {
    /// A generator whose whole stream is determined by `seed`.
    #[must_use]
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// A generator for sub-stream `stream` of `seed` (e.g. one per world), decorrelated from
    /// the other sub-streams by hashing both numbers.
    #[must_use]
    pub fn derive(seed: u64, stream: u64) -> Self {
        let mut r = Self::new(seed ^ mix(stream.wrapping_add(GOLDEN_GAMMA)));
        let s = r.next_u64();
        Self::new(s)
    }

    /// The raw state, for checkpoints; `Rng::from_state(r.state())` continues the stream.
    pub fn state(&self) -> u64 {
        self.state
    }

    /// Restores a generator from [`Rng::state`].
    #[must_use]
    pub fn from_state(state: u64) -> Self {
        Self { state }
    }

    /// Next 64 uniformly distributed bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        mix(self.state)
    }

    /// Uniform `f64` in [0, 1) with 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform `f32` in [0, 1) with 24 random bits.
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u32 << 24) as f32)
    }

    /// Uniform `f32` in [lo, hi).
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.next_f32()
    }

    /// Uniform integer in [0, n); `n` must be > 0. Uses Lemire's multiply-shift, whose bias
    /// (< n / 2^64) is irrelevant here.
    pub fn below(&mut self, n: usize) -> usize {
        debug_assert!(n > 0);
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }

    /// Standard normal sample (Box–Muller; one of the pair is discarded so the state stays a
    /// single `u64`).
    pub fn normal(&mut self) -> f32 {
        // 1 - u is in (0, 1], so the log is finite.
        let u1 = 1.0 - self.next_f64();
        let u2 = self.next_f64();
        ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
    }

    /// Fisher–Yates shuffle in place.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i + 1);
            items.swap(i, j);
        }
    }
}

/// The SplitMix64 output function (a bijective 64-bit finaliser).
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
