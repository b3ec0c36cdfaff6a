//! The integral backstepping controller of Theorem 2, (54)–(59), with φ̇₁ and
//! φ̇₂ estimated by the approximated differentiator (A4) as in Section 4.

use crate::altitude::AltitudePid;
use crate::apd::Apd;
use crate::{output, ControlOutput, Controller, SwitchingTerm, Telemetry, Trapezoid};
use common::config::{Config, ControllerKind};
use common::{Actuator, Reference, State};

/// IBC state.
#[derive(Debug, Clone)]
pub struct Ibc {
    act: Actuator,
    alt: AltitudePid,
    m: f64,
    j: f64,
    kpx: f64,
    kix: f64,
    kdx: f64,
    kz1: f64,
    kz2: f64,
    w: f64,
    p3: [[f64; 2]; 2],
    sw: SwitchingTerm,
    int_x: Trapezoid,
    apd_phi1: Apd,
    apd_phi2: Apd,
}

impl Ibc {
    /// From a validated config and the P_3x to use.
    pub fn new(cfg: &Config, p3: [[f64; 2]; 2]) -> Self {
        let (p, c, h) = (&cfg.plant, &cfg.controller, cfg.sim.h);
        let g = &c.ibc;
        Self {
            act: Actuator::new(p),
            alt: AltitudePid::new(&c.altitude, p.m, p.g, h),
            m: p.m,
            j: p.j,
            kpx: g.kpx,
            kix: g.kix,
            kdx: g.kdx,
            kz1: g.kz1,
            kz2: g.kz2,
            w: g.w,
            p3,
            sw: SwitchingTerm::new(c.switching, c.boundary_layer),
            int_x: Trapezoid::new(h),
            apd_phi1: Apd::new(c.apd_fc, h),
            apd_phi2: Apd::new(c.apd_fc, h),
        }
    }
}

impl Controller for Ibc {
    fn update(&mut self, y: &State, r: &Reference) -> ControlOutput {
        let (s, c) = y.theta.sin_cos();
        let alt = self.alt.update(y.z, y.zdot, c, &r.z);
        let f = alt.f.clamp(self.act.f_min, self.act.f_max); // (16)
        let ex1 = y.x - r.x.p; // (46)
        let ex2 = y.xdot - r.x.d1;
        let ix = self.int_x.update(ex1);
        let u_x = r.x.d2 - self.kpx * ex1 - self.kix * ix - self.kdx * ex2; // (57)
        let phi1 = self.m * u_x / f; // (56)
        let z1 = s - phi1; // (73)
        let phi1_dot = self.apd_phi1.update(phi1);
        let g1 = f / self.m; // (58)
                             // 2·e_x12ᵀ P_3x g_x1 = 2·(F/m)·(p12·e_x1 + p22·e_x2), (59)
        let cross = 2.0 * g1 * (self.p3[0][1] * ex1 + self.p3[1][1] * ex2);
        let phi2 = (phi1_dot - cross - self.kz1 * z1) / c; // (55)
        let phi2_dot = self.apd_phi2.update(phi2);
        let z2 = y.thetadot - phi2; // (84)
        let m = self.j * (phi2_dot - c * z1 - self.kz2 * z2 - self.w * self.sw.eval(z2)); // (54)
        output(&self.act, Telemetry { f, m, phi1, phi2, z1, z2, phi1_dot, phi2_dot, phi2_dot_theta_ddot_gain: 0.0 })
    }

    fn kind(&self) -> ControllerKind {
        ControllerKind::Ibc
    }
}
