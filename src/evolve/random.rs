//! Random streams for evolution that do not depend on the thread count (ARCHITECTURE.md, "Determinism").
//!
//! Every individual's randomness comes from its own stream, keyed by (seed, generation,
//! index): ChaCha8 with a key derived from the seed and the stream number
//! `generation << 32 | index`. Which thread breeds or evaluates an individual then cannot
//! change what it draws. Uniform and normal variates are derived here from raw 64-bit words
//! (not through `rand`'s distributions, whose algorithms may change between versions), and the
//! normal through [`crate::math`], so a seed gives the same run on every machine.

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One random stream per (seed, generation, index), independent of which thread draws it.
pub struct Stream(ChaCha8Rng);

/// SplitMix64: spreads a 64-bit seed over the 256-bit ChaCha key.
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Stream {
    /// The stream of individual `index` in `generation` of a run seeded with `seed`.
    pub fn new(seed: u64, generation: u32, index: u32) -> Self {
        let mut state = seed;
        let mut key = [0u8; 32];
        for word in key.chunks_exact_mut(8) {
            word.copy_from_slice(&splitmix64(&mut state).to_le_bytes());
        }
        let mut rng = ChaCha8Rng::from_seed(key);
        rng.set_stream((u64::from(generation) << 32) | u64::from(index));
        Stream(rng)
    }

    /// Uniform in [0, 1), 53 random bits.
    pub fn unit(&mut self) -> f64 {
        (self.0.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in 0..n (n ≥ 1), without modulo bias (rejection of the short last range).
    pub fn below(&mut self, n: usize) -> usize {
        let n = n as u64;
        let zone = u64::MAX - u64::MAX % n;
        loop {
            let x = self.0.next_u64();
            if x < zone {
                return (x % n) as usize;
            }
        }
    }

    /// Standard normal by Box–Muller (one variate per pair of words: no cached state).
    pub(crate) fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.unit(); // (0, 1]: ln is finite
        let u2 = self.unit();
        crate::math::sqrt(-2.0 * crate::math::ln(u1)) * crate::math::cos(std::f64::consts::TAU * u2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_differ_by_generation_and_index_and_repeat_for_the_same_key() {
        let draw = |g, i| {
            let mut s = Stream::new(7, g, i);
            [s.unit(), s.unit()]
        };
        assert_eq!(draw(3, 4), draw(3, 4));
        assert_ne!(draw(3, 4), draw(3, 5));
        assert_ne!(draw(3, 4), draw(4, 4));
        assert_ne!(Stream::new(8, 3, 4).unit(), draw(3, 4)[0]);
    }

    #[test]
    fn uniform_and_normal_moments_match_their_distributions() {
        let mut s = Stream::new(1, 0, 0);
        let n = 200_000;
        let (mut sum, mut sum_sq) = (0.0, 0.0);
        let mut counts = [0usize; 7];
        for _ in 0..n {
            let z = s.normal();
            sum += z;
            sum_sq += z * z;
            counts[s.below(7)] += 1;
        }
        let mean = sum / n as f64;
        let var = sum_sq / n as f64 - mean * mean;
        // Standard errors: 1/√n ≈ 0.0022 for the mean, √(2/n) ≈ 0.0032 for the variance.
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.015, "variance {var}");
        for c in counts {
            // Binomial(n, 1/7): σ ≈ 156; 5σ.
            assert!((c as f64 - n as f64 / 7.0).abs() < 800.0, "{counts:?}");
        }
    }
}
