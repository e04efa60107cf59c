//! Deterministic random streams.
//!
//! Every random number in oac2 comes from a ChaCha8 stream keyed by
//! `(seed, purpose, index)`: the seed of the run, what the numbers are for, and which item
//! (environment instance, network, sampler) they belong to. Nothing depends on time or on
//! which thread draws, so a run is the same bits on any number of threads.
//!
//! A stream is fully described by [`StreamState`] (key, stream id and word position), which is
//! what checkpoints store.

use rand_chacha::ChaCha8Rng;
use rand_core::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// What a stream's numbers are used for. The discriminant is part of the key, so two purposes
/// never share numbers; never renumber an existing variant (it would change every run).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u64)]
pub enum Purpose {
    /// Initial network parameters; index = network number.
    NetworkInit = 1,
    /// Reset noise of training environment instance `index`.
    EnvReset = 2,
    /// Reset noise of evaluation environment instance `index`.
    EvalEnvReset = 3,
    /// Minibatch indices drawn from the replay buffer.
    ReplaySample = 4,
    /// Uniform random actions during warm-up; index = env instance.
    WarmupAction = 5,
    /// Exploration noise `u ~ N(μ_E, Σ_E)`; index = env instance.
    Exploration = 6,
    /// Policy samples inside the SAC update (reparameterisation noise).
    UpdateNoise = 7,
    /// Resampling indices of a bootstrap confidence interval (reports, not training).
    Bootstrap = 8,
    /// Tests, benchmarks and examples.
    Testing = 99,
}

/// A new stream for `(seed, purpose, index)`.
pub fn stream(seed: u64, purpose: Purpose, index: u64) -> ChaCha8Rng {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&(purpose as u64).to_le_bytes());
    let mut rng = ChaCha8Rng::from_seed(key);
    rng.set_stream(index);
    rng
}

/// Uniform in `[0, 1)` with 53 random bits.
pub fn uniform01(rng: &mut impl Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A uniform index in `0..n` from 64 random bits (multiply-shift; bias below 2⁻⁴⁴ for
/// `n ≤ 10⁶`), consuming one word.
pub fn index_below(rng: &mut impl Rng, n: usize) -> usize {
    ((rng.next_u64() as u128 * n as u128) >> 64) as usize
}

/// Uniform in `[low, high)`.
pub fn uniform(rng: &mut impl Rng, low: f64, high: f64) -> f64 {
    low + (high - low) * uniform01(rng)
}

/// A standard normal draw (Box–Muller, one value per call so the stream position is the only
/// state).
pub fn standard_normal(rng: &mut impl Rng) -> f64 {
    // 1 - U is in (0, 1], so the log is finite.
    let u1 = 1.0 - uniform01(rng);
    let u2 = uniform01(rng);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Everything needed to recreate a stream exactly where it was.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct StreamState {
    pub key: [u8; 32],
    pub stream: u64,
    pub word_pos: u128,
}

impl StreamState {
    pub fn capture(rng: &ChaCha8Rng) -> Self {
        StreamState {
            key: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos(),
        }
    }

    pub fn restore(&self) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::from_seed(self.key);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos);
        rng
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_differ_by_seed_purpose_and_index() {
        let a = stream(1, Purpose::EnvReset, 0).next_u64();
        assert_ne!(a, stream(2, Purpose::EnvReset, 0).next_u64());
        assert_ne!(a, stream(1, Purpose::EvalEnvReset, 0).next_u64());
        assert_ne!(a, stream(1, Purpose::EnvReset, 1).next_u64());
        assert_eq!(a, stream(1, Purpose::EnvReset, 0).next_u64());
    }

    #[test]
    fn captured_state_resumes_the_same_numbers() {
        let mut rng = stream(7, Purpose::ReplaySample, 3);
        for _ in 0..13 {
            rng.next_u32();
        }
        let saved = StreamState::capture(&rng);
        let expected: Vec<u64> = (0..5).map(|_| rng.next_u64()).collect();
        let mut back = saved.restore();
        let got: Vec<u64> = (0..5).map(|_| back.next_u64()).collect();
        assert_eq!(expected, got);
    }

    #[test]
    fn standard_normal_has_unit_moments() {
        let mut rng = stream(0, Purpose::Testing, 0);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| standard_normal(&mut rng)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        // Standard errors: 1/sqrt(n) ≈ 0.0022 for the mean, sqrt(2/n) ≈ 0.0032 for the variance.
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.015, "variance {var}");
    }
}
