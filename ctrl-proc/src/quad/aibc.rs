//! The analytic integral backstepping controller for the 6-DoF quad (AIBC-6), the paper's
//! Remark 2 carried out. docs/aibc6.md writes the derivation out; in short:
//!
//! - Fully actuated (Z, ψ): the altitude PID (37)–(38) in 3-D, u_z = z̈_d − k_pz·e_z1 −
//!   k_iz·∫e_z1 − k_dz·e_z2 + g and F = m·u_z/b₃,z (b₃ the body's z axis in the world; b₃,z
//!   = cos θ in the plane); yaw by the same PID form, ψ̈* = ψ̈_d − k_pψ·e_ψ − k_iψ·∫e_ψ −
//!   k_dψ·ė_ψ, met exactly through the kinematics of ψ.
//! - Underactuated (X, Y, φ, θ): per axis i ∈ {x, y} the planar position law (57),
//!   u_i = ï_d − k_px·e_i1 − k_ix·∫e_i1 − k_dx·e_i2, and the virtual control
//!   φ₁,i = m·u_i/F (97): the wanted b₃,i (sin θ in the plane). z₁ = b₃,xy − φ₁ (73).
//! - ḃ₃,xy = G(q)·(ω_x, ω_y) with G = [−(R e₂)_xy, (R e₁)_xy] (the plane's ṡ = c·θ̇, G = c):
//!   φ₂ = G⁻¹·(φ̇₁ − 2·g₁·(P₃ₓ e)_2 − k_z1·z₁) (96), z₂ = ω_xy − φ₂ (84).
//! - ż₂ = −Gᵀz₁ − k_z2·z₂ − w·sw(z₂) asked of ω̇_xy − φ̇₂; φ̇₂ is affine in ω̇_xy (through F̈,
//!   as θ̈ enters the plane's φ̇₂ through κ), φ̇₂ = φ̇₂,₀ + K·ω̇_xy, so
//!   ω̇_xy = (I − K)⁻¹·(φ̇₂,₀ − Gᵀz₁ − k_z2·z₂ − w·sw(z₂)) ((94) with its gain 1/(1 − κ)).
//! - τ = J·ω̇ + ω × J·ω, then the rotors by the mixer of `common::quad`.
//!
//! The Lyapunov function is the plane's per axis, V = ½·eᵀP e (x and y) + ½|z₁|² + ½|z₂|²:
//! the z₁ᵀG z₂ of ż₁ and the −z₂ᵀGᵀz₁ of ż₂ cancel as c·z₁z₂ does in the plane, so the gains
//! pass the same LMI (51) per axis (checked when loaded).
//!
//! The derivatives φ̇₁, φ̈₁, Ḟ, F̈, φ̇₂ are the chain rule along the nominal flow (ṗ = v,
//! v̇ = F·b₃/m − g·e_z, q̇ = ½q ⊗ (0, ω), F following the law) in Taylor jets ([`super::jet`]):
//! closed forms evaluated exactly, no numerical differentiation. K is read off by evaluating
//! φ̇₂ with ω̇_xy = 0, e_x and e_y (it is affine, so this is exact). The test below checks
//! φ̇₁, φ̇₂ and Ḟ against central differences of φ₁, φ₂ and F along the flow.
//!
//! As in the plane, F is clamped to [F_min, F_max] and the derivatives assume the clamp is
//! inactive.

// Loops over the axes index several arrays at once, as the equations do.
#![allow(clippy::needless_range_loop)]

use super::jet::J2;
use super::{wrap, QuadController, QuadOutput};
use common::config::{AltitudeGains, BacksteppingGains, Switching};
use common::quad::{Geometry, QuadParams};
use common::wire::{QuadReference, QuadState};
use common::ConfigError;

/// The yaw loop's PID gains (k_pψ, k_iψ, k_dψ), `[controller.yaw]` of the config.
pub use common::config::YawGains;

/// Everything AIBC-6 is built from.
#[derive(Debug, Clone, PartialEq)]
pub struct Aibc6Config {
    /// The vehicle's parameters (mass, inertia, rotors, limits).
    pub quad: QuadParams,
    /// Position gains per lateral axis, k_z1, k_z2, w and Q_x (the plane's AIBC gains).
    pub gains: BacksteppingGains,
    /// The P₃ₓ of (58), as in the plane.
    pub p3: [[f64; 2]; 2],
    /// Altitude PID gains (37)–(38).
    pub altitude: AltitudeGains,
    /// Yaw PID gains.
    pub yaw: YawGains,
    /// sign or sat for sw(z₂), and the boundary layer Φ of sat.
    pub switching: Switching,
    /// Φ (rad/s).
    pub boundary_layer: f64,
    /// Sample period (s): the integrals' step.
    pub h: f64,
    /// The allocation: per rotor (the paper's) or thrust first with conditional integration
    /// (`anti_windup`).
    pub allocation: common::config::AllocationPolicy,
}

impl Default for Aibc6Config {
    /// The default quad and the paper's AIBC gains (Section 4) with P₃ₓ of (140).
    fn default() -> Self {
        let c = common::config::ControllerConfig::default();
        Self {
            quad: QuadParams::default(),
            gains: c.aibc.gains(),
            p3: common::paper::P3X_140,
            altitude: c.altitude,
            yaw: YawGains::default(),
            switching: c.switching,
            boundary_layer: c.boundary_layer,
            h: 1e-3,
            allocation: Default::default(),
        }
    }
}

impl Aibc6Config {
    /// Checks the vehicle, and the gains against Theorem 2's conditions with this vehicle's mass
    /// and thrust range (the LMI (51) per lateral axis), naming the field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.quad.validate()?;
        computed_p3(&self.quad, &self.gains)?;
        for (n, k) in [("kp", self.yaw.kp), ("ki", self.yaw.ki), ("kd", self.yaw.kd)] {
            if !(k.is_finite() && k > 0.0 && k <= 1e6) {
                return Err(ConfigError::Field {
                    field: format!("controller.yaw.{n}"),
                    message: format!("must be in (0, 1e6], got {k}"),
                });
            }
        }
        if self.yaw.kp * self.yaw.kd <= self.yaw.ki {
            return Err(ConfigError::Field {
                field: "controller.yaw.ki".into(),
                message: format!(
                    "the yaw loop is not Hurwitz: needs kp·kd > ki (here {} ≤ {})",
                    self.yaw.kp * self.yaw.kd,
                    self.yaw.ki
                ),
            });
        }
        Ok(())
    }
}

/// The P₃ₓ of (58) that the LMI (51) gives for `gains` with the quad's mass and F_max, per lateral
/// axis; refused, naming `controller.aibc`, when the gains fail it.
pub fn computed_p3(quad: &QuadParams, gains: &BacksteppingGains) -> Result<[[f64; 2]; 2], ConfigError> {
    let (_, f_max) = quad.thrust_range();
    let q = common::lyapunov::mat3(&gains.q_x);
    let check = common::lyapunov::check_gains(gains.kpx, gains.kix, gains.kdx, gains.kz1, &q, quad.m, f_max);
    check.map(|c| c.p3x()).map_err(|e| ConfigError::Field {
        field: "controller.aibc".into(),
        message: format!("{e} (with the quad's m and F_max)"),
    })
}

/// What one evaluation of the law's chain gives (at one assumed ω̇_xy).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chain {
    /// F before the clamp, with Ḟ and F̈ (N).
    pub f: J2,
    /// φ₁ (x, y) with φ̇₁ and φ̈₁.
    pub phi1: [J2; 2],
    /// z₁ (x, y).
    pub z1: [f64; 2],
    /// φ₂ (x, y) (rad/s).
    pub phi2: [f64; 2],
    /// φ̇₂ (x, y) (rad/s²) for the ω̇_xy assumed.
    pub phi2_dot: [f64; 2],
    /// G(q), row-major: ḃ₃,xy = G·ω_xy.
    pub g: [[f64; 2]; 2],
    /// ψ with ψ̇ and ψ̈ (for the ω̇ assumed).
    pub psi: J2,
}

/// The integrals of the position and yaw errors (trapezoid, as the plane's).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Integrals6 {
    /// ∫e_x1, ∫e_y1, ∫e_z1.
    pub p: [f64; 3],
    /// ∫e_ψ.
    pub psi: f64,
}

/// q ⊗ (0, w) for jets q and plain w.
#[inline]
fn qmul_pure(q: [f64; 4], w: [f64; 3]) -> [f64; 4] {
    let [a, b, c, d] = q;
    let [x, y, z] = w;
    [-(b * x + c * y + d * z), a * x + c * z - d * y, a * y + d * x - b * z, a * z + b * y - c * x]
}

/// The attitude as jets along the flow: q, q̇ = ½q⊗ω, q̈ = ½(q̇⊗ω + q⊗ω̇).
#[inline]
fn quat_jet(q: [f64; 4], w: [f64; 3], wdot: [f64; 3]) -> [J2; 4] {
    let q1 = qmul_pure(q, w).map(|x| 0.5 * x);
    let a = qmul_pure(q1, w);
    let b = qmul_pure(q, wdot);
    [0, 1, 2, 3].map(|i| J2::new(q[i], q1[i], 0.5 * (a[i] + b[i])))
}

/// The AIBC-6 law, with its integrals.
#[derive(Debug, Clone)]
pub struct Aibc6 {
    c: Aibc6Config,
    geometry: Geometry,
    f_min: f64,
    f_max: f64,
    ints: Integrals6,
    prev: Option<([f64; 3], f64)>,
    /// Under anti_windup: what the last allocation kept, and whether its F was held (+1 from
    /// above: at F_max or lowered to make room for the attitude; −1 from below).
    last: (super::Kept, f64),
}

impl Aibc6 {
    /// From a config; refuses one that fails [`Aibc6Config::validate`].
    pub fn new(c: Aibc6Config) -> Result<Self, ConfigError> {
        c.validate()?;
        let geometry = Geometry::new(&c.quad)?;
        let (f_min, f_max) = c.quad.thrust_range();
        Ok(Self { f_min, f_max, c, geometry, ints: Integrals6::default(), prev: None, last: Default::default() })
    }

    /// The integrals so far.
    pub fn integrals(&self) -> Integrals6 {
        self.ints
    }

    /// Sets the integrals (tests that evaluate the law at a chosen point).
    pub fn set_integrals(&mut self, i: Integrals6) {
        self.ints = i;
        self.prev = None;
    }

    /// The law's chain at state `y`, reference `r`, integrals `i`, assuming body accelerations
    /// `wdot` (the ω̇ of the flow): a pure function of its arguments.
    pub fn chain(&self, y: &QuadState, r: &QuadReference, i: &Integrals6, wdot: [f64; 3]) -> Chain {
        let c = &self.c;
        let (m, g) = (c.quad.m, c.quad.g);
        let k = &c.gains;
        let al = &c.altitude;
        let gains = [(k.kpx, k.kix, k.kdx), (k.kpx, k.kix, k.kdx), (al.kp, al.ki, al.kd)];
        let qj = quat_jet(y.q, y.w, wdot);
        let [qw, qx, qy, qz] = qj;
        let two = |a: J2| a.scale(2.0);
        let one = J2::c(1.0);
        // b₃ = R e₃, R e₁, R e₂ (columns of R(q)).
        let b3 = [two(qx * qz + qw * qy), two(qy * qz - qw * qx), one - two(qx * qx + qy * qy)];
        let re1 = [one - two(qy * qy + qz * qz), two(qx * qy + qw * qz)];
        let re2 = [two(qx * qy - qw * qz), one - two(qx * qx + qz * qz)];
        let mut e1 = [0.0; 3];
        let mut e2 = [0.0; 3];
        for a in 0..3 {
            e1[a] = y.p[a] - r.p[a].p;
            e2[a] = y.v[a] - r.p[a].d1;
        }
        let lift = |a: usize| if a == 2 { g } else { 0.0 };
        // u (57), (38) and its first derivative; F (37) and Ḟ.
        let mut u0 = [0.0; 3];
        for a in 0..3 {
            let (kp, ki, kd) = gains[a];
            u0[a] = r.p[a].d2 - kp * e1[a] - ki * i.p[a] - kd * e2[a] + lift(a);
        }
        // The applied F is the clamped one (16); its derivatives assume the clamp inactive.
        let f0 = (m * u0[2] / b3[2].v).clamp(self.f_min, self.f_max);
        let acc = [0, 1, 2].map(|a| f0 * b3[a].v / m - lift(a));
        let mut u1 = [0.0; 3];
        for a in 0..3 {
            let (kp, ki, kd) = gains[a];
            u1[a] = r.p[a].d3 - kp * e2[a] - ki * e1[a] - kd * (acc[a] - r.p[a].d2);
        }
        let f1 = m * (u1[2] * b3[2].v - u0[2] * b3[2].d1) / (b3[2].v * b3[2].v);
        let jerk = [0, 1, 2].map(|a| (f1 * b3[a].v + f0 * b3[a].d1) / m);
        let mut u = [J2::default(); 3];
        for a in 0..3 {
            let (kp, ki, kd) = gains[a];
            let u2 = r.p[a].d4 - kp * (acc[a] - r.p[a].d2) - ki * e2[a] - kd * (jerk[a] - r.p[a].d3);
            u[a] = J2::new(u0[a], u1[a], u2);
        }
        let f = u[2].scale(m) / b3[2]; // (37) with its derivatives
        let fc = f.v.clamp(self.f_min, self.f_max); // (16)
        let f_used = J2::new(fc, f.d1, f.d2);
        let phi1 = [u[0].scale(m) / f_used, u[1].scale(m) / f_used]; // (97)
        let z1 = [b3[0] - phi1[0], b3[1] - phi1[1]]; // (73)
        let g1 = f_used.scale(1.0 / m); // (58)
        let (p12, p22) = (c.p3[0][1], c.p3[1][1]);
        // N = φ̇₁ − 2 g₁ (P₃ₓ e)₂ − k_z1 z₁, as a jet to first order (96).
        let mut n = [J2::default(); 2];
        for a in 0..2 {
            let pe = J2::new(p12 * e1[a] + p22 * e2[a], p12 * e2[a] + p22 * (acc[a] - r.p[a].d2), f64::NAN);
            n[a] = phi1[a].dot() - (g1 * pe).scale(2.0) - z1[a].scale(k.kz1);
        }
        // G = [−(R e₂)_xy, (R e₁)_xy]; φ₂ = G⁻¹ N.
        let gm = [[-re2[0], re1[0]], [-re2[1], re1[1]]];
        let det = gm[0][0] * gm[1][1] - gm[0][1] * gm[1][0];
        let phi2 = [(gm[1][1] * n[0] - gm[0][1] * n[1]) / det, (gm[0][0] * n[1] - gm[1][0] * n[0]) / det];
        let psi = two(qw * qz + qx * qy).atan2(one - two(qy * qy + qz * qz));
        Chain {
            f,
            phi1,
            z1: [z1[0].v, z1[1].v],
            phi2: [phi2[0].v, phi2[1].v],
            phi2_dot: [phi2[0].d1, phi2[1].d1],
            g: [[gm[0][0].v, gm[0][1].v], [gm[1][0].v, gm[1][1].v]],
            psi,
        }
    }

    /// The wrench (F, Mx, My, Mz) of the law at `y`, `r` with the integrals as they are.
    pub fn wrench(&self, y: &QuadState, r: &QuadReference) -> [f64; 4] {
        self.wrench_and_thrust(y, r).0
    }

    /// [`Aibc6::wrench`] and the thrust the law asked before the (16) clamp.
    fn wrench_and_thrust(&self, y: &QuadState, r: &QuadReference) -> ([f64; 4], f64) {
        let c = &self.c;
        let k = &c.gains;
        let i = &self.ints;
        let ch0 = self.chain(y, r, i, [0.0; 3]);
        let chx = self.chain(y, r, i, [1.0, 0.0, 0.0]);
        let chy = self.chain(y, r, i, [0.0, 1.0, 0.0]);
        // φ̇₂ = φ̇₂,₀ + K ω̇_xy, K's columns read off (affine in ω̇_xy).
        let kk = [
            [chx.phi2_dot[0] - ch0.phi2_dot[0], chy.phi2_dot[0] - ch0.phi2_dot[0]],
            [chx.phi2_dot[1] - ch0.phi2_dot[1], chy.phi2_dot[1] - ch0.phi2_dot[1]],
        ];
        let z2 = [y.w[0] - ch0.phi2[0], y.w[1] - ch0.phi2[1]]; // (84)
        let sw = |z: f64| match c.switching {
            Switching::Sign => {
                if z > 0.0 {
                    1.0
                } else if z < 0.0 {
                    -1.0
                } else {
                    0.0
                }
            }
            Switching::Sat => (z / c.boundary_layer).clamp(-1.0, 1.0),
        };
        let gt = ch0.g;
        let mut rhs = [0.0; 2];
        for a in 0..2 {
            let gtz1 = gt[0][a] * ch0.z1[0] + gt[1][a] * ch0.z1[1];
            rhs[a] = ch0.phi2_dot[a] - gtz1 - k.kz2 * z2[a] - k.w * sw(z2[a]); // (94)
        }
        let a = [[1.0 - kk[0][0], -kk[0][1]], [-kk[1][0], 1.0 - kk[1][1]]];
        let det = a[0][0] * a[1][1] - a[0][1] * a[1][0];
        let wdot_xy = [(a[1][1] * rhs[0] - a[0][1] * rhs[1]) / det, (a[0][0] * rhs[1] - a[1][0] * rhs[0]) / det];
        // Yaw: ψ̈ is affine in ω̇_z too; read it off and meet ψ̈*.
        let yaw0 = self.chain(y, r, i, [wdot_xy[0], wdot_xy[1], 0.0]).psi;
        let yaw1 = self.chain(y, r, i, [wdot_xy[0], wdot_xy[1], 1.0]).psi;
        let e_psi = wrap(yaw0.v - r.psi.p);
        let yg = &c.yaw;
        let want = r.psi.d2 - yg.kp * e_psi - yg.ki * i.psi - yg.kd * (yaw0.d1 - r.psi.d1);
        let wdot_z = (want - yaw0.d2) / (yaw1.d2 - yaw0.d2);
        let wdot = [wdot_xy[0], wdot_xy[1], wdot_z];
        let jj = c.quad.j;
        let w = y.w;
        let jw = [jj[0] * w[0], jj[1] * w[1], jj[2] * w[2]];
        let gyro = [w[1] * jw[2] - w[2] * jw[1], w[2] * jw[0] - w[0] * jw[2], w[0] * jw[1] - w[1] * jw[0]];
        let fc = ch0.f.v.clamp(self.f_min, self.f_max);
        ([fc, jj[0] * wdot[0] + gyro[0], jj[1] * wdot[1] + gyro[1], jj[2] * wdot[2] + gyro[2]], ch0.f.v)
    }
}

impl QuadController for Aibc6 {
    fn update(&mut self, y: &QuadState, r: &QuadReference) -> QuadOutput {
        // The integrals of e_x1, e_y1, e_z1 and e_ψ by the trapezoid rule.
        let e = [y.p[0] - r.p[0].p, y.p[1] - r.p[1].p, y.p[2] - r.p[2].p];
        let e_psi = wrap(y.euler()[2] - r.psi.p);
        let h = self.c.h;
        let aw = self.c.allocation == common::config::AllocationPolicy::AntiWindup;
        if let Some((pe, ppsi)) = self.prev {
            // Conditional integration (anti_windup): an integral is held while the last
            // allocation clamped what it drives and this step would grow its magnitude; z against
            // the (16) clamp of F (F falls as ∫e_z1 grows: held at F_max for e_z < 0, at F_min
            // for e_z > 0), x and y against a roll–pitch torque given up, ψ against a yaw torque
            // given up.
            let (kept, f_clamp) = self.last;
            let step = |prev: f64, now: f64| 0.5 * h * (prev + now);
            let grows = |int: f64, d: f64| int * d > 0.0 || int == 0.0;
            for a in 0..3 {
                let d = step(pe[a], e[a]);
                let held = aw
                    && match a {
                        2 => f_clamp * d < 0.0,
                        _ => kept.roll_pitch < 1.0 && grows(self.ints.p[a], d),
                    };
                if !held {
                    self.ints.p[a] += d;
                }
            }
            let d = step(ppsi, e_psi);
            if !(aw && kept.yaw < 1.0 && grows(self.ints.psi, d)) {
                self.ints.psi += d;
            }
        }
        self.prev = Some((e, e_psi));
        let (wrench, f) = self.wrench_and_thrust(y, r);
        let out = super::allocate_with(self.c.allocation, &self.geometry, &self.c.quad, wrench);
        if aw {
            // F held from above (the (16) clamp at F_max, or lowered by the allocation to make
            // room for the attitude): +1; from below: −1.
            let moved = out.kept.thrust_moved;
            let f_clamp = if f > self.f_max || moved < -1e-9 {
                1.0
            } else if f < self.f_min || moved > 1e-9 {
                -1.0
            } else {
                0.0
            };
            self.last = (out.kept, f_clamp);
        }
        out
    }

    fn name(&self) -> &'static str {
        "aibc6"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::wire::Reference1;

    /// φ̇₁, Ḟ and φ̇₂ of the chain against central differences of φ₁, F and φ₂ along the
    /// nominal flow through an arbitrary tilted, yawed, spinning state: the state moves by
    /// ±δ along (v, F·b₃/m − g·e_z, ½q⊗ω, ω̇) with F the law's own, the integrals by e·δ, the
    /// reference by its own derivatives.
    #[test]
    fn the_chains_derivatives_match_the_flow_at_an_arbitrary_state() {
        let law = Aibc6::new(Aibc6Config::default()).unwrap();
        let (m, g) = (law.c.quad.m, law.c.quad.g);
        let q = {
            let q = [0.95, 0.12, -0.18, 0.22];
            let n = (q.iter().map(|x| x * x).sum::<f64>()).sqrt();
            q.map(|x| x / n)
        };
        let y0 = QuadState { p: [0.13, -0.2, 0.42], v: [0.35, 0.1, -0.12], q, w: [0.4, -0.3, 0.25] };
        let r1 = |p, d1, d2, d3, d4| Reference1 { p, d1, d2, d3, d4 };
        let r0 = QuadReference {
            p: [r1(0.2, 0.4, 0.3, -0.5, 0.7), r1(-0.1, 0.2, -0.1, 0.3, 0.2), r1(0.5, 0.1, -0.2, 0.3, -0.4)],
            psi: r1(0.3, 0.1, 0.05, 0.0, 0.0),
        };
        let i0 = Integrals6 { p: [0.011, -0.004, -0.02], psi: 0.003 };
        let wdot = [1.3, -0.7, 0.4];
        let base = law.chain(&y0, &r0, &i0, wdot);
        assert!(base.f.v > law.f_min && base.f.v < law.f_max, "the clamp is inactive here");
        let fv = base.f.v;
        let at = |dt: f64| {
            let mut r = r0;
            for (q, d) in r.p.iter_mut().chain(std::iter::once(&mut r.psi)).zip(r0.p.iter().chain([&r0.psi])) {
                q.p = d.p + d.d1 * dt + d.d2 * dt * dt / 2.0 + d.d3 * dt.powi(3) / 6.0 + d.d4 * dt.powi(4) / 24.0;
                q.d1 = d.d1 + d.d2 * dt + d.d3 * dt * dt / 2.0 + d.d4 * dt.powi(3) / 6.0;
                q.d2 = d.d2 + d.d3 * dt + d.d4 * dt * dt / 2.0;
                q.d3 = d.d3 + d.d4 * dt;
            }
            let b3 = vehicles_free_body_z(&y0.q);
            let acc = [fv * b3[0] / m, fv * b3[1] / m, fv * b3[2] / m - g];
            let qd = qmul_pure(y0.q, y0.w).map(|x| 0.5 * x);
            let mut y = y0;
            for a in 0..3 {
                y.p[a] += y0.v[a] * dt;
                y.v[a] += acc[a] * dt;
                y.w[a] += wdot[a] * dt;
            }
            for a in 0..4 {
                y.q[a] += qd[a] * dt;
            }
            let e = [y0.p[0] - r0.p[0].p, y0.p[1] - r0.p[1].p, y0.p[2] - r0.p[2].p];
            let i = Integrals6 { p: [0, 1, 2].map(|a| i0.p[a] + e[a] * dt), psi: i0.psi };
            law.chain(&y, &r, &i, wdot)
        };
        let d = 1e-6;
        let (lo, hi) = (at(-d), at(d));
        let num = |a: f64, b: f64| (b - a) / (2.0 * d);
        let close = |n: f64, an: f64, what: &str| {
            assert!((n - an).abs() < 1e-5 * (1.0 + an.abs()), "{what}: numeric {n} vs analytic {an}");
        };
        close(num(lo.f.v, hi.f.v), base.f.d1, "Ḟ");
        close(num(lo.f.d1, hi.f.d1), base.f.d2, "F̈");
        for a in 0..2 {
            close(num(lo.phi1[a].v, hi.phi1[a].v), base.phi1[a].d1, "φ̇₁");
            close(num(lo.phi1[a].d1, hi.phi1[a].d1), base.phi1[a].d2, "φ̈₁");
            close(num(lo.phi2[a], hi.phi2[a]), base.phi2_dot[a], "φ̇₂");
        }
        close(num(lo.psi.v, hi.psi.v), base.psi.d1, "ψ̇");
        close(num(lo.psi.d1, hi.psi.d1), base.psi.d2, "ψ̈");
    }

    /// The body's z axis from the quaternion, written here from R(q) (not the law's jets).
    fn vehicles_free_body_z(q: &[f64; 4]) -> [f64; 3] {
        let [w, x, y, z] = *q;
        [2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)]
    }

    #[test]
    fn gains_that_fail_the_checks_are_refused_naming_the_field() {
        let mut c = Aibc6Config::default();
        c.yaw.ki = 1000.0;
        match Aibc6::new(c) {
            Err(ConfigError::Field { field, message }) => {
                assert_eq!(field, "controller.yaw.ki");
                assert!(message.contains("Hurwitz"), "{message}");
            }
            other => panic!("expected the yaw gains refused, got {:?}", other.map(|_| ())),
        }
        let mut c = Aibc6Config::default();
        c.gains.kz1 = 1e-3;
        match Aibc6::new(c) {
            Err(ConfigError::Field { field, .. }) => assert_eq!(field, "controller.aibc"),
            other => panic!("expected the LMI to fail, got {:?}", other.map(|_| ())),
        }
        let mut c = Aibc6Config::default();
        c.quad.j[0] = -1.0;
        assert!(matches!(Aibc6::new(c), Err(ConfigError::Field { field, .. }) if field == "quad.j[0]"));
    }
}
