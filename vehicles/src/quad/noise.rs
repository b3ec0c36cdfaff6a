//! The quadrotor's sensor noise: Gaussian, per component, from the same seeded portable RNG as
//! the planar sensor (ChaCha8 + the ziggurat normal of `rand_distr`).

use common::config::NoiseConfig;

use super::QuadState;
use crate::gaussian::Gaussian;

/// Zero-mean white noise: the config's translation variance on each position and velocity
/// component, its attitude variance on each body rate and on a small rotation of the attitude.
#[derive(Debug, Clone)]
pub struct QuadNoise {
    g: Gaussian,
}

impl QuadNoise {
    /// Noise with the config's variances, seeded by `seed`.
    pub fn new(c: &NoiseConfig, seed: u64) -> Self {
        Self { g: Gaussian::new(c, seed) }
    }

    /// The truth plus noise, drawn in the fixed order p, v, attitude (a rotation vector δ in
    /// the body frame: q ⊗ (1, δ/2), renormalised), ω.
    pub fn measure(&mut self, s: &QuadState) -> QuadState {
        if !self.g.enabled() {
            return *s;
        }
        let g = &mut self.g;
        let mut out = *s;
        for i in 0..3 {
            out.p[i] += g.translation();
        }
        for i in 0..3 {
            out.v[i] += g.translation();
        }
        let d = [g.attitude() * 0.5, g.attitude() * 0.5, g.attitude() * 0.5];
        let [w, x, y, z] = s.q;
        let q = [
            w - x * d[0] - y * d[1] - z * d[2],
            x + w * d[0] + y * d[2] - z * d[1],
            y + w * d[1] + z * d[0] - x * d[2],
            z + w * d[2] + x * d[1] - y * d[0],
        ];
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        out.q = q.map(|c| c / n);
        for i in 0..3 {
            out.w[i] += g.attitude();
        }
        out
    }
}
