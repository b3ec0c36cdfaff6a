//! The integral backstepping controller of Theorem 2, (54)–(59), with φ̇₁ and
//! φ̇₂ estimated by the approximated differentiator (A4) as in Section 4.

use crate::apd::Apd;
use crate::{output, ControlOutput, Controller, LoopOut, PositionLoop, SwitchingTerm, Telemetry};
use common::config::{BacksteppingGains, Config};
use common::{Reference, State};

/// IBC state.
#[derive(Debug, Clone)]
pub struct Ibc {
    base: PositionLoop,
    k: BacksteppingGains,
    p3: [[f64; 2]; 2],
    sw: SwitchingTerm,
    apd_phi1: Apd,
    apd_phi2: Apd,
}

impl Ibc {
    /// From a validated config and the P_3x to use.
    pub fn new(cfg: &Config, p3: [[f64; 2]; 2]) -> Self {
        let (c, h) = (&cfg.controller, cfg.sim.h);
        Self {
            base: PositionLoop::new(cfg),
            k: c.ibc.gains(),
            p3,
            sw: SwitchingTerm::new(c.switching, c.boundary_layer),
            apd_phi1: Apd::new(c.apd_fc, h),
            apd_phi2: Apd::new(c.apd_fc, h),
        }
    }
}

impl Controller for Ibc {
    fn update(&mut self, y: &State, r: &Reference) -> ControlOutput {
        let k = self.k;
        let LoopOut { s, c, f, ex1, ex2, u_x, .. } = self.base.update(y, r, k.kpx, k.kix, k.kdx);
        let (m, j) = (self.base.m, self.base.j);
        let phi1 = m * u_x / f; // (56)
        let z1 = s - phi1; // (73)
        let phi1_dot = self.apd_phi1.update(phi1);
        let g1 = f / m; // (58)
                        // 2·e_x12ᵀ P_3x g_x1 = 2·(F/m)·(p12·e_x1 + p22·e_x2), (59)
        let cross = 2.0 * g1 * (self.p3[0][1] * ex1 + self.p3[1][1] * ex2);
        let phi2 = (phi1_dot - cross - k.kz1 * z1) / c; // (55)
        let phi2_dot = self.apd_phi2.update(phi2);
        let z2 = y.thetadot - phi2; // (84)
        let torque = j * (phi2_dot - c * z1 - k.kz2 * z2 - k.w * self.sw.eval(z2)); // (54)
        let tel = Telemetry { f, m: torque, phi1, phi2, z1, z2, phi1_dot, phi2_dot, phi2_dot_theta_ddot_gain: 0.0 };
        output(&self.base.act, tel)
    }

    fn name(&self) -> &'static str {
        "ibc"
    }
}
