//! Gaussian sensor noise from a seeded, portable RNG.

use common::config::NoiseConfig;
use common::State;

use crate::gaussian::Gaussian;

/// Zero-mean white noise with per-channel standard deviation, a fresh draw every tick.
#[derive(Debug, Clone)]
pub struct SensorNoise {
    g: Gaussian,
}

impl SensorNoise {
    /// Noise with the config's variances, seeded by `seed`.
    pub fn new(c: &NoiseConfig, seed: u64) -> Self {
        Self { g: Gaussian::new(c, seed) }
    }

    /// The truth plus noise, drawn in the fixed order x, ẋ, z, ż, θ, θ̇.
    pub fn measure(&mut self, s: &State) -> State {
        if !self.g.enabled() {
            return *s;
        }
        let g = &mut self.g;
        let x = s.x + g.translation();
        let xdot = s.xdot + g.translation();
        let z = s.z + g.translation();
        let zdot = s.zdot + g.translation();
        let theta = s.theta + g.attitude();
        let thetadot = s.thetadot + g.attitude();
        State { x, z, theta, xdot, zdot, thetadot }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_noise_other_seed_other_noise() {
        let c = NoiseConfig::default();
        let s = State::default();
        let (mut a, mut b, mut o) = (SensorNoise::new(&c, 7), SensorNoise::new(&c, 7), SensorNoise::new(&c, 8));
        for _ in 0..100 {
            let (ma, mb, mo) = (a.measure(&s), b.measure(&s), o.measure(&s));
            assert_eq!(ma, mb);
            assert_ne!(ma, mo);
        }
    }

    #[test]
    fn variance_is_as_configured() {
        let c = NoiseConfig::default();
        let mut n = SensorNoise::new(&c, 1);
        let s = State::default();
        let k = 20_000;
        let (mut vx, mut vt) = (0.0, 0.0);
        for _ in 0..k {
            let m = n.measure(&s);
            vx += m.x * m.x;
            vt += m.thetadot * m.thetadot;
        }
        let (vx, vt) = (vx / k as f64, vt / k as f64);
        assert!((vx / 1e-3 - 1.0).abs() < 0.05, "{vx}");
        assert!((vt / 1e-5 - 1.0).abs() < 0.05, "{vt}");
    }
}
