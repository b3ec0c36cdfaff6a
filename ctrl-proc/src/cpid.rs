//! The cascade PID of Appendix A: the x loop gives θ_d by (A3), the attitude
//! PID (A7) tracks it, θ̇_d = APD(θ_d) and θ̈_d = APD(APD(θ_d)).
//!
//! Errata applied: (A1)/(A2) mean ẍ and d_x; (A7) integrates e_θ1, not e_z1.

use crate::apd::Apd;
use crate::{output, ControlOutput, Controller, LoopOut, PositionLoop, Telemetry, Trapezoid};
use common::config::Config;
use common::{Reference, State};

/// Cascade PID state.
#[derive(Debug, Clone)]
pub struct Cpid {
    base: PositionLoop,
    kpx: f64,
    kix: f64,
    kdx: f64,
    kp_t: f64,
    ki_t: f64,
    kd_t: f64,
    sin_max: f64,
    int_theta: Trapezoid,
    apd1: Apd,
    apd2: Apd,
}

impl Cpid {
    /// From a validated config.
    pub fn new(cfg: &Config) -> Self {
        let (c, h) = (&cfg.controller, cfg.sim.h);
        let g = &c.cpid;
        Self {
            base: PositionLoop::new(cfg),
            kpx: g.kpx,
            kix: g.kix,
            kdx: g.kdx,
            kp_t: g.kp_theta,
            ki_t: g.ki_theta,
            kd_t: g.kd_theta,
            sin_max: g.theta_max_deg.to_radians().sin(),
            int_theta: Trapezoid::new(h),
            apd1: Apd::new(c.apd_fc, h),
            apd2: Apd::new(c.apd_fc, h),
        }
    }
}

impl Controller for Cpid {
    fn update(&mut self, y: &State, r: &Reference) -> ControlOutput {
        let LoopOut { f, u_x, .. } = self.base.update(y, r, self.kpx, self.kix, self.kdx); // (37), (57)
        let theta_d = (self.base.m * u_x / f).clamp(-self.sin_max, self.sin_max).asin(); // (A3), |θ_d| ≤ θ⁺
        let theta_d_dot = self.apd1.update(theta_d); // (A4)
        let theta_d_ddot = self.apd2.update(theta_d_dot); // (A4) twice
        let e1 = y.theta - theta_d; // (A5)
        let e2 = y.thetadot - theta_d_dot;
        let ie = self.int_theta.update(e1);
        let m = self.base.j * (theta_d_ddot - self.ki_t * ie - self.kp_t * e1 - self.kd_t * e2); // (A7)
        output(
            &self.base.act,
            Telemetry {
                f,
                m,
                phi1: theta_d,
                phi2: theta_d_dot,
                z1: e1,
                z2: e2,
                phi1_dot: theta_d_dot,
                phi2_dot: theta_d_ddot,
                phi2_dot_theta_ddot_gain: 0.0,
            },
        )
    }

    fn name(&self) -> &'static str {
        "cpid"
    }
}
