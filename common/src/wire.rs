//! Wire contract v1: the messages both processes (and any ESC bridge) exchange.
//!
//! Every message is `#[repr(C)]`, fixed-size and pointer-free; `transport` (the one
//! module that knows iceoryx2) declares each one `ZeroCopySend` under an explicit
//! type name (`quadstep::Sample`, …), so two separately built binaries agree
//! on the type (without the name, iceoryx2 derives it from the Rust path and two
//! binaries fail with `IncompatibleTypes`). The type names carry no version: the
//! version travels in the [`Header`] and in the start-up [`Hello`], so that a
//! peer of another version is refused with a message naming both versions
//! instead of an opaque type error.

/// The protocol version of this build.
pub const PROTOCOL_VERSION: u32 = 1;

/// Header flag: the plant is in failsafe (commands are not being applied).
pub const FLAG_FAILSAFE: u32 = 1 << 0;
/// Header flag: a rotor speed was clamped to its limit.
pub const FLAG_SATURATED: u32 = 1 << 1;
/// Header flag: the run ends; this message carries no tick to answer.
pub const FLAG_STOP: u32 = 1 << 2;
/// Header flag: the command was held from an earlier tick (deadline miss).
pub const FLAG_HELD: u32 = 1 << 3;
/// Header flag (truth): the tick was skipped: the plant ran more than `lockstep.max_lag_ticks`
/// behind wall time and integrated it with the held command, publishing no sample.
pub const FLAG_SKIPPED: u32 = 1 << 4;

/// Common header of every message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(C)]
pub struct Header {
    /// Protocol version of the sender.
    pub version: u32,
    /// `FLAG_*` bits.
    pub flags: u32,
    /// Tick k this message belongs to.
    pub tick: u64,
    /// Sender's CLOCK_MONOTONIC at send, ns.
    pub stamp_ns: u64,
}

impl Header {
    /// A header of this build's version.
    pub fn new(tick: u64, flags: u32, stamp_ns: u64) -> Self {
        Self { version: PROTOCOL_VERSION, flags, tick, stamp_ns }
    }
}

/// Plant → controller: the measured state of tick k, what a real sensor gives.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct Sample {
    /// Header.
    pub header: Header,
    /// Measured x (m).
    pub x: f64,
    /// Measured z (m).
    pub z: f64,
    /// Measured θ (rad).
    pub theta: f64,
    /// Measured ẋ (m/s).
    pub xdot: f64,
    /// Measured ż (m/s).
    pub zdot: f64,
    /// Measured θ̇ (rad/s).
    pub thetadot: f64,
}

impl Sample {
    /// The measured state.
    pub fn state(&self) -> crate::State {
        crate::State {
            x: self.x,
            z: self.z,
            theta: self.theta,
            xdot: self.xdot,
            zdot: self.zdot,
            thetadot: self.thetadot,
        }
    }

    /// A sample of a measured state.
    pub fn of(header: Header, s: &crate::State) -> Self {
        Self { header, x: s.x, z: s.z, theta: s.theta, xdot: s.xdot, zdot: s.zdot, thetadot: s.thetadot }
    }
}

/// Controller → plant: rotor speeds as sent to the ESCs, plus telemetry the plant does not act on.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct Command {
    /// Header; `tick` answers the sample of that tick.
    pub header: Header,
    /// Rotor speed Ω₁ (rad/s), the rotor that gives +M.
    pub omega1: f64,
    /// Rotor speed Ω₂ (rad/s).
    pub omega2: f64,
    /// Computed force F (N).
    pub f: f64,
    /// Computed torque M (N·m).
    pub m: f64,
    /// Virtual control φ₁.
    pub phi1: f64,
    /// Virtual control φ₂ (rad/s).
    pub phi2: f64,
    /// z₁.
    pub z1: f64,
    /// z₂ (rad/s).
    pub z2: f64,
    /// Reference x_d (m).
    pub x_d: f64,
    /// Reference z_d (m).
    pub z_d: f64,
    /// Controller compute time of this command, sample received → command loaned and written (ns).
    pub compute_ns: u64,
}

/// Plant-side truth of tick k, for logs and RMSE; the controller never reads it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct Truth {
    /// Header.
    pub header: Header,
    /// True x (m).
    pub x: f64,
    /// True z (m).
    pub z: f64,
    /// True θ (rad).
    pub theta: f64,
    /// True ẋ (m/s).
    pub xdot: f64,
    /// True ż (m/s).
    pub zdot: f64,
    /// True θ̇ (rad/s).
    pub thetadot: f64,
    /// Applied force F (N).
    pub f: f64,
    /// Applied torque M (N·m).
    pub m: f64,
    /// Applied Ω₁ (rad/s).
    pub omega1: f64,
    /// Applied Ω₂ (rad/s).
    pub omega2: f64,
    /// Ticks so far whose command arrived in time (a monitor's progress counter).
    pub on_time: u64,
    /// Deadline misses so far.
    pub deadline_misses: u64,
}

/// Start-up greeting of each side, kept in the service history for a late peer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(C)]
pub struct Hello {
    /// Protocol version of the sender.
    pub version: u32,
    /// Process id of the sender.
    pub pid: u32,
    /// Size of `Sample`, `Command`, `Truth` as the sender was built, for a layout check.
    pub sizes: [u32; 3],
    /// Reserved.
    pub reserved: u32,
}

impl Hello {
    /// The greeting of this process.
    pub fn ours(version: u32) -> Self {
        Self {
            version,
            pid: std::process::id(),
            sizes: [
                std::mem::size_of::<Sample>() as u32,
                std::mem::size_of::<Command>() as u32,
                std::mem::size_of::<Truth>() as u32,
            ],
            reserved: 0,
        }
    }
}

/// Service names of one instance: `quadstep/<instance>/…`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    /// `quadstep/<instance>/sample` (pub/sub and event).
    pub sample: String,
    /// `quadstep/<instance>/command` (pub/sub and event).
    pub command: String,
    /// `quadstep/<instance>/truth`.
    pub truth: String,
    /// `quadstep/<instance>/hello/plant`.
    pub hello_plant: String,
    /// `quadstep/<instance>/hello/ctrl`.
    pub hello_ctrl: String,
}

impl ServiceNames {
    /// The names of `instance`.
    pub fn new(instance: &str) -> Self {
        let p = format!("quadstep/{instance}");
        Self {
            sample: format!("{p}/sample"),
            command: format!("{p}/command"),
            truth: format!("{p}/truth"),
            hello_plant: format!("{p}/hello/plant"),
            hello_ctrl: format!("{p}/hello/ctrl"),
        }
    }
}

/// Checks an instance name: 1–64 characters of [A-Za-z0-9_-].
pub fn valid_instance(s: &str) -> bool {
    !s.is_empty() && s.len() <= 64 && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_are_fixed() {
        assert_eq!(std::mem::size_of::<Header>(), 24);
        assert_eq!(std::mem::size_of::<Sample>(), 24 + 6 * 8);
        assert_eq!(std::mem::size_of::<Command>(), 24 + 10 * 8 + 8);
        assert_eq!(std::mem::size_of::<Truth>(), 24 + 10 * 8 + 2 * 8);
        assert_eq!(std::mem::align_of::<Command>(), 8);
    }

    #[test]
    fn names_and_instances() {
        let n = ServiceNames::new("abc");
        assert_eq!(n.sample, "quadstep/abc/sample");
        assert!(valid_instance("run-1_a") && !valid_instance("a/b") && !valid_instance(""));
    }
}
