//! `ctrl-proc` holds the control laws of the paper and, as a process, answers
//! each sample with a rotor command.
//!
//! The seam is [`Controller`]: a measured sample and the reference in, a rotor
//! command with telemetry out, `&mut self`, allocation-free. The controller
//! never sees the truth. All three position controllers share the altitude
//! PID (37)–(38):
//! - [`cpid`]: the cascade PID of Appendix A, θ_d by (A3), its derivatives by
//!   the approximated differentiator (A4);
//! - [`ibc`]: the integral backstepping controller of Theorem 2, φ̇₁ and φ̇₂ by
//!   the approximated differentiator, as in the paper's comparison;
//! - [`aibc`]: the analytic integral backstepping controller of Theorem 3,
//!   with φ̇₁, φ̇₂ derived by hand from measured states only (the derivation,
//!   with the errata of (95)–(101), is in that module).
//!
//! Every controller allocates its (F, M) to rotor speeds by (5) with the
//! saturation of `common::actuator`, so the command on the wire is what an ESC
//! takes.

pub mod aibc;
pub mod altitude;
pub mod apd;
pub mod cli;
pub mod cpid;
pub mod ibc;
pub mod lockstep;

use common::config::{Config, ControllerKind, P3xSource, Switching};
use common::{Actuator, ConfigError};

pub use common::control::{ControlOutput, Controller, Telemetry};
pub use common::wire::{Sample, VehicleInfo};
pub use common::{Reference, State};
pub use lockstep::{serve, ServeOptions};

/// The switching term of (54)/(94): sign with sign(0) = 0, or the boundary layer sat(z₂/Φ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwitchingTerm {
    mode: Switching,
    phi: f64,
}

impl SwitchingTerm {
    /// From the config's mode and boundary layer Φ (rad/s).
    pub fn new(mode: Switching, phi: f64) -> Self {
        Self { mode, phi }
    }

    /// sign(z₂) or sat(z₂/Φ).
    #[inline]
    pub fn eval(&self, z2: f64) -> f64 {
        match self.mode {
            Switching::Sign => {
                if z2 > 0.0 {
                    1.0
                } else if z2 < 0.0 {
                    -1.0
                } else {
                    0.0
                }
            }
            Switching::Sat => (z2 / self.phi).clamp(-1.0, 1.0),
        }
    }
}

/// The running integral of a sampled signal by the trapezoid rule, starting at 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoid {
    h: f64,
    sum: f64,
    prev: Option<f64>,
}

impl Trapezoid {
    /// An empty integral with sample period `h` (s).
    pub fn new(h: f64) -> Self {
        Self { h, sum: 0.0, prev: None }
    }

    /// Adds sample e_k and returns ∫₀^{t_k} e.
    #[inline]
    pub fn update(&mut self, e: f64) -> f64 {
        if let Some(p) = self.prev {
            self.sum += 0.5 * self.h * (p + e);
        }
        self.prev = Some(e);
        self.sum
    }
}

/// The front of every position controller: the altitude PID (37)–(38) with the
/// (16) clamp, the x errors (46) and u_x (57) with its integral.
#[derive(Debug, Clone)]
pub(crate) struct PositionLoop {
    pub act: Actuator,
    pub alt: altitude::AltitudePid,
    pub m: f64,
    pub j: f64,
    pub g: f64,
    pub int_x: Trapezoid,
}

/// What [`PositionLoop::update`] computed for one sample.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LoopOut {
    /// sin θ, cos θ of the measured attitude.
    pub s: f64,
    pub c: f64,
    /// The altitude PID's errors and u_z.
    pub alt: altitude::AltitudeOut,
    /// F after the (16) clamp (N).
    pub f: f64,
    /// e_x1, e_x2 (46).
    pub ex1: f64,
    pub ex2: f64,
    /// u_x (57).
    pub u_x: f64,
}

impl PositionLoop {
    pub fn new(cfg: &Config) -> Self {
        let (p, h) = (&cfg.plant, cfg.sim.h);
        Self {
            act: Actuator::new(p),
            alt: altitude::AltitudePid::new(&cfg.controller.altitude, p.m, p.g, h),
            m: p.m,
            j: p.j,
            g: p.g,
            int_x: Trapezoid::new(h),
        }
    }

    /// (38), (37), (16), (46), (57) with x gains (k_px, k_ix, k_dx).
    #[inline]
    pub fn update(&mut self, y: &State, r: &Reference, kpx: f64, kix: f64, kdx: f64) -> LoopOut {
        let (s, c) = y.theta.sin_cos();
        let alt = self.alt.update(y.z, y.zdot, c, &r.z);
        let f = alt.f.clamp(self.act.f_min, self.act.f_max); // (37), (16)
        let ex1 = y.x - r.x.p; // (46)
        let ex2 = y.xdot - r.x.d1;
        let ix = self.int_x.update(ex1);
        let u_x = r.x.d2 - kpx * ex1 - kix * ix - kdx * ex2; // (57)
        LoopOut { s, c, alt, f, ex1, ex2, u_x }
    }
}

/// Allocates a computed (F, M) and packs the output.
#[inline]
pub(crate) fn output(act: &Actuator, telemetry: Telemetry) -> ControlOutput {
    let a = act.allocate(telemetry.f, telemetry.m);
    ControlOutput {
        omega1: a.omega1,
        omega2: a.omega2,
        rotor_saturated: a.rotor_saturated,
        force_saturated: a.force_saturated,
        telemetry,
    }
}

/// Any of the three controllers, dispatched without allocation or dynamic dispatch.
#[derive(Debug, Clone)]
pub enum AnyController {
    /// Cascade PID.
    Cpid(cpid::Cpid),
    /// Integral backstepping with APD.
    Ibc(ibc::Ibc),
    /// Analytic integral backstepping.
    Aibc(aibc::Aibc),
}

impl AnyController {
    /// The controller the config names in `controller.kind`.
    pub fn from_config(cfg: &Config) -> Result<Self, ConfigError> {
        Self::of_kind(cfg, cfg.controller.kind)
    }

    /// A controller of the given kind with the config's gains; validates the config first.
    pub fn of_kind(cfg: &Config, kind: ControllerKind) -> Result<Self, ConfigError> {
        let checks = cfg.validate()?;
        let c = &cfg.controller;
        Ok(match kind {
            ControllerKind::Cpid => Self::Cpid(cpid::Cpid::new(cfg)),
            ControllerKind::Ibc => {
                let p3 = match c.p3x {
                    P3xSource::Printed => common::paper::P3X_138,
                    P3xSource::Computed => checks.ibc.p3x(),
                };
                Self::Ibc(ibc::Ibc::new(cfg, p3))
            }
            ControllerKind::Aibc => {
                let p3 = match c.p3x {
                    P3xSource::Printed => common::paper::P3X_140,
                    P3xSource::Computed => checks.aibc.p3x(),
                };
                Self::Aibc(aibc::Aibc::new(cfg, p3))
            }
        })
    }
}

impl Controller for AnyController {
    #[inline]
    fn update(&mut self, y: &State, r: &Reference) -> ControlOutput {
        match self {
            Self::Cpid(c) => c.update(y, r),
            Self::Ibc(c) => c.update(y, r),
            Self::Aibc(c) => c.update(y, r),
        }
    }

    fn name(&self) -> &'static str {
        match self {
            Self::Cpid(c) => c.name(),
            Self::Ibc(c) => c.name(),
            Self::Aibc(c) => c.name(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trapezoid_integrates_a_ramp_exactly() {
        let mut t = Trapezoid::new(0.1);
        let mut last = 0.0;
        for k in 0..=10 {
            last = t.update(k as f64 * 0.1);
        }
        assert!((last - 0.5).abs() < 1e-12, "{last}");
    }

    #[test]
    fn switching_sign_of_zero_is_zero_and_sat_is_linear_inside() {
        let s = SwitchingTerm::new(Switching::Sign, 0.5);
        assert_eq!((s.eval(0.0), s.eval(1e-9), s.eval(-3.0)), (0.0, 1.0, -1.0));
        let s = SwitchingTerm::new(Switching::Sat, 0.5);
        assert_eq!((s.eval(0.25), s.eval(2.0), s.eval(-2.0)), (0.5, 1.0, -1.0));
    }
}
