//! The seam between a loop and a control law: a measured sample and the reference
//! in, rotor speeds with telemetry out.
//!
//! It lives in `common` so that the one controller loop (`controller_loop`) and the
//! in-process link can drive any law; the laws themselves are in `ctrl-proc`.

use crate::wire::{Command, Header, FLAG_SATURATED};
use crate::{Reference, State};

/// Values the controller computed, sent along with the command; the plant does not act on them.
///
/// For IBC/AIBC the fields are the paper's virtual controls. For CPID, `phi1`
/// and `phi2` carry θ_d and θ̇_d and `z1`, `z2` the attitude errors e_θ1, e_θ2.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Telemetry {
    /// Computed force F (37), after the (16) clamp (N).
    pub f: f64,
    /// Computed torque M (N·m), before rotor saturation.
    pub m: f64,
    /// φ₁ (56).
    pub phi1: f64,
    /// φ₂ (55)/(96) (rad/s).
    pub phi2: f64,
    /// z₁ = s_θ − φ₁ (73).
    pub z1: f64,
    /// z₂ = θ̇ − φ₂ (84) (rad/s).
    pub z2: f64,
    /// φ̇₁ as the controller used it (APD or analytic (99)).
    pub phi1_dot: f64,
    /// φ̇₂ as the controller used it (APD, or the compensable φ̇₂,₀ (95)).
    pub phi2_dot: f64,
    /// AIBC: κ with φ̇₂ = φ̇₂,₀ + κ·θ̈ along the nominal dynamics (the M term of (125)); 0 otherwise.
    pub phi2_dot_theta_ddot_gain: f64,
}

/// What a controller answers for one sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControlOutput {
    /// Rotor speed Ω₁ for the ESC (rad/s), the rotor that gives +M.
    pub omega1: f64,
    /// Rotor speed Ω₂ (rad/s).
    pub omega2: f64,
    /// A rotor speed was clamped to its limit (17).
    pub rotor_saturated: bool,
    /// F was clamped to [F_min, F_max] (16).
    pub force_saturated: bool,
    /// The computed values.
    pub telemetry: Telemetry,
}

impl ControlOutput {
    /// The wire command answering tick `k` (reference `r`), stamped `stamp_ns`, with its compute time.
    #[inline]
    pub fn command(&self, k: u64, r: &Reference, stamp_ns: u64, compute_ns: u64) -> Command {
        let tel = &self.telemetry;
        let flags = if self.rotor_saturated { FLAG_SATURATED } else { 0 };
        Command {
            header: Header::new(k, flags, stamp_ns),
            omega: [self.omega1, self.omega2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            f: tel.f,
            torque: [0.0, tel.m, 0.0],
            aux: [tel.phi1, tel.phi2, tel.z1, tel.z2],
            p_d: [r.x.p, 0.0, r.z.p],
            compute_ns,
        }
    }
}

/// The seam between the loop and a control law.
pub trait Controller {
    /// One control update from a measured sample and the reference at the sample's time.
    fn update(&mut self, y: &State, r: &Reference) -> ControlOutput;
    /// The law's name in results and logs (the paper's laws: `cpid`, `ibc`, `aibc`).
    fn name(&self) -> &'static str {
        "custom"
    }
}
