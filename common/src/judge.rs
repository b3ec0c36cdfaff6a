//! How the clock master judges a command before anything reaches the dynamics (or an ESC).
//!
//! One function for every clock master (the simulated plant, the ESC bridge, the socket
//! baselines), so the rules cannot drift: a command is applied only when it answers the tick
//! whose sample was published, was stamped no earlier than that sample, speaks our protocol
//! version, and carries finite rotor speeds inside [Ω_idle, Ω_max]. Everything else is a
//! [`Verdict`] that is counted by reason (`runtime::outcome::Rejections`) and never applied.

use crate::wire::{Command, FLAG_STOP, MAX_ROTORS, PROTOCOL_VERSION};
use crate::Actuator;

/// What a command's rotor speeds are judged against: how many act and their range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Rotors that act (the first `rotors` speeds of a Command).
    pub rotors: usize,
    /// Lowest speed accepted (rad/s).
    pub omega_min: f64,
    /// Highest speed accepted (rad/s).
    pub omega_max: f64,
}

impl Limits {
    /// The planar vehicle's two rotors and their range.
    pub fn planar(act: &Actuator) -> Self {
        Self { rotors: 2, omega_min: act.omega_min, omega_max: act.omega_max }
    }

    /// The quad's four rotors and their range.
    pub fn quad(p: &crate::quad::QuadParams) -> Self {
        Self { rotors: 4, omega_min: p.omega_min, omega_max: p.omega_max }
    }

    /// Whether `omega` sits at a limit (what counts as saturated): `actuator::at_limit`.
    #[inline]
    pub fn at_limit(&self, omega: f64) -> bool {
        crate::actuator::at_limit(omega, self.omega_min, self.omega_max)
    }

    /// Whether `omega` is finite and inside the range: `actuator::speed_in_range`.
    #[inline]
    pub fn speed_in_range(&self, omega: f64) -> bool {
        crate::actuator::speed_in_range(omega, self.omega_min, self.omega_max)
    }
}

/// How a command is judged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The answer to this tick, valid.
    Accept,
    /// An answer to an earlier tick: drop (counted as stale, not as rejected).
    Stale,
    /// A rotor speed is NaN or infinite.
    NonFinite,
    /// A rotor speed is outside [Ω_min, Ω_max].
    OutOfRange,
    /// A tick from the future.
    FutureTick,
    /// The right tick, but stamped before that tick's sample was published: it cannot answer it
    /// (a controller labelling its answers one tick ahead, or a command queued in advance).
    BeforeSample,
    /// Another protocol version.
    WrongVersion,
    /// The controller says it stops.
    PeerStop,
}

/// Judges command `c` against tick `k`, whose sample was published at `sample_stamp_ns`
/// (CLOCK_MONOTONIC, the clock both processes stamp with).
#[inline]
pub fn judge(c: &Command, k: u64, sample_stamp_ns: u64, lim: &Limits) -> Verdict {
    let used = &c.omega[..lim.rotors.min(MAX_ROTORS)];
    if c.header.version != PROTOCOL_VERSION {
        Verdict::WrongVersion
    } else if c.header.flags & FLAG_STOP != 0 {
        Verdict::PeerStop
    } else if c.header.tick < k {
        Verdict::Stale
    } else if c.header.tick > k {
        Verdict::FutureTick
    } else if c.header.stamp_ns < sample_stamp_ns {
        Verdict::BeforeSample
    } else if used.iter().any(|w| !w.is_finite()) {
        Verdict::NonFinite
    } else if used.iter().any(|&w| !lim.speed_in_range(w)) {
        Verdict::OutOfRange
    } else {
        Verdict::Accept
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::Header;

    fn cmd(tick: u64, stamp: u64, w: f64) -> Command {
        Command {
            header: Header::new(tick, 0, stamp),
            omega: [w, w, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            ..Default::default()
        }
    }

    #[test]
    fn every_reason_is_told_apart() {
        let act = Limits::planar(&Actuator::new(&crate::Config::default().plant));
        let ok = 1500.0;
        assert_eq!(judge(&cmd(5, 100, ok), 5, 100, &act), Verdict::Accept);
        assert_eq!(judge(&cmd(4, 100, ok), 5, 100, &act), Verdict::Stale);
        assert_eq!(judge(&cmd(6, 100, ok), 5, 100, &act), Verdict::FutureTick);
        assert_eq!(judge(&cmd(5, 99, ok), 5, 100, &act), Verdict::BeforeSample);
        assert_eq!(judge(&cmd(5, 100, f64::NAN), 5, 100, &act), Verdict::NonFinite);
        assert_eq!(judge(&cmd(5, 100, 1e5), 5, 100, &act), Verdict::OutOfRange);
        assert_eq!(judge(&cmd(5, 100, 10.0), 5, 100, &act), Verdict::OutOfRange);
        let mut v = cmd(5, 100, ok);
        v.header.version += 1;
        assert_eq!(judge(&v, 5, 100, &act), Verdict::WrongVersion);
        let mut s = cmd(5, 100, ok);
        s.header.flags = FLAG_STOP;
        assert_eq!(judge(&s, 5, 100, &act), Verdict::PeerStop);
        // Only the vehicle's rotors act: a planar command's unused slots are not judged, a quad's
        // third rotor is.
        let mut c = cmd(5, 100, ok);
        c.omega[2] = f64::NAN;
        assert_eq!(judge(&c, 5, 100, &act), Verdict::Accept);
        let quad = Limits::quad(&crate::quad::QuadParams::default());
        assert_eq!(judge(&c, 5, 100, &quad), Verdict::NonFinite);
        c.omega[2] = 500.0;
        c.omega[3] = 500.0;
        c.omega[0] = 500.0;
        c.omega[1] = 500.0;
        assert_eq!(judge(&c, 5, 100, &quad), Verdict::Accept);
        c.omega[3] = 1e4;
        assert_eq!(judge(&c, 5, 100, &quad), Verdict::OutOfRange);
    }
}
