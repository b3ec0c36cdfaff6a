//! Wire contract v2 (PROTOCOL.md): the messages both processes (and any ESC bridge) exchange.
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
/// Header flag (truth): a scenario's fault was active this tick (`common::faults`).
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

    /// A sample of a measured state without a reference (STOP samples, benchmarks).
    pub fn of(header: Header, s: &crate::State) -> Self {
        Self::new(header, s, &crate::Reference::default())
    }

    /// A sample of a measured state and the reference the plant's harness flies.
    #[inline]
    pub fn new(header: Header, s: &crate::State, r: &crate::Reference) -> Self {
        let d = |a: &crate::prefilter::Reference1| [a.p, a.d1, a.d2, a.d3, a.d4];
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
    pub fn reference(&self) -> crate::Reference {
        let d = |a: &[f64; 5]| crate::prefilter::Reference1 { p: a[0], d1: a[1], d2: a[2], d3: a[3], d4: a[4] };
        crate::Reference { x: d(&self.x_ref), z: d(&self.z_ref) }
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

impl VehicleInfo {
    /// The description of the vehicle a config flies.
    pub fn from_config(cfg: &crate::Config) -> Self {
        let p = &cfg.plant;
        let act = crate::Actuator::new(p);
        let realtime = cfg.lockstep.pace == crate::config::Pace::Realtime;
        let n = &cfg.noise;
        let (vt, va) = if n.enabled { (n.var_translation, n.var_attitude) } else { (0.0, 0.0) };
        Self {
            version: PROTOCOL_VERSION,
            flags: if realtime { VEHICLE_REALTIME } else { 0 },
            ticks: cfg.sim.ticks(),
            budget_ns: if realtime { cfg.lockstep.budget_us * 1000 } else { 0 },
            h: cfg.sim.h,
            m: p.m,
            l: p.l,
            j: p.j,
            c_t: p.c_t,
            g: p.g,
            c_dx: p.c_dx,
            c_dz: p.c_dz,
            c_dtheta: p.c_dtheta,
            omega_min: act.omega_min,
            omega_max: act.omega_max,
            f_min: act.f_min,
            f_max: act.f_max,
            noise_var: [vt, vt, va, vt, vt, va],
        }
    }

    /// `cfg` with what the wire says of the vehicle, the step, the pace and the budget (the
    /// controller's own gains, waits and real-time set-up stay its own). Every value is then
    /// checked as the plant's config would be, so garbage on the wire is refused by field.
    pub fn apply_to(&self, cfg: &crate::Config) -> Result<crate::Config, crate::ConfigError> {
        let mut c = cfg.clone();
        c.plant.m = self.m;
        c.plant.l = self.l;
        c.plant.j = self.j;
        c.plant.c_t = self.c_t;
        c.plant.g = self.g;
        c.plant.c_dx = self.c_dx;
        c.plant.c_dz = self.c_dz;
        c.plant.c_dtheta = self.c_dtheta;
        c.plant.omega_idle = self.omega_min;
        c.plant.omega_max = Some(self.omega_max);
        c.sim.h = self.h;
        if self.ticks > 0 {
            c.sim.duration = (self.ticks - 1) as f64 * self.h;
        }
        c.noise.enabled = self.noise_var.iter().any(|&v| v != 0.0);
        c.noise.var_translation = self.noise_var[0];
        c.noise.var_attitude = self.noise_var[2];
        if self.flags & VEHICLE_REALTIME != 0 {
            c.lockstep.pace = crate::config::Pace::Realtime;
            c.lockstep.budget_us = self.budget_ns / 1000;
        } else {
            c.lockstep.pace = crate::config::Pace::Free;
        }
        c.validate()?;
        Ok(c)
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
    fn the_reference_travels_bit_for_bit() {
        let traj = crate::Trajectory::from_config(&crate::Config::default().trajectory);
        let r = traj.at(1.234);
        let s = Sample::new(Header::new(7, 0, 1), &crate::State::default(), &r);
        assert_eq!(s.reference(), r);
        assert_eq!(s.x_ref[4], r.x.d4);
    }

    #[test]
    fn the_vehicle_description_gives_back_the_plants_config() {
        let mut cfg = crate::Config::default();
        cfg.plant.m = 0.7;
        cfg.lockstep.pace = crate::config::Pace::Free;
        cfg.noise.var_attitude = 2e-5;
        let v = VehicleInfo::from_config(&cfg);
        // A controller with the defaults learns the plant's vehicle from the wire.
        let got = v.apply_to(&crate::Config::default()).unwrap();
        assert_eq!(got.plant.m, 0.7);
        assert_eq!(got.noise, cfg.noise);
        assert_eq!(got.lockstep.pace, crate::config::Pace::Free);
        assert_eq!(got.sim.ticks(), cfg.sim.ticks());
        assert_eq!(crate::Actuator::new(&got.plant), crate::Actuator::new(&cfg.plant));
        // Garbage on the wire is refused by field, never flown.
        let bad = VehicleInfo { m: f64::NAN, ..v };
        let e = bad.apply_to(&crate::Config::default()).unwrap_err();
        assert!(e.to_string().contains("plant.m"), "{e}");
    }

    #[test]
    fn names_and_instances() {
        let n = ServiceNames::new("abc");
        assert_eq!(n.sample, "quadstep/abc/sample");
        assert!(valid_instance("run-1_a") && !valid_instance("a/b") && !valid_instance(""));
    }
}
