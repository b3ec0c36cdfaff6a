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
//! takes. The allocation lives here, in the controller, because this is where F
//! and M exist: the wire carries rotor speeds only, and the limits (Ω_idle,
//! Ω_max, F_min, F_max) are the vehicle's description both sides share.
//!
//! Beyond the paper, two options (both off by default, so the paper's runs are
//! unchanged bit for bit):
//! - [`observer`]: `controller.observer = "kalman"`, every law flies on a
//!   Kalman filter's estimate instead of the raw sample;
//! - `actuator.allocation = "anti_windup"`: thrust-first allocation
//!   ([`common::Actuator::allocate_thrust_first`]) and conditional integration
//!   of every integrator against the clamp it would wind up on.
//!
//! # Anti-windup: conditional integration
//! An integrator is held (its sum frozen, its last sample still recorded) on a
//! tick when the command of the previous tick was clamped and the current error
//! would push that command further into the clamp; otherwise it integrates as
//! usual. This is *conditional integration* (Åström & Hägglund, *Advanced PID
//! Control*, ISA 2006, the section on integrator windup; Åström & Murray,
//! *Feedback Systems*, 2008, §10.4 names back-calculation as the alternative).
//! We chose it over back-calculation because it needs no tracking time constant
//! and, with the clamp decided one tick earlier, no change to the law's own
//! arithmetic. The pushes, derived from the laws:
//! - ∫e_z1 of (38): ∂F/∂∫e_z1 = −k_iz·m/c < 0, held against the (16) clamp of F;
//! - ∫e_x1 of (57): ∂M/∂u_x > 0 for all three laws (a larger u_x asks for a larger
//!   φ₁ = sin θ_d, hence more torque), so its push on M is −e_x1; held against the
//!   torque clamp (13)–(14) and, for CPID, the θ_d clamp of (A3);
//! - CPID's ∫e_θ1 of (A7): push on M is −e_θ1, held against the torque clamp.

pub mod aibc;
pub mod altitude;
pub mod apd;
pub mod cli;
pub mod cpid;
pub mod ibc;
pub mod observer;
pub mod process;
pub mod quad;

use common::config::{AllocationPolicy, Config, ControllerKind, ObserverKind, P3xSource, Switching};
use common::{Actuator, Clamp, ConfigError};

pub use common::control::{ControlOutput, Controller, Telemetry};
pub use common::wire::{Sample, VehicleInfo};
pub use common::{Reference, State};
pub use process::{serve, serve_quad, ServeOptions};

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

    /// Records sample e_k without integrating the last interval (conditional integration):
    /// returns the held ∫.
    #[inline]
    pub fn hold(&mut self, e: f64) -> f64 {
        self.prev = Some(e);
        self.sum
    }

    /// Adds e_k, or holds when `held`.
    #[inline]
    pub fn update_unless(&mut self, e: f64, held: bool) -> f64 {
        if held {
            self.hold(e)
        } else {
            self.update(e)
        }
    }

    /// The integral so far.
    pub fn value(&self) -> f64 {
        self.sum
    }
}

/// How the previous command was clamped, as the anti-windup allocation reported it (all
/// [`Clamp::Free`] under the per-rotor allocation, which never holds an integrator).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LastClamps {
    /// F against (16).
    pub force: Clamp,
    /// M against (13)–(14).
    pub torque: Clamp,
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
    /// per_rotor (the paper) or anti_windup.
    pub policy: AllocationPolicy,
    /// The clamps of the previous command (anti_windup).
    pub last: LastClamps,
    /// A clamp of the x loop's own output the x integrator is also held against (CPID's θ_d).
    pub x_output: Clamp,
    /// The observer's disturbance estimate [d_x/m, d_z/m, d_θ/J] to compensate, this tick
    /// (`controller.kalman.compensate`); None: the paper's laws.
    pub d_hat: Option<[f64; 3]>,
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
            policy: cfg.actuator.allocation,
            last: LastClamps::default(),
            x_output: Clamp::Free,
            d_hat: None,
        }
    }

    /// (38), (37), (16), (46), (57) with x gains (k_px, k_ix, k_dx).
    ///
    /// Under anti_windup, ∫e_z1 is held against the last (16) clamp and ∫e_x1 against the last
    /// torque clamp and [`PositionLoop::x_output`] (see the crate's doc); under per_rotor every
    /// clamp is `Free` and this is the paper's arithmetic.
    #[inline]
    pub fn update(&mut self, y: &State, r: &Reference, kpx: f64, kix: f64, kdx: f64) -> LoopOut {
        let (s, c) = y.theta.sin_cos();
        let alt = self.alt.update(y.z, y.zdot, c, &r.z, self.last.force, self.d_hat.map(|d| d[1]));
        let f = alt.f.clamp(self.act.f_min, self.act.f_max); // (37), (16)
        if self.policy == AllocationPolicy::AntiWindup {
            self.last.force = Clamp::of(alt.f, self.act.f_min, self.act.f_max);
        }
        let ex1 = y.x - r.x.p; // (46)
        let ex2 = y.xdot - r.x.d1;
        let held = self.last.torque.resists(-ex1) || self.x_output.resists(-ex1);
        let ix = self.int_x.update_unless(ex1, held);
        let u_x = r.x.d2 - kpx * ex1 - kix * ix - kdx * ex2; // (57)
        let u_x = match self.d_hat {
            None => u_x,
            Some(d) => u_x - d[0], // ẍ = F s/m + d_x/m: ask F s/m = u_x − d̂_x
        };
        LoopOut { s, c, alt, f, ex1, ex2, u_x }
    }

    /// Allocates a computed (F, M) by the configured policy and packs the output; under
    /// anti_windup it records the torque clamp for the next tick's integrators.
    #[inline]
    pub fn output(&mut self, telemetry: Telemetry) -> ControlOutput {
        let a = match self.policy {
            AllocationPolicy::PerRotor => self.act.allocate(telemetry.f, telemetry.m),
            AllocationPolicy::AntiWindup => {
                let t = self.act.allocate_thrust_first(telemetry.f, telemetry.m);
                self.last.torque = t.torque;
                t.allocation
            }
        };
        ControlOutput {
            omega1: a.omega1,
            omega2: a.omega2,
            rotor_saturated: a.rotor_saturated,
            force_saturated: a.force_saturated,
            telemetry,
        }
    }

    /// The compensated torque: M − J·d̂_θ (θ̈ = M/J + d_θ/J), or M.
    #[inline]
    pub fn compensated_torque(&self, m: f64) -> f64 {
        match self.d_hat {
            None => m,
            Some(d) => m - self.j * d[2],
        }
    }

    /// The disturbance parts (d̂_x, d̂_z) of the error accelerations ë_x1, ë_z1 when compensating
    /// (None: the paper's nominal ë), for laws that use ë along the flow.
    #[inline]
    pub fn d_accel(&self) -> Option<(f64, f64)> {
        self.d_hat.map(|d| (d[0], d[1]))
    }

    /// The integrals ∫e_z1 and ∫e_x1 so far.
    pub fn integrals(&self) -> (f64, f64) {
        (self.alt.integral(), self.int_x.value())
    }
}

/// The integrals of a controller (m·s, rad·s), to watch windup.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Integrals {
    /// ∫e_z1 of the altitude PID (38).
    pub z: f64,
    /// ∫e_x1 of (57).
    pub x: f64,
    /// CPID's ∫e_θ1 of (A7); 0 for IBC and AIBC.
    pub theta: f64,
}

/// One of the three laws.
#[derive(Debug, Clone)]
pub enum Law {
    /// Cascade PID.
    Cpid(cpid::Cpid),
    /// Integral backstepping with APD.
    Ibc(ibc::Ibc),
    /// Analytic integral backstepping.
    Aibc(aibc::Aibc),
}

impl Law {
    #[inline]
    fn base_mut(&mut self) -> &mut PositionLoop {
        match self {
            Self::Cpid(c) => &mut c.base,
            Self::Ibc(c) => &mut c.base,
            Self::Aibc(c) => &mut c.base,
        }
    }

    #[inline]
    fn update(&mut self, y: &State, r: &Reference) -> ControlOutput {
        match self {
            Self::Cpid(c) => c.update(y, r),
            Self::Ibc(c) => c.update(y, r),
            Self::Aibc(c) => c.update(y, r),
        }
    }
}

/// Any of the three controllers, with the configured observer, dispatched without allocation
/// or dynamic dispatch.
#[derive(Debug, Clone)]
pub struct AnyController {
    law: Law,
    /// The Kalman observer and the actuator its input is computed with (`observer = "kalman"`).
    observer: Option<(observer::Kalman, Actuator)>,
    /// Subtract the observer's disturbance estimate (`controller.kalman.compensate`).
    compensate: bool,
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
        let law = match kind {
            ControllerKind::Cpid => Law::Cpid(cpid::Cpid::new(cfg)),
            ControllerKind::Ibc => {
                let p3 = match c.p3x {
                    P3xSource::Printed => common::paper::P3X_138,
                    P3xSource::Computed => checks.ibc.p3x(),
                };
                Law::Ibc(ibc::Ibc::new(cfg, p3))
            }
            ControllerKind::Aibc => {
                let p3 = match c.p3x {
                    P3xSource::Printed => common::paper::P3X_140,
                    P3xSource::Computed => checks.aibc.p3x(),
                };
                Law::Aibc(aibc::Aibc::new(cfg, p3))
            }
        };
        let observer = match c.observer {
            ObserverKind::None => None,
            ObserverKind::Kalman => Some((observer::Kalman::new(cfg), Actuator::new(&cfg.plant))),
        };
        Ok(Self { law, observer, compensate: c.kalman.compensate })
    }

    /// The law.
    pub fn law(&self) -> &Law {
        &self.law
    }

    /// The observer, when one is configured.
    pub fn observer(&self) -> Option<&observer::Kalman> {
        self.observer.as_ref().map(|(k, _)| k)
    }

    /// The actuator the law allocates with.
    pub fn act(&self) -> &Actuator {
        match &self.law {
            Law::Cpid(c) => &c.base.act,
            Law::Ibc(c) => &c.base.act,
            Law::Aibc(c) => &c.base.act,
        }
    }

    /// The law's integrals so far.
    pub fn integrals(&self) -> Integrals {
        match &self.law {
            Law::Cpid(c) => c.integrals(),
            Law::Ibc(c) => c.integrals(),
            Law::Aibc(c) => c.integrals(),
        }
    }
}

impl Controller for AnyController {
    #[inline]
    fn update(&mut self, y: &State, r: &Reference) -> ControlOutput {
        match &mut self.observer {
            None => self.law.update(y, r),
            Some((kf, act)) => {
                let estimate = kf.estimate(y);
                if self.compensate {
                    self.law.base_mut().d_hat = Some(kf.disturbance());
                }
                let out = self.law.update(&estimate, r);
                kf.actuated(act.wrench(out.omega1, out.omega2)); // (2): what this command applies
                out
            }
        }
    }

    fn name(&self) -> &'static str {
        match &self.law {
            Law::Cpid(c) => c.name(),
            Law::Ibc(c) => c.name(),
            Law::Aibc(c) => c.name(),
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

    fn controller(kind: ControllerKind, policy: AllocationPolicy) -> AnyController {
        let mut cfg = Config::default();
        cfg.actuator.allocation = policy;
        AnyController::of_kind(&cfg, kind).unwrap()
    }

    /// Flies `ctrl` on a constant sample `y` and a constant reference (all zero) for `ticks`.
    fn hold_sample(ctrl: &mut AnyController, y: &State, ticks: usize) -> ControlOutput {
        let r = Reference::default();
        (0..ticks).map(|_| ctrl.update(y, &r)).last().unwrap()
    }

    #[test]
    fn anti_windup_holds_the_altitude_integral_under_a_forced_thrust_saturation() {
        let h = Config::default().sim.h;
        let (deep, n) = (State { z: -5.0, ..State::default() }, 5000); // 5 m below z_d for 5 s
        for kind in ControllerKind::ALL {
            let mut paper = controller(kind, AllocationPolicy::PerRotor);
            let mut aw = controller(kind, AllocationPolicy::AntiWindup);
            let (p, a) = (hold_sample(&mut paper, &deep, n), hold_sample(&mut aw, &deep, n));
            let f_max = paper.act().f_max;
            assert!(p.telemetry.f == f_max && a.telemetry.f == f_max, "{kind:?}: F is clamped at F_max (16)");
            // Per rotor the integral winds up to −5 m · 5 s; held, it keeps its first interval.
            let (iz_p, iz_a) = (paper.integrals().z, aw.integrals().z);
            assert!((iz_p + 25.0).abs() < 0.01, "{kind:?}: {iz_p}");
            assert!(iz_a.abs() <= 5.0 * h + 1e-12, "{kind:?}: {iz_a}");
            // Back at z_d, the wound-up law keeps F at F_max; the held one asks hover at once.
            let at = State::default();
            let (p, a) = (hold_sample(&mut paper, &at, 10), hold_sample(&mut aw, &at, 10));
            let mg = Config::default().plant.m * Config::default().plant.g;
            assert_eq!(p.telemetry.f, f_max, "{kind:?}: windup keeps F clamped");
            assert!((a.telemetry.f - mg).abs() < 0.05 * mg, "{kind:?}: {:?}", a.telemetry);
        }
    }

    #[test]
    fn anti_windup_holds_the_x_and_attitude_integrals_only_against_the_torque_clamp() {
        // θ̇ far above anything the loops ask for: every law asks a large negative M, clamped Low.
        for kind in ControllerKind::ALL {
            for (x, held) in [(2.0, true), (-2.0, false)] {
                let y = State { x, theta: 0.3, thetadot: 2000.0, ..State::default() };
                let mut paper = controller(kind, AllocationPolicy::PerRotor);
                let mut aw = controller(kind, AllocationPolicy::AntiWindup);
                let (_, a) = (hold_sample(&mut paper, &y, 2000), hold_sample(&mut aw, &y, 2000));
                assert!(a.rotor_saturated && a.telemetry.m < 0.0, "{kind:?}: {:?}", a.telemetry);
                let (ip, ia) = (paper.integrals(), aw.integrals());
                assert!((ip.x - 2.0 * x).abs() < 0.01, "{kind:?}: per rotor integrates e_x1 = {x} for 2 s: {ip:?}");
                // e_x1 > 0 pushes M further down, into the clamp: held. e_x1 < 0 pulls M up, out
                // of it: integrated as usual, except by CPID, whose θ_d is then clamped at +θ⁺ (A3),
                // the x loop's own output, which e_x1 < 0 pushes further.
                if held || kind == ControllerKind::Cpid {
                    assert!(ia.x.abs() < 0.01, "{kind:?} x = {x}: {ia:?}");
                } else {
                    assert!((ia.x - ip.x).abs() < 1e-9, "{kind:?}: {ia:?} vs {ip:?}");
                }
                if kind == ControllerKind::Cpid {
                    // θ_d = ∓θ⁺: e_θ1 = 0.3 − θ_d > 0 pushes M down (held); < 0 pulls it up.
                    assert!(ip.theta.abs() > 0.3, "{ip:?}");
                    if held {
                        assert!(ia.theta.abs() < 0.01, "{ia:?}");
                    } else {
                        assert!((ia.theta - ip.theta).abs() < 1e-9, "{ia:?} vs {ip:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn switching_sign_of_zero_is_zero_and_sat_is_linear_inside() {
        let s = SwitchingTerm::new(Switching::Sign, 0.5);
        assert_eq!((s.eval(0.0), s.eval(1e-9), s.eval(-3.0)), (0.0, 1.0, -1.0));
        let s = SwitchingTerm::new(Switching::Sat, 0.5);
        assert_eq!((s.eval(0.25), s.eval(2.0), s.eval(-2.0)), (0.5, 1.0, -1.0));
    }
}
