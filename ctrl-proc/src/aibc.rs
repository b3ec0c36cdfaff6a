//! The analytic integral backstepping controller (AIBC) of Theorem 3, from
//! measured states only.
//!
//! # Derivation (checked numerically in the tests below and in `tests/`)
//!
//! Write s = sin θ, c = cos θ. Along the disturbance-free dynamics
//! ẍ = F s/m, z̈ = F c/m − g, θ̈ = M/J, with a_x = F s/m − ẍ_d and
//! a_z = F c/m − g − z̈_d the nominal error accelerations:
//!
//! - u̇_x,0 = x_d⁽³⁾ − k_px e_x2 − k_ix e_x1 − k_dx a_x                     (105)
//! - u̇_z,0 = z_d⁽³⁾ − k_pz e_z2 − k_iz e_z1 − k_dz a_z                     (104)
//! - Ḟ₀ = m (c u̇_z,0 + u_z s θ̇)/c²                                         (103)
//! - φ̇₁,₀ = m (F u̇_x,0 − u_x Ḟ₀)/F²                                        (99)
//! - ü_x,0,0 = x_d⁽⁴⁾ − k_px a_x − **k_ix** e_x2 − k_dx((Ḟ₀ s + F c θ̇)/m − x_d⁽³⁾)
//!   ((101) prints k_iz)
//! - ü_z,0,0 = z_d⁽⁴⁾ − k_pz a_z − k_iz e_z2 − k_dz((Ḟ₀ c − F s θ̇)/m − z_d⁽³⁾)   (102)
//! - F̈ = F̈₀,₀ + F_M·M with
//!   F̈₀,₀ = m(ü_z,0,0/c + θ̇² u_z/c + 2θ̇² s² u_z/c³ + 2θ̇ s u̇_z,0/c²)   (100)
//!   and F_M = m s u_z/(J c²) (122): the θ̈ term of d/dt(u_z s θ̇/c²) goes into M;
//! - φ̈₁,₀,₀ = m[ü_x,0,0/F − 2u̇_x,0 Ḟ₀/F² − u_x F̈₀,₀/F² + 2u_x Ḟ₀²/F³]
//!   ((98) as printed has the wrong powers and signs);
//! - φ₂ = N/c with N = φ̇₁,₀ − 2e_x12ᵀP_3x g_x1 − k_z1 z₁                    (96)
//!   ((96) prints φ₁,₀,₀ for φ̇₁,₀);
//! - φ̇₂ = φ̇₂,₀ + κ θ̈ with φ̇₂,₀ = Ṅ₀/c + s θ̇ N/c²                         (95)
//!   Ṅ₀ = φ̈₁,₀,₀ − 2e_x12ᵀP_3x[0, Ḟ₀/m]ᵀ − 2g_x1ᵀP_3x[e_x2, a_x]ᵀ − k_z1(c θ̇ − φ̇₁,₀)
//!   ((95) lost the dots on φ̇₁,₀ and φ̈₁,₀,₀) and κ = −m² s u_x u_z/(c³F²);
//! - z₂ = θ̇ − φ₂; asking ż₂ = M/J − φ̇₂ = −c z₁ − k_z2 z₂ − w·sw(z₂) gives
//!   M = J c³F²/(c³F² + m² s u_x u_z)·(φ̇₂,₀ − c z₁ − k_z2 z₂ − w·sw(z₂))      (94)
//!
//! F is the force (37) clamped to [F_min, F_max] (16); the derivatives assume
//! the clamp is inactive, which holds in every flight of the paper's set-up.

use crate::{output, ControlOutput, Controller, LoopOut, PositionLoop, SwitchingTerm, Telemetry};
use common::config::{BacksteppingGains, Config};
use common::{Reference, State};

/// AIBC state: the two integrals (of e_x1 here, of e_z1 in the altitude PID).
#[derive(Debug, Clone)]
pub struct Aibc {
    base: PositionLoop,
    k: BacksteppingGains,
    p3: [[f64; 2]; 2],
    sw: SwitchingTerm,
}

impl Aibc {
    /// From a validated config and the P_3x to use.
    pub fn new(cfg: &Config, p3: [[f64; 2]; 2]) -> Self {
        let c = &cfg.controller;
        Self {
            base: PositionLoop::new(cfg),
            k: c.aibc.gains(),
            p3,
            sw: SwitchingTerm::new(c.switching, c.boundary_layer),
        }
    }
}

impl Controller for Aibc {
    fn update(&mut self, y: &State, r: &Reference) -> ControlOutput {
        let (m, j, g) = (self.base.m, self.base.j, self.base.g);
        let k = self.k;
        let (kpx, kix, kdx) = (k.kpx, k.kix, k.kdx);
        let (kpz, kiz, kdz) = self.base.alt.gains();
        let (p12, p22) = (self.p3[0][1], self.p3[1][1]);
        let (xd, zd) = (&r.x, &r.z);
        let td = y.thetadot;

        // (38), (37), (16), (46), (57)
        let LoopOut { s, c, alt, f, ex1, ex2, u_x } = self.base.update(y, r, kpx, kix, kdx);
        let (ez1, ez2, u_z) = (alt.ez1, alt.ez2, alt.u_z);
        let phi1 = m * u_x / f; // (97)
        let z1 = s - phi1; // (73)

        let a_x = f * s / m - xd.d2; // nominal ë_x1
        let a_z = f * c / m - g - zd.d2; // nominal ë_z1
        let ux_dot = xd.d3 - kpx * ex2 - kix * ex1 - kdx * a_x; // (105)
        let uz_dot = zd.d3 - kpz * ez2 - kiz * ez1 - kdz * a_z; // (104)
        let f_dot = m * (c * uz_dot + u_z * s * td) / (c * c); // (103)
        let phi1_dot = m * (f * ux_dot - u_x * f_dot) / (f * f); // (99)
        let ux_ddot = xd.d4 - kpx * a_x - kix * ex2 - kdx * ((f_dot * s + f * c * td) / m - xd.d3); // (101), k_ix
        let uz_ddot = zd.d4 - kpz * a_z - kiz * ez2 - kdz * ((f_dot * c - f * s * td) / m - zd.d3); // (102)
        let c2 = c * c;
        let c3 = c2 * c;
        let f_ddot =
            m * (uz_ddot / c + td * td * u_z / c + 2.0 * td * td * s * s * u_z / c3 + 2.0 * td * s * uz_dot / c2); // (100)
        let f2 = f * f;
        let phi1_ddot =
            m * (ux_ddot / f - 2.0 * ux_dot * f_dot / f2 - u_x * f_ddot / f2 + 2.0 * u_x * f_dot * f_dot / (f2 * f)); // (98), corrected

        let g1 = f / m; // (58)
        let e_p3 = p12 * ex1 + p22 * ex2; // second entry of P_3x·e_x12
        let n = phi1_dot - 2.0 * g1 * e_p3 - k.kz1 * z1;
        let phi2 = n / c; // (96)
        let z2 = td - phi2; // (84)
        let n_dot = phi1_ddot
            - 2.0 * (f_dot / m) * e_p3 // −2 e_x12ᵀ P_3x [0, Ḟ₀/m]ᵀ
            - 2.0 * g1 * (p12 * ex2 + p22 * a_x) // −2 g_x1ᵀ P_3x [e_x2, a_x]ᵀ
            - k.kz1 * (c * td - phi1_dot);
        let phi2_dot0 = n_dot / c + s * td * n / c2; // (95)
        let kappa = -m * m * s * u_x * u_z / (c3 * f2); // φ̇₂ = φ̇₂,₀ + κ θ̈, from (122)–(125)
        let gain = j * c3 * f2 / (c3 * f2 + m * m * s * u_x * u_z); // (94)
        let torque = gain * (phi2_dot0 - c * z1 - k.kz2 * z2 - k.w * self.sw.eval(z2)); // (94)
        output(
            &self.base.act,
            Telemetry {
                f,
                m: torque,
                phi1,
                phi2,
                z1,
                z2,
                phi1_dot,
                phi2_dot: phi2_dot0,
                phi2_dot_theta_ddot_gain: kappa,
            },
        )
    }

    fn name(&self) -> &'static str {
        "aibc"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::prefilter::Reference1;

    /// The analytic φ̇₁ and φ̇₂ against a central difference of φ₁, φ₂ evaluated on the
    /// exact nominal flow through an arbitrary state. This is the continuous-time check:
    /// the state is moved along ẋ = f(x) by a tiny ±δ (F held to the value the law
    /// computes, so no ZOH is involved), the integrals advance by e·δ, and the reference
    /// by its own derivatives.
    #[test]
    fn analytic_derivatives_match_the_flow_at_an_arbitrary_state() {
        let cfg = Config::default();
        let p3 = common::paper::P3X_140;
        let (m, j, g) = (cfg.plant.m, cfg.plant.j, cfg.plant.g);
        let y0 = State { x: 0.13, z: 0.42, theta: 0.21, xdot: 0.35, zdot: -0.12, thetadot: 0.4 };
        let r1 = |p, d1, d2, d3, d4| Reference1 { p, d1, d2, d3, d4 };
        let r0 = Reference { x: r1(0.2, 0.4, 0.3, -0.5, 0.7), z: r1(0.5, 0.1, -0.2, 0.3, -0.4) };
        let (ix0, iz0) = (0.011, -0.02);
        let torque = 0.0123;
        // Evaluate the law at (state, reference, integrals) shifted along the flow by dt.
        let eval = |dt: f64, fixed_f: Option<f64>| {
            let mut a = Aibc::new(&cfg, p3);
            let mut y = y0;
            let mut r = r0;
            // Flow of the reference (Taylor to 4th order; 5th derivative taken as 0).
            for (q, d) in [(&mut r.x, r0.x), (&mut r.z, r0.z)] {
                q.p = d.p + d.d1 * dt + d.d2 * dt * dt / 2.0 + d.d3 * dt.powi(3) / 6.0 + d.d4 * dt.powi(4) / 24.0;
                q.d1 = d.d1 + d.d2 * dt + d.d3 * dt * dt / 2.0 + d.d4 * dt.powi(3) / 6.0;
                q.d2 = d.d2 + d.d3 * dt + d.d4 * dt * dt / 2.0;
                q.d3 = d.d3 + d.d4 * dt;
                q.d4 = d.d4;
            }
            // Flow of the plant with F from the law at the base point, θ̈ = M/J.
            let f = fixed_f.unwrap_or(0.0);
            let (s, c) = y0.theta.sin_cos();
            let (xdd, zdd, tdd) = (f * s / m, f * c / m - g, torque / j);
            y.x += y0.xdot * dt + xdd * dt * dt / 2.0;
            y.z += y0.zdot * dt + zdd * dt * dt / 2.0;
            y.theta += y0.thetadot * dt + tdd * dt * dt / 2.0;
            y.xdot += xdd * dt;
            y.zdot += zdd * dt;
            y.thetadot += tdd * dt;
            // Integrals: seed the trapezoid so that ∫ = I₀ + e·dt.
            let ex = y0.x - r0.x.p;
            let ez = y0.z - r0.z.p;
            a.base.int_x.sum = ix0 + ex * dt;
            a.base.int_x.prev = None;
            a.base.alt.set_integral(iz0 + ez * dt);
            a.update(&y, &r).telemetry
        };
        let base = eval(0.0, None);
        let f = base.f;
        let d = 1e-6;
        let (lo, hi) = (eval(-d, Some(f)), eval(d, Some(f)));
        let num_phi1 = (hi.phi1 - lo.phi1) / (2.0 * d);
        let num_phi2 = (hi.phi2 - lo.phi2) / (2.0 * d);
        let base = eval(0.0, Some(f));
        let ana_phi2 = base.phi2_dot + base.phi2_dot_theta_ddot_gain * torque / j;
        assert!(
            (num_phi1 - base.phi1_dot).abs() < 1e-5 * (1.0 + base.phi1_dot.abs()),
            "φ̇₁ {num_phi1} vs {}",
            base.phi1_dot
        );
        assert!((num_phi2 - ana_phi2).abs() < 1e-4 * (1.0 + ana_phi2.abs()), "φ̇₂ {num_phi2} vs {ana_phi2}");
    }
}
