//! Wire contract v2 (PROTOCOL.md): the messages both processes (and any ESC bridge) exchange.
//!
//! The leaf of the workspace: it depends on nothing of ours (a test checks it), so every crate,
//! and a controller written elsewhere in Rust, can take the messages without the rest. Beside the
//! messages, the two values they carry: the [`State`] of the 3-DoF model and the [`Reference`].
//!
//! Every message is `#[repr(C)]`, fixed-size and pointer-free; the runtime's iceoryx2
//! transport declares each one `ZeroCopySend` under an explicit
//! type name (`quadstep::Sample`, …), so two separately built binaries agree
//! on the type (without the name, iceoryx2 derives it from the Rust path and two
//! binaries fail with `IncompatibleTypes`). The type names carry no version: the
//! version travels in the [`Header`] and in the start-up [`Hello`], so that a
//! peer of another version is refused with a message naming both versions
//! instead of an opaque type error.

use serde::{Deserialize, Serialize};

/// Position, attitude and their rates of the 3-DoF model (9)–(11).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct State {
    /// x (m).
    pub x: f64,
    /// z (m), up.
    pub z: f64,
    /// θ (rad).
    pub theta: f64,
    /// ẋ (m/s).
    pub xdot: f64,
    /// ż (m/s).
    pub zdot: f64,
    /// θ̇ (rad/s).
    pub thetadot: f64,
}

impl State {
    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        [self.x, self.z, self.theta, self.xdot, self.zdot, self.thetadot].iter().all(|v| v.is_finite())
    }

    /// This reading with each NaN component (a sensor dropout: no reading) taken from `last`, the
    /// last reading that had it (0 before the first); `last` is updated with the rest.
    #[inline]
    pub fn or_last(self, last: &mut State) -> State {
        let keep = |v: f64, l: &mut f64| {
            if v.is_nan() {
                *l
            } else {
                *l = v;
                v
            }
        };
        State {
            x: keep(self.x, &mut last.x),
            z: keep(self.z, &mut last.z),
            theta: keep(self.theta, &mut last.theta),
            xdot: keep(self.xdot, &mut last.xdot),
            zdot: keep(self.zdot, &mut last.zdot),
            thetadot: keep(self.thetadot, &mut last.thetadot),
        }
    }
}

/// A reference and its time derivatives up to the 4th, at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reference1 {
    /// Position (m).
    pub p: f64,
    /// Velocity (m/s).
    pub d1: f64,
    /// Acceleration (m/s²).
    pub d2: f64,
    /// Jerk (m/s³).
    pub d3: f64,
    /// Snap (m/s⁴).
    pub d4: f64,
}

/// The desired x and z trajectories at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reference {
    /// x_d and its derivatives.
    pub x: Reference1,
    /// z_d and its derivatives.
    pub z: Reference1,
}

/// The rigid body of the 6-DoF quadrotor: position and velocity in the world (z up), attitude,
/// body rates (x forward, y left, z up).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[repr(C)]
pub struct QuadState {
    /// Position (m).
    pub p: [f64; 3],
    /// Velocity (m/s).
    pub v: [f64; 3],
    /// Attitude, unit quaternion (w, x, y, z), body to world.
    pub q: [f64; 4],
    /// Body rates (rad/s).
    pub w: [f64; 3],
}

impl Default for QuadState {
    /// At rest at the origin, level, nose along world x.
    fn default() -> Self {
        Self { p: [0.0; 3], v: [0.0; 3], q: [1.0, 0.0, 0.0, 0.0], w: [0.0; 3] }
    }
}

impl QuadState {
    /// Roll, pitch, yaw (rad) of the attitude, Z-Y-X (yaw, then pitch, then roll).
    pub fn euler(&self) -> [f64; 3] {
        let [w, x, y, z] = self.q;
        let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
        let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
        let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        [roll, pitch, yaw]
    }
}

/// The desired x, y, z and yaw ψ of the 6-DoF quadrotor at one instant, each with its
/// derivatives up to the 4th.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct QuadReference {
    /// x_d, y_d, z_d (m) and their derivatives.
    pub p: [Reference1; 3],
    /// ψ_d (rad) and its derivatives.
    pub psi: Reference1,
}

/// The protocol version of this build.
pub const PROTOCOL_VERSION: u32 = 2;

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
/// Header flag (truth): a scenario's fault was active this tick.
pub const FLAG_FAULT: u32 = 1 << 5;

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
    /// The reference x_d at t = k·h and its first four time derivatives (m, m/s, …, m/s⁴).
    pub x_ref: [f64; 5],
    /// The reference z_d and its first four time derivatives.
    pub z_ref: [f64; 5],
}

impl Sample {
    /// The measured state.
    pub fn state(&self) -> State {
        State { x: self.x, z: self.z, theta: self.theta, xdot: self.xdot, zdot: self.zdot, thetadot: self.thetadot }
    }

    /// A sample of a measured state without a reference (STOP samples, benchmarks).
    pub fn of(header: Header, s: &State) -> Self {
        Self::new(header, s, &Reference::default())
    }

    /// A sample of a measured state and the reference the plant's harness flies.
    #[inline]
    pub fn new(header: Header, s: &State, r: &Reference) -> Self {
        let d = |a: &Reference1| [a.p, a.d1, a.d2, a.d3, a.d4];
        Self {
            header,
            x: s.x,
            z: s.z,
            theta: s.theta,
            xdot: s.xdot,
            zdot: s.zdot,
            thetadot: s.thetadot,
            x_ref: d(&r.x),
            z_ref: d(&r.z),
        }
    }

    /// The reference it carries.
    #[inline]
    pub fn reference(&self) -> Reference {
        let d = |a: &[f64; 5]| Reference1 { p: a[0], d1: a[1], d2: a[2], d3: a[3], d4: a[4] };
        Reference { x: d(&self.x_ref), z: d(&self.z_ref) }
    }
}

/// Vehicle flag: the plant runs at real-time pace (else free pace).
pub const VEHICLE_REALTIME: u32 = 1 << 0;

/// Plant → controller, once at start-up (history 1): the vehicle the controller is flying, so
/// that it builds its law from the wire, not from a copy of the plant's configuration.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct VehicleInfo {
    /// Protocol version of the plant.
    pub version: u32,
    /// `VEHICLE_*` bits.
    pub flags: u32,
    /// Ticks the plant plans to run (0: until stopped).
    pub ticks: u64,
    /// Real-time pace: the answer is due this long after the sample's publication (ns); 0 at free pace.
    pub budget_ns: u64,
    /// Tick period h (s).
    pub h: f64,
    /// Mass m (kg).
    pub m: f64,
    /// Arm length L (m).
    pub l: f64,
    /// Moment of inertia J (kg·m²).
    pub j: f64,
    /// Thrust coefficient C_T (N/(rad/s)²).
    pub c_t: f64,
    /// Gravity g (m/s²).
    pub g: f64,
    /// Viscous drag C_dx (N/(m/s)).
    pub c_dx: f64,
    /// Viscous drag C_dz (N/(m/s)).
    pub c_dz: f64,
    /// Viscous drag C_dθ (N·m/(rad/s)).
    pub c_dtheta: f64,
    /// Lowest rotor speed accepted, Ω_idle (rad/s).
    pub omega_min: f64,
    /// Highest rotor speed accepted (rad/s).
    pub omega_max: f64,
    /// Least total thrust of the paper's law, (16) (N).
    pub f_min: f64,
    /// Most total thrust, (16) (N).
    pub f_max: f64,
    /// Sensor noise variance of x, z, θ, ẋ, ż, θ̇ in each sample.
    pub noise_var: [f64; 6],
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
    /// Size of [`VehicleInfo`] as the sender was built (the `reserved` 0 of version 1).
    pub vehicle_size: u32,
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
            vehicle_size: std::mem::size_of::<VehicleInfo>() as u32,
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
    /// `quadstep/<instance>/vehicle`.
    pub vehicle: String,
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
            vehicle: format!("{p}/vehicle"),
        }
    }
}

/// Checks an instance name: 1–64 characters of [A-Za-z0-9_-].
pub fn valid_instance(s: &str) -> bool {
    !s.is_empty() && s.len() <= 64 && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// Message sizes of a greeting in words: "Sample 120 B, Command 64 B, Truth 96 B".
pub fn sizes_text(sizes: [u32; 3]) -> String {
    format!("Sample {} B, Command {} B, Truth {} B", sizes[0], sizes[1], sizes[2])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_are_fixed() {
        assert_eq!(std::mem::size_of::<Header>(), 24);
        // The sizes and offsets of PROTOCOL.md.
        assert_eq!(std::mem::size_of::<Sample>(), 152);
        assert_eq!(std::mem::size_of::<Hello>(), 24);
        assert_eq!(std::mem::size_of::<VehicleInfo>(), 176);
        assert_eq!(std::mem::offset_of!(Sample, x_ref), 72);
        assert_eq!(std::mem::offset_of!(Sample, z_ref), 112);
        assert_eq!(std::mem::offset_of!(Command, compute_ns), 104);
        assert_eq!(std::mem::offset_of!(Hello, vehicle_size), 20);
        assert_eq!(std::mem::offset_of!(VehicleInfo, h), 24);
        assert_eq!(std::mem::offset_of!(VehicleInfo, omega_min), 96);
        assert_eq!(std::mem::offset_of!(VehicleInfo, noise_var), 128);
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
