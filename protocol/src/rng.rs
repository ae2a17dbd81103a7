//! The seedable generator every stream uses (xoshiro256++ from `rand_xoshiro`) and the seed
//! derivation every process uses, so that a run's randomness depends on its seed only, never on
//! which process or machine hosts it.

use rand_xoshiro::Xoshiro256PlusPlus;
use rand_xoshiro::rand_core::{RngCore, SeedableRng};
use serde::{Deserialize, Serialize};

/// SplitMix64 step: the standard seeding function for the xoshiro family.
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The random streams of a run, each drawn from its own seed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeedStream {
    /// An actor stream's seed (index: the actor), from which each episode's is derived.
    Actor,
    /// One episode of a stream: its environment reset and action choices (index: the episode,
    /// warm-up included; derived from the stream's `Actor` seed), so that a restarted stream
    /// plays episode e exactly as an uninterrupted one.
    Episode,
    /// The learner's minibatch sampling.
    Replay,
    /// A network's initial weights.
    Init,
    /// The simulated advisor's availability and accuracy draws.
    Advisor,
    /// The states the oracle visits for the k-means fit.
    OracleStates,
    /// `bpa eval`'s episodes.
    Eval,
}

impl SeedStream {
    /// The name the seed is derived from (fixed: changing one changes every result).
    pub fn name(self) -> &'static str {
        match self {
            SeedStream::Actor => "actor",
            SeedStream::Episode => "episode",
            SeedStream::Replay => "replay",
            SeedStream::Init => "init",
            SeedStream::Advisor => "advisor",
            SeedStream::OracleStates => "oracle-states",
            SeedStream::Eval => "eval",
        }
    }
}

/// Seed of a stream of a run: `derive_seed(run_seed, SeedStream::Actor, 2)` is actor 2's stream.
pub fn derive_seed(seed: u64, stream: SeedStream, index: u64) -> u64 {
    let mut state = seed ^ 0x5EED_0000_0000_0000;
    for byte in stream.name().bytes() {
        state = splitmix64(&mut state) ^ u64::from(byte);
    }
    state ^= index.wrapping_mul(0xD6E8_FEB8_6659_FD93);
    splitmix64(&mut state)
}

/// xoshiro256++ (Blackman & Vigna), from `rand_xoshiro`, seeded through SplitMix64. Its state
/// serialises (serde), so a checkpoint can carry a stream where it stands.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Rng(Xoshiro256PlusPlus);

impl Rng {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Rng(Xoshiro256PlusPlus::seed_from_u64(seed))
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in [0, 1), 53 bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }

    /// Uniform integer in [0, n), n > 0 (Lemire's multiply-shift, bias below 2^-64 · n).
    pub fn below(&mut self, n: u64) -> u64 {
        ((u128::from(self.next_u64()) * u128::from(n)) >> 64) as u64
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.next_f64() < p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = {
            let mut r = Rng::new(derive_seed(3, SeedStream::Actor, 0));
            (0..4).map(|_| r.next_u64()).collect()
        };
        let b: Vec<u64> = {
            let mut r = Rng::new(derive_seed(3, SeedStream::Actor, 0));
            (0..4).map(|_| r.next_u64()).collect()
        };
        let c: Vec<u64> = {
            let mut r = Rng::new(derive_seed(3, SeedStream::Actor, 1));
            (0..4).map(|_| r.next_u64()).collect()
        };
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(
            derive_seed(3, SeedStream::Actor, 0),
            derive_seed(3, SeedStream::Replay, 0)
        );
    }

    #[test]
    fn the_stream_of_a_seed_is_pinned() {
        // xoshiro256++ with its state filled by SplitMix64 from the seed: the values the
        // hand-written generator of earlier versions produced, so results stay comparable.
        let mut r = Rng::new(7);
        let first: Vec<u64> = (0..3).map(|_| r.next_u64()).collect();
        assert_eq!(
            first,
            vec![
                0x0e2c_1a00_2aae_913d,
                0x2c0f_c8dd_fa4e_9e14,
                0xb7b3_11b3_b0d4_5872
            ]
        );
        let json = serde_json::to_string(&r).unwrap();
        let mut back: Rng = serde_json::from_str(&json).unwrap();
        assert_eq!(
            back.next_u64(),
            r.next_u64(),
            "a restored stream goes on where it stood"
        );
    }

    #[test]
    fn uniform_draws_cover_the_interval_evenly() {
        let mut r = Rng::new(7);
        let mut counts = [0u32; 4];
        for _ in 0..40_000 {
            counts[r.below(4) as usize] += 1;
        }
        for c in counts {
            assert!((9_500..10_500).contains(&c), "{counts:?}");
        }
        let mean: f64 = (0..10_000).map(|_| r.next_f64()).sum::<f64>() / 10_000.0;
        assert!((mean - 0.5).abs() < 0.01);
    }
}
