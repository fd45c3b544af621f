//! The one random number generator of the project: xoshiro256++ seeded through SplitMix64.
//!
//! Ours rather than a crate's so that a seed gives the same stream on every platform, in the
//! browser and across dependency upgrades (runs must reproduce), and so that its whole state is
//! four numbers a checkpoint can store and a resumed run can continue from.

use serde::{Deserialize, Serialize};

/// Random bits in a [`Rng::uniform`]: a double's 53-bit significand, so that each is exact.
pub const UNIFORM_BITS: u32 = 53;

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "SavedRng")]
pub struct Rng {
    state: [u64; 4],
}

/// A generator's state as it is saved, before it is checked.
#[derive(Deserialize)]
struct SavedRng {
    state: [u64; 4],
}

impl TryFrom<SavedRng> for Rng {
    type Error = &'static str;
    fn try_from(saved: SavedRng) -> Result<Self, Self::Error> {
        if saved.state == [0; 4] {
            return Err("a random generator whose state is all zeros, which xoshiro256++ never reaches (it would draw 0 forever)");
        }
        Ok(Self { state: saved.state })
    }
}

impl Rng {
    pub fn seed(seed: u64) -> Self {
        let mut x = seed;
        let mut splitmix = || {
            x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = x;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        };
        Self { state: [splitmix(), splitmix(), splitmix(), splitmix()] }
    }

    /// A generator for a named purpose (weights, replay sampling, exploration...) derived from
    /// one run seed, so that drawing more numbers for one purpose never shifts another's stream.
    pub fn stream(seed: u64, purpose: &str) -> Self {
        let tag = purpose.bytes().fold(0xCBF2_9CE4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x100_0000_01B3));
        Self::seed(seed ^ tag)
    }

    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.state;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1), 53 random bits: `unit(uniform_bits())`.
    pub fn uniform(&mut self) -> f64 {
        Self::unit(self.uniform_bits())
    }

    /// The [`UNIFORM_BITS`] random bits [`Rng::uniform`] draws, as an integer: a caller can look
    /// at their top bits before it turns them into the number.
    pub fn uniform_bits(&mut self) -> u64 {
        self.next_u64() >> (64 - UNIFORM_BITS)
    }

    /// The number in [0, 1) that [`Rng::uniform`] makes of `bits` (below 2^[`UNIFORM_BITS`]),
    /// exactly: the larger the bits, the larger the number.
    pub fn unit(bits: u64) -> f64 {
        bits as f64 * (1.0 / (1u64 << UNIFORM_BITS) as f64)
    }

    /// Uniform in [low, high).
    pub fn range(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.uniform()
    }

    /// Uniform integer in 0..n (n > 0), without modulo bias.
    pub fn below(&mut self, n: usize) -> usize {
        assert!(n > 0, "Rng::below(0)");
        let n = n as u64;
        let zone = u64::MAX - u64::MAX % n;
        loop {
            let x = self.next_u64();
            if x < zone {
                return (x % n) as usize;
            }
        }
    }

    /// Standard normal, by Box-Muller.
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform(); // in (0, 1]: ln is finite
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_stream_of_xoshiro256plusplus() {
        // First outputs of xoshiro256++ from state [1, 2, 3, 4], as the authors' reference C prints them.
        let mut rng = Rng { state: [1, 2, 3, 4] };
        let first: Vec<u64> = (0..3).map(|_| rng.next_u64()).collect();
        assert_eq!(first, [41943041, 58720359, 3588806011781223]);
    }

    #[test]
    fn uniform_and_normal_have_the_right_moments() {
        let mut rng = Rng::seed(7);
        let n = 200_000;
        let u: Vec<f64> = (0..n).map(|_| rng.uniform()).collect();
        let mean = u.iter().sum::<f64>() / n as f64;
        assert!((mean - 0.5).abs() < 0.005, "{mean}");
        assert!(u.iter().all(|&x| (0.0..1.0).contains(&x)));
        let z: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
        let mean = z.iter().sum::<f64>() / n as f64;
        let var = z.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01 && (var - 1.0).abs() < 0.02, "{mean} {var}");
        let mut counts = [0usize; 3];
        (0..30_000).for_each(|_| counts[rng.below(3)] += 1);
        assert!(counts.iter().all(|&c| (9_500..10_500).contains(&c)), "{counts:?}");
    }

    #[test]
    fn a_saved_generator_goes_on_where_it_was_and_an_all_zero_one_is_refused() {
        let mut rng = Rng::seed(9);
        rng.next_u64();
        let mut loaded: Rng = serde_json::from_str(&serde_json::to_string(&rng).unwrap()).unwrap();
        assert_eq!(loaded.next_u64(), rng.next_u64());
        let err = serde_json::from_str::<Rng>(r#"{"state":[0,0,0,0]}"#).unwrap_err().to_string();
        assert!(err.contains("all zeros"), "{err}");
    }

    #[test]
    fn streams_are_reproducible_and_distinct() {
        assert_eq!(Rng::stream(1, "replay").next_u64(), Rng::stream(1, "replay").next_u64());
        assert_ne!(Rng::stream(1, "replay").next_u64(), Rng::stream(1, "weights").next_u64());
        assert_ne!(Rng::stream(1, "replay").next_u64(), Rng::stream(2, "replay").next_u64());
    }
}
