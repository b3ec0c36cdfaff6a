//! The sensors' Gaussian white noise, shared by both vehicles: a seeded, portable RNG (ChaCha8 +
//! the ziggurat normal of `rand_distr`), so one seed gives the same noise on every machine, and
//! the config's two standard deviations.

use common::config::NoiseConfig;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// Zero-mean draws with the config's translation and attitude standard deviations.
#[derive(Debug, Clone)]
pub struct Gaussian {
    rng: ChaCha8Rng,
    enabled: bool,
    std_translation: f64,
    std_attitude: f64,
}

impl Gaussian {
    /// Draws with the config's variances, seeded by `seed`.
    pub fn new(c: &NoiseConfig, seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            enabled: c.enabled,
            std_translation: c.var_translation.sqrt(),
            std_attitude: c.var_attitude.sqrt(),
        }
    }

    /// Whether the noise is on.
    #[inline]
    pub fn enabled(&self) -> bool {
        self.enabled
    }

    /// One draw of standard deviation `std`.
    #[inline]
    pub fn draw(&mut self, std: f64) -> f64 {
        let n: f64 = StandardNormal.sample(&mut self.rng);
        n * std
    }

    /// One draw on a translation channel (m or m/s).
    #[inline]
    pub fn translation(&mut self) -> f64 {
        self.draw(self.std_translation)
    }

    /// One draw on an attitude channel (rad or rad/s).
    #[inline]
    pub fn attitude(&mut self) -> f64 {
        self.draw(self.std_attitude)
    }
}
