//! The laws for the 6-DoF quad (the paper's Remark 2): AIBC-6 ([`aibc`]), built on Taylor jets
//! ([`jet`]), behind [`QuadController`], and the allocation of a wrench to four rotor speeds.
//! Not yet served by `ctrl-proc` over the wire (protocol v3, issue 25): flown in-process.

pub mod aibc;
pub mod cpid;
pub mod jet;

use common::quad::{Geometry, QuadParams};
use common::wire::{QuadReference, QuadState};

/// Wraps an angle to (−π, π] (the yaw error of both laws).
#[inline]
pub(crate) fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let r = a.rem_euclid(t);
    if r > std::f64::consts::PI {
        r - t
    } else {
        r
    }
}

/// What a law for the quad answers each tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct QuadOutput {
    /// Rotor speeds in motor order (rad/s), within [Ω_min, Ω_max].
    pub omega: [f64; 4],
    /// The wrench (F, Mx, My, Mz) the law asked for, before allocation.
    pub wrench: [f64; 4],
    /// Whether a rotor's speed had to be clamped to its limit.
    pub saturated: bool,
}

/// A law for the quad: one measured state and reference in, rotor speeds out.
pub trait QuadController {
    /// One tick.
    fn update(&mut self, y: &QuadState, r: &QuadReference) -> QuadOutput;
    /// Its name.
    fn name(&self) -> &'static str;
}

/// Allocates (F, Mx, My, Mz) to rotor speeds by the mixer, each squared speed clamped to
/// [Ω_min², Ω_max²] on its own (the paper's per-rotor saturation, (12)–(15) for four rotors).
pub fn allocate(g: &Geometry, p: &QuadParams, wrench: [f64; 4]) -> QuadOutput {
    let (lo, hi) = (p.omega_min * p.omega_min, p.omega_max * p.omega_max);
    let mut saturated = false;
    let omega = g.mix.map(|row| {
        let w2 = row[0] * wrench[0] + row[1] * wrench[1] + row[2] * wrench[2] + row[3] * wrench[3];
        // NaN (a law gone wrong) is taken as the lowest speed, and counted.
        let inside = w2 >= lo && w2 <= hi;
        saturated |= !inside;
        if w2.is_nan() {
            p.omega_min
        } else {
            w2.clamp(lo, hi).sqrt()
        }
    });
    QuadOutput { omega, wrench, saturated }
}
