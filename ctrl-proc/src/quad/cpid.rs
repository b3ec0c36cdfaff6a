//! The cascade PID baseline for the 6-DoF quad: position → attitude → torque, Appendix A carried
//! to 3-D as a flight stack does it.
//!
//! - Position: the PID (57) per lateral axis with the CPID gains, the altitude PID (37)–(38),
//!   F = m·u_z/b₃,z, and the wanted thrust direction b₃* = m·(u_x, u_y)/F (A3's sin θ_d).
//! - Attitude set-points: in the heading frame (world turned by −ψ_d) a Z-Y-X body has
//!   b₃ = (cos φ·sin θ, −sin φ, ·), so φ_d = asin(−b₃*,y′), θ_d = asin(b₃*,x′/cos φ_d), each
//!   limited to θ⁺ as (A3) limits θ_d; ψ_d from the reference.
//! - Attitude: the PID (A7) per axis, J·(η̈_d − k_iθ·∫e − k_pθ·e − k_dθ·ė), with η̇_d and η̈_d
//!   from the approximated differentiator (A4) as in the plane, and ė taken against the body
//!   rate (ω ≈ η̇ near level: the usual small-angle step of a cascade, named here).
//!   Yaw uses the yaw gains of AIBC-6 on ψ_d, ψ̇_d, ψ̈_d of the reference.

// Loops over the axes index several arrays at once, as the equations do.
#![allow(clippy::needless_range_loop)]

use super::aibc::YawGains;
use super::{wrap, QuadController, QuadOutput};
use crate::apd::Apd;
use common::config::{AltitudeGains, CpidGains};
use common::quad::{Geometry, QuadParams};
use common::wire::{QuadReference, QuadState};
use common::ConfigError;

/// Everything CPID-6 is built from.
#[derive(Debug, Clone, PartialEq)]
pub struct Cpid6Config {
    /// The vehicle.
    pub quad: QuadParams,
    /// Position and attitude gains (Section 4's CPID gains) and θ⁺.
    pub gains: CpidGains,
    /// Altitude PID gains.
    pub altitude: AltitudeGains,
    /// Yaw PID gains.
    pub yaw: YawGains,
    /// The differentiator's corner f_c (Hz).
    pub apd_fc: f64,
    /// Sample period (s).
    pub h: f64,
    /// The allocation: per rotor (the paper's) or thrust first (`anti_windup`, allocation only).
    pub allocation: common::config::AllocationPolicy,
}

impl Default for Cpid6Config {
    fn default() -> Self {
        let c = common::config::ControllerConfig::default();
        Self {
            quad: QuadParams::default(),
            gains: c.cpid,
            altitude: c.altitude,
            yaw: YawGains::default(),
            apd_fc: c.quad_apd_fc,
            h: 1e-3,
            allocation: Default::default(),
        }
    }
}

/// CPID-6 state: integrals and differentiators.
#[derive(Debug, Clone)]
pub struct Cpid6 {
    c: Cpid6Config,
    geometry: Geometry,
    f_min: f64,
    f_max: f64,
    sin_max: f64,
    /// ∫ of e_x1, e_y1, e_z1 and of the roll, pitch, yaw errors.
    ints: [f64; 6],
    prev: Option<[f64; 6]>,
    /// APD of φ_d, θ_d, then of their rates.
    apd: [Apd; 4],
}

impl Cpid6 {
    /// From a config; refuses a vehicle out of range.
    pub fn new(c: Cpid6Config) -> Result<Self, ConfigError> {
        c.quad.validate()?;
        let geometry = Geometry::new(&c.quad)?;
        let (f_min, f_max) = c.quad.thrust_range();
        let apd = Apd::new(c.apd_fc, c.h);
        Ok(Self {
            f_min,
            f_max,
            sin_max: c.gains.theta_max_deg.to_radians().sin(),
            c,
            geometry,
            ints: [0.0; 6],
            prev: None,
            apd: [apd; 4],
        })
    }
}

impl QuadController for Cpid6 {
    fn update(&mut self, y: &QuadState, r: &QuadReference) -> QuadOutput {
        let c = &self.c;
        let (m, g) = (c.quad.m, c.quad.g);
        let k = &c.gains;
        let al = &c.altitude;
        let gains = [(k.kpx, k.kix, k.kdx), (k.kpx, k.kix, k.kdx), (al.kp, al.ki, al.kd)];
        let b3z = 1.0 - 2.0 * (y.q[1] * y.q[1] + y.q[2] * y.q[2]);
        let [roll, pitch, yaw] = y.euler();
        let mut u = [0.0; 3];
        let mut e = [0.0; 6];
        for a in 0..3 {
            e[a] = y.p[a] - r.p[a].p;
        }
        // The attitude errors of the previous set-points are integrated below, with the positions'.
        let integrate = |ints: &mut [f64; 6], prev: &Option<[f64; 6]>, e: &[f64; 6], idx: std::ops::Range<usize>| {
            if let Some(p) = prev {
                for i in idx {
                    ints[i] += 0.5 * c.h * (p[i] + e[i]);
                }
            }
        };
        integrate(&mut self.ints, &self.prev, &e, 0..3);
        for a in 0..3 {
            let (kp, ki, kd) = gains[a];
            u[a] = r.p[a].d2 - kp * e[a] - ki * self.ints[a] - kd * (y.v[a] - r.p[a].d1);
        }
        u[2] += g; // (38)
        let f = (m * u[2] / b3z.max(1e-3)).clamp(self.f_min, self.f_max); // (37), (16)
                                                                          // The wanted b₃ in the heading frame, then the tilt set-points (A3).
        let (bx, by) = (m * u[0] / f, m * u[1] / f);
        let (s, co) = r.psi.p.sin_cos();
        let (bxh, byh) = (co * bx + s * by, -s * bx + co * by);
        let roll_d = (-byh).clamp(-self.sin_max, self.sin_max).asin();
        let pitch_d = (bxh / roll_d.cos()).clamp(-self.sin_max, self.sin_max).asin();
        let rate_d = [self.apd[0].update(roll_d), self.apd[1].update(pitch_d)]; // (A4)
        let acc_d = [self.apd[2].update(rate_d[0]), self.apd[3].update(rate_d[1])]; // (A4) twice
        e[3] = roll - roll_d;
        e[4] = pitch - pitch_d;
        e[5] = wrap(yaw - r.psi.p);
        integrate(&mut self.ints, &self.prev, &e, 3..6);
        self.prev = Some(e);
        let j = c.quad.j;
        let (kp, ki, kd) = (k.kp_theta, k.ki_theta, k.kd_theta);
        let yg = &c.yaw;
        let torque = [
            j[0] * (acc_d[0] - ki * self.ints[3] - kp * e[3] - kd * (y.w[0] - rate_d[0])), // (A7)
            j[1] * (acc_d[1] - ki * self.ints[4] - kp * e[4] - kd * (y.w[1] - rate_d[1])), // (A7)
            j[2] * (r.psi.d2 - yg.ki * self.ints[5] - yg.kp * e[5] - yg.kd * (y.w[2] - r.psi.d1)),
        ];
        super::allocate_with(c.allocation, &self.geometry, &c.quad, [f, torque[0], torque[1], torque[2]])
    }

    fn name(&self) -> &'static str {
        "cpid6"
    }
}
