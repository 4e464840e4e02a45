//! Seeded random streams: one independent stream per concern, so that changing one setting
//! (say, the noise) leaves every other random choice (say, the flight) as it was.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The concerns that draw random numbers, each from its own stream.
#[derive(Debug, Clone, Copy)]
pub enum Stream {
    /// Labels and layout.
    Layout = 1,
    /// Initiators, turn angles, intervals and per-hop delays.
    Manoeuvres = 2,
    /// Wiggles, speed variation and minor turns.
    Flight = 3,
    /// Observation noise.
    Noise = 4,
    /// Occlusion intervals.
    Occlusion = 5,
    /// Row order of unlabeled output.
    Shuffle = 6,
    /// Random formations.
    Formation = 7,
    /// Slots dealt out to the drones of a graph that does not follow the formation.
    Slots = 8,
}

/// A random source for one concern of one seeded run.
pub struct Rand(ChaCha8Rng);

impl Rand {
    /// The stream `stream` of run `seed`.
    pub fn new(seed: u64, stream: Stream) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream as u64);
        Rand(rng)
    }

    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        self.0.random::<f64>()
    }

    /// Uniform in `[lo, hi]` (returns `lo` when the range is empty).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        if hi > lo {
            lo + (hi - lo) * self.unit()
        } else {
            lo
        }
    }

    /// Uniform integer in `0..n` (`n` > 0).
    pub fn index(&mut self, n: usize) -> usize {
        self.0.random_range(0..n)
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.unit(); // (0, 1]
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Exponential with the given mean.
    pub fn exponential(&mut self, mean: f64) -> f64 {
        -mean * (1.0 - self.unit()).ln()
    }

    /// Fisher–Yates shuffle.
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.index(i + 1);
            items.swap(i, j);
        }
    }
}
