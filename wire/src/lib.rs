//! Wire contract v3 (PROTOCOL.md): the messages both processes (and any ESC bridge) exchange.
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
pub const PROTOCOL_VERSION: u32 = 3;

/// Slots of the state vector every Sample and Truth carries, whatever the vehicle.
pub const STATE_SLOTS: usize = 13;
/// A state in the wire's slots ([`slot`]): what the loops carry for either vehicle.
pub type Slots = [f64; STATE_SLOTS];

/// This reading with each NaN slot (a sensor dropout: no reading) taken from `last`, the last
/// reading that had it (0 before the first); `last` is updated with the rest.
#[inline]
pub fn or_last(y: Slots, last: &mut Slots) -> Slots {
    let mut out = y;
    for (v, l) in out.iter_mut().zip(last.iter_mut()) {
        if v.is_nan() {
            *v = *l;
        } else {
            *l = *v;
        }
    }
    out
}

/// Rotor-speed slots of a Command and a Truth; the vehicle says how many are used.
pub const MAX_ROTORS: usize = 8;
/// Reference rows of a Sample: x, y, z, ψ.
pub const REFERENCE_ROWS: usize = 4;

/// Vehicle kind: the paper's planar (3-DoF) quadrotor with two rotors.
pub const KIND_PLANAR: u32 = 1;
/// Vehicle kind: the 6-DoF quadrotor with four rotors.
pub const KIND_QUAD: u32 = 2;

/// What each state slot holds (PROTOCOL.md §3, "The state vector").
pub mod slot {
    /// Position x, y, z (m, world, z up): slots 0–2, both kinds (planar: y = 0).
    pub const POS: usize = 0;
    /// Velocity (m/s, world): slots 3–5, both kinds (planar: ẏ = 0).
    pub const VEL: usize = 3;
    /// Quad: attitude quaternion w, x, y, z (body to world): slots 6–9.
    pub const QUAT: usize = 6;
    /// Quad: body rates p, q, r (rad/s, body x forward, y left, z up): slots 10–12.
    pub const RATE: usize = 10;
    /// Planar: θ, the attitude angle about the world y axis (rad), in slot 6.
    pub const THETA: usize = 6;
    /// Planar: θ̇, the body rate about y (rad/s), in slot 11, where the quad keeps its q.
    pub const THETADOT: usize = 11;
}

/// Reference rows of a Sample.
pub mod row {
    /// x_d.
    pub const X: usize = 0;
    /// y_d (planar: 0).
    pub const Y: usize = 1;
    /// z_d.
    pub const Z: usize = 2;
    /// ψ_d (planar: 0).
    pub const PSI: usize = 3;
}

impl State {
    /// The planar state in the wire's slots (exact copies: the planar vehicle flies bit for bit).
    #[inline]
    pub fn to_slots(&self) -> [f64; STATE_SLOTS] {
        let mut v = [0.0; STATE_SLOTS];
        v[slot::POS] = self.x;
        v[slot::POS + 2] = self.z;
        v[slot::VEL] = self.xdot;
        v[slot::VEL + 2] = self.zdot;
        v[slot::THETA] = self.theta;
        v[slot::THETADOT] = self.thetadot;
        v
    }

    /// The planar state read from the wire's slots.
    #[inline]
    pub fn from_slots(v: &[f64; STATE_SLOTS]) -> Self {
        State {
            x: v[slot::POS],
            z: v[slot::POS + 2],
            theta: v[slot::THETA],
            xdot: v[slot::VEL],
            zdot: v[slot::VEL + 2],
            thetadot: v[slot::THETADOT],
        }
    }
}

impl QuadState {
    /// The quad's state in the wire's slots: p, v, q, ω in that order.
    #[inline]
    pub fn to_slots(&self) -> [f64; STATE_SLOTS] {
        let mut v = [0.0; STATE_SLOTS];
        v[0..3].copy_from_slice(&self.p);
        v[3..6].copy_from_slice(&self.v);
        v[6..10].copy_from_slice(&self.q);
        v[10..13].copy_from_slice(&self.w);
        v
    }

    /// The quad's state read from the wire's slots.
    #[inline]
    pub fn from_slots(v: &[f64; STATE_SLOTS]) -> Self {
        QuadState {
            p: [v[0], v[1], v[2]],
            v: [v[3], v[4], v[5]],
            q: [v[6], v[7], v[8], v[9]],
            w: [v[10], v[11], v[12]],
        }
    }
}

impl Reference1 {
    /// Position and its four derivatives as a wire row.
    #[inline]
    pub fn to_row(&self) -> [f64; 5] {
        [self.p, self.d1, self.d2, self.d3, self.d4]
    }

    /// A wire row as position and derivatives.
    #[inline]
    pub fn from_row(a: &[f64; 5]) -> Self {
        Reference1 { p: a[0], d1: a[1], d2: a[2], d3: a[3], d4: a[4] }
    }
}

impl Reference {
    /// The wire's reference rows (x, y, z, ψ): x and z, the rest 0.
    #[inline]
    pub fn rows(&self) -> [[f64; 5]; REFERENCE_ROWS] {
        let mut out = [[0.0; 5]; REFERENCE_ROWS];
        out[row::X] = self.x.to_row();
        out[row::Z] = self.z.to_row();
        out
    }
}

impl QuadReference {
    /// The wire's reference rows (x, y, z, ψ).
    #[inline]
    pub fn rows(&self) -> [[f64; 5]; REFERENCE_ROWS] {
        [self.p[0].to_row(), self.p[1].to_row(), self.p[2].to_row(), self.psi.to_row()]
    }
}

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

/// Plant → controller: the measured state of tick k, what a real sensor gives, and the
/// reference the plant's harness flies.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct Sample {
    /// Header.
    pub header: Header,
    /// The measured state in the slots of [`slot`] (a NaN: no reading this tick).
    pub state: [f64; STATE_SLOTS],
    /// The reference at t = k·h, rows x, y, z, ψ ([`row`]), each the value and its first four
    /// time derivatives (m, m/s, …, m/s⁴; rad, rad/s, …).
    pub reference: [[f64; 5]; REFERENCE_ROWS],
}

impl Sample {
    /// The measured planar state.
    #[inline]
    pub fn state(&self) -> State {
        State::from_slots(&self.state)
    }

    /// The measured quad state.
    #[inline]
    pub fn quad_state(&self) -> QuadState {
        QuadState::from_slots(&self.state)
    }

    /// A sample of a measured state without a reference (STOP samples, benchmarks).
    pub fn of(header: Header, s: &State) -> Self {
        Self::new(header, s, &Reference::default())
    }

    /// A sample of a measured planar state and the reference the plant's harness flies.
    #[inline]
    pub fn new(header: Header, s: &State, r: &Reference) -> Self {
        Self { header, state: s.to_slots(), reference: r.rows() }
    }

    /// A sample of a measured quad state and its reference.
    #[inline]
    pub fn of_quad(header: Header, s: &QuadState, r: &QuadReference) -> Self {
        Self { header, state: s.to_slots(), reference: r.rows() }
    }

    /// The planar reference it carries (rows x and z).
    #[inline]
    pub fn reference(&self) -> Reference {
        Reference { x: Reference1::from_row(&self.reference[row::X]), z: Reference1::from_row(&self.reference[row::Z]) }
    }

    /// The quad's reference it carries (x, y, z, ψ).
    #[inline]
    pub fn quad_reference(&self) -> QuadReference {
        let r = |i: usize| Reference1::from_row(&self.reference[i]);
        QuadReference { p: [r(row::X), r(row::Y), r(row::Z)], psi: r(row::PSI) }
    }
}

/// Vehicle flag: the plant runs at real-time pace (else free pace).
pub const VEHICLE_REALTIME: u32 = 1 << 0;

/// Plant → controller, once at start-up (history 1): the vehicle the controller is flying and the
/// plant's timing, so that it builds its law from the wire, not from a copy of the plant's
/// configuration. Per-axis values are x, y, z; the planar vehicle uses y (the axis normal to its
/// plane) for its one inertia, rotational drag and torque.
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
    /// `KIND_*`: which vehicle, and so what the state slots mean.
    pub kind: u32,
    /// Rotors in use (2 planar, 4 quad): the Command's first `rotors` speeds act.
    pub rotors: u32,
    /// How often a free-pace plant checks the controller is alive, and how long a controller
    /// should wait for a sample before checking the plant (ns).
    pub peer_timeout_ns: u64,
    /// Consecutive deadline misses before the plant's failsafe.
    pub failsafe_after_misses: u64,
    /// Real-time pace: the most ticks the plant runs behind wall time before it skips ticks.
    pub max_lag_ticks: u64,
    /// Mass m (kg).
    pub m: f64,
    /// Gravity g (m/s²).
    pub g: f64,
    /// Arm length L: rotor hub to centre (m).
    pub l: f64,
    /// Inertia about body x, y, z (kg·m²); planar: J in y, 0 elsewhere.
    pub inertia: [f64; 3],
    /// Thrust coefficient C_T (N/(rad/s)²): a rotor at Ω pushes C_T·Ω².
    pub c_t: f64,
    /// Drag-torque coefficient C_Q (N·m/(rad/s)²): a rotor at Ω twists the body by C_Q·Ω² (planar: 0).
    pub c_q: f64,
    /// Linear viscous drag per world axis (N/(m/s)); planar: C_dx, 0, C_dz.
    pub drag: [f64; 3],
    /// Rotational viscous drag per body axis (N·m/(rad/s)); planar: 0, C_dθ, 0.
    pub drag_rot: [f64; 3],
    /// Lowest rotor speed accepted, Ω_idle (rad/s).
    pub omega_min: f64,
    /// Highest rotor speed accepted (rad/s).
    pub omega_max: f64,
    /// Least total thrust, (16) (N).
    pub f_min: f64,
    /// Most total thrust, (16) (N).
    pub f_max: f64,
    /// Motor time constant τ (s) of a first-order lag to the commanded speed; 0: none.
    pub tau_motor: f64,
    /// Each rotor's hub in the body's plane (x forward, y left; m), in motor order.
    pub rotor_pos: [[f64; 2]; MAX_ROTORS],
    /// Each rotor's spin: +1 counter-clockwise seen from above, −1 clockwise (planar: 0).
    pub rotor_spin: [f64; MAX_ROTORS],
    /// Sensor noise variance of each state slot in each sample (SI²).
    pub noise_var: [f64; STATE_SLOTS],
}

/// Controller → plant: rotor speeds as sent to the ESCs, plus telemetry the plant does not act on.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct Command {
    /// Header; `tick` answers the sample of that tick.
    pub header: Header,
    /// Rotor speeds Ω₁… (rad/s) in motor order; the first `VehicleInfo::rotors` act, the rest are 0.
    /// Planar: Ω₁ is the rotor that gives +M.
    pub omega: [f64; MAX_ROTORS],
    /// Telemetry: the computed force F (N).
    pub f: f64,
    /// Telemetry: the computed torques about body x, y, z (N·m); planar: M in y.
    pub torque: [f64; 3],
    /// Telemetry: four of the law's internals (planar AIBC: φ₁, φ₂, z₁, z₂; 0 if none).
    pub aux: [f64; 4],
    /// Telemetry: the reference position the law used (m).
    pub p_d: [f64; 3],
    /// Controller compute time of this command, sample received → command loaned and written (ns).
    pub compute_ns: u64,
}

impl Command {
    /// The planar vehicle's two rotor speeds (Ω₁, Ω₂).
    #[inline]
    pub fn planar_omega(&self) -> [f64; 2] {
        [self.omega[0], self.omega[1]]
    }
}

/// Plant-side truth of tick k, for logs and RMSE; the controller never reads it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct Truth {
    /// Header.
    pub header: Header,
    /// The true state in the slots of [`slot`].
    pub state: [f64; STATE_SLOTS],
    /// Applied force F (N).
    pub f: f64,
    /// Applied torques about body x, y, z (N·m); planar: M in y.
    pub torque: [f64; 3],
    /// Applied rotor speeds (rad/s), motor order.
    pub omega: [f64; MAX_ROTORS],
    /// Ticks so far whose command arrived in time (a monitor's progress counter).
    pub on_time: u64,
    /// Deadline misses so far.
    pub deadline_misses: u64,
}

impl Truth {
    /// The true planar state.
    #[inline]
    pub fn state(&self) -> State {
        State::from_slots(&self.state)
    }

    /// The true quad state.
    #[inline]
    pub fn quad_state(&self) -> QuadState {
        QuadState::from_slots(&self.state)
    }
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

/// `--instance` as the command lines take it: the name if it is valid, else what is allowed.
pub fn parse_instance(s: &str) -> Result<String, String> {
    match valid_instance(s) {
        true => Ok(s.to_string()),
        false => Err("allowed are 1–64 characters of A–Z, a–z, 0–9, _ and -".into()),
    }
}

/// Message sizes of a greeting in words: "Sample 288 B, Command 184 B, Truth 240 B".
pub fn sizes_text(sizes: [u32; 3]) -> String {
    format!("Sample {} B, Command {} B, Truth {} B", sizes[0], sizes[1], sizes[2])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_are_fixed() {
        use std::mem::{offset_of, size_of};
        assert_eq!(size_of::<Header>(), 24);
        // The sizes and offsets of PROTOCOL.md §3.
        assert_eq!(size_of::<Hello>(), 24);
        assert_eq!(offset_of!(Hello, vehicle_size), 20);
        assert_eq!((size_of::<Sample>(), offset_of!(Sample, state), offset_of!(Sample, reference)), (288, 24, 128));
        let c = [
            offset_of!(Command, omega),
            offset_of!(Command, f),
            offset_of!(Command, torque),
            offset_of!(Command, aux),
            offset_of!(Command, p_d),
            offset_of!(Command, compute_ns),
            size_of::<Command>(),
        ];
        assert_eq!(c, [24, 88, 96, 120, 152, 176, 184]);
        let t = [
            offset_of!(Truth, state),
            offset_of!(Truth, f),
            offset_of!(Truth, torque),
            offset_of!(Truth, omega),
            offset_of!(Truth, on_time),
            offset_of!(Truth, deadline_misses),
            size_of::<Truth>(),
        ];
        assert_eq!(t, [24, 128, 136, 160, 224, 232, 240]);
        let v = [
            offset_of!(VehicleInfo, h),
            offset_of!(VehicleInfo, kind),
            offset_of!(VehicleInfo, rotors),
            offset_of!(VehicleInfo, peer_timeout_ns),
            offset_of!(VehicleInfo, failsafe_after_misses),
            offset_of!(VehicleInfo, max_lag_ticks),
            offset_of!(VehicleInfo, m),
            offset_of!(VehicleInfo, g),
            offset_of!(VehicleInfo, l),
            offset_of!(VehicleInfo, inertia),
            offset_of!(VehicleInfo, c_t),
            offset_of!(VehicleInfo, c_q),
            offset_of!(VehicleInfo, drag),
            offset_of!(VehicleInfo, drag_rot),
            offset_of!(VehicleInfo, omega_min),
            offset_of!(VehicleInfo, omega_max),
            offset_of!(VehicleInfo, f_min),
            offset_of!(VehicleInfo, f_max),
            offset_of!(VehicleInfo, tau_motor),
            offset_of!(VehicleInfo, rotor_pos),
            offset_of!(VehicleInfo, rotor_spin),
            offset_of!(VehicleInfo, noise_var),
            size_of::<VehicleInfo>(),
        ];
        assert_eq!(
            v,
            [24, 32, 36, 40, 48, 56, 64, 72, 80, 88, 112, 120, 128, 152, 176, 184, 192, 200, 208, 216, 344, 408, 512]
        );
        assert_eq!(std::mem::align_of::<Command>(), 8);
    }

    #[test]
    fn both_states_travel_bit_for_bit() {
        let s = State { x: 0.1, z: -2.5, theta: 1e-17, xdot: f64::NAN, zdot: 3.0, thetadot: -0.25 };
        let back = State::from_slots(&s.to_slots());
        assert_eq!(format!("{back:?}"), format!("{s:?}"));
        assert_eq!(s.to_slots()[slot::THETADOT], -0.25);
        let q = QuadState { p: [1.0, 2.0, 3.0], v: [4.0, 5.0, 6.0], q: [0.5, 0.5, 0.5, 0.5], w: [7.0, 8.0, 9.0] };
        assert_eq!(QuadState::from_slots(&q.to_slots()), q);
        assert_eq!(q.to_slots()[slot::RATE + 2], 9.0);
        let r1 = |p: f64| Reference1 { p, d1: p + 1.0, d2: p + 2.0, d3: p + 3.0, d4: p + 4.0 };
        let qr = QuadReference { p: [r1(1.0), r1(2.0), r1(3.0)], psi: r1(4.0) };
        let smp = Sample::of_quad(Header::new(1, 0, 2), &q, &qr);
        assert_eq!((smp.quad_state(), smp.quad_reference()), (q, qr));
        let pr = Reference { x: r1(10.0), z: r1(20.0) };
        let smp = Sample::new(Header::new(1, 0, 2), &s, &pr);
        assert_eq!(smp.reference(), pr);
        assert_eq!(smp.reference[row::Y], [0.0; 5]);
    }

    #[test]
    fn names_and_instances() {
        let n = ServiceNames::new("abc");
        assert_eq!(n.sample, "quadstep/abc/sample");
        assert!(valid_instance("run-1_a") && !valid_instance("a/b") && !valid_instance(""));
    }
}
