//! The quadrotor's sensor noise: Gaussian, per component, from the same seeded portable RNG as
//! the planar sensor (ChaCha8 + the ziggurat normal of `rand_distr`).

use common::config::NoiseConfig;

use super::QuadState;
use crate::gaussian::Gaussian;

/// Zero-mean white noise of its own standard deviation on each component: position, velocity,
/// a small rotation of the attitude (per body axis) and the body rates (`[quad_sensor]`; by
/// default `[noise]`'s translation and attitude variances).
#[derive(Debug, Clone)]
pub struct QuadNoise {
    g: Gaussian,
    /// Standard deviations in draw order: position, velocity, attitude, rates.
    std: [f64; 12],
}

impl QuadNoise {
    /// Noise with `[noise]`'s two variances on every component, seeded by `seed`.
    pub fn new(c: &NoiseConfig, seed: u64) -> Self {
        Self::per_component(c, &common::quad::QuadSensorConfig::default(), seed)
    }

    /// Noise with `[quad_sensor]`'s variance per component (absent: `[noise]`'s), seeded by `seed`.
    pub fn per_component(c: &NoiseConfig, s: &common::quad::QuadSensorConfig, seed: u64) -> Self {
        Self { g: Gaussian::new(c, seed), std: s.variances(c).map(f64::sqrt) }
    }

    /// The truth plus noise, drawn in the fixed order p, v, attitude (a rotation vector δ in
    /// the body frame: q ⊗ (1, δ/2), renormalised), ω.
    pub fn measure(&mut self, s: &QuadState) -> QuadState {
        if !self.g.enabled() {
            return *s;
        }
        let (g, sd) = (&mut self.g, &self.std);
        let mut out = *s;
        for (p, &sd) in out.p.iter_mut().zip(&sd[..3]) {
            *p += g.draw(sd);
        }
        for (v, &sd) in out.v.iter_mut().zip(&sd[3..6]) {
            *v += g.draw(sd);
        }
        let d = [g.draw(sd[6]) * 0.5, g.draw(sd[7]) * 0.5, g.draw(sd[8]) * 0.5];
        let [w, x, y, z] = s.q;
        let q = [
            w - x * d[0] - y * d[1] - z * d[2],
            x + w * d[0] + y * d[2] - z * d[1],
            y + w * d[1] + z * d[0] - x * d[2],
            z + w * d[2] + x * d[1] - y * d[0],
        ];
        let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        out.q = q.map(|c| c / n);
        for (w, &sd) in out.w.iter_mut().zip(&sd[9..]) {
            *w += g.draw(sd);
        }
        out
    }
}
