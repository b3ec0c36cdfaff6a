//! The laws for the 6-DoF quad (the paper's Remark 2): AIBC-6 ([`aibc`]), built on Taylor jets
//! ([`jet`]), behind [`QuadController`], and the allocation of a wrench to four rotor speeds.
//! Served over the wire by [`QuadResponder`] (protocol v3: the plant's Vehicle says `kind` 2), and
//! flown in-process by `quadstep sim --vehicle quad`.

pub mod aibc;
pub mod cpid;
pub mod jet;

use common::config::{AllocationPolicy, Config};
use common::control::Telemetry;
use common::quad::{Geometry, QuadParams};
use common::wire::{Command, Header, QuadReference, QuadState, Sample, Slots, FLAG_SATURATED, MAX_ROTORS};

use aibc::{Aibc6, Aibc6Config};
use cpid::{Cpid6, Cpid6Config};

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
    /// What the anti-windup allocation gave up ([`allocate_prioritised`]); all 1 otherwise.
    pub kept: Kept,
}

/// What an allocation gave up: the shares of the roll–pitch and of the yaw torque it kept (1: all),
/// and how far it moved the collective thrust from the law's (N; + raised, − lowered).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kept {
    /// Share of (Mx, My) kept.
    pub roll_pitch: f64,
    /// Share of Mz kept.
    pub yaw: f64,
    /// The thrust flown minus the thrust asked (N).
    pub thrust_moved: f64,
}

impl Default for Kept {
    fn default() -> Self {
        Self { roll_pitch: 1.0, yaw: 1.0, thrust_moved: 0.0 }
    }
}

/// The largest s in [0, 1] for which `fits(s)`, given `fits(0)` and that the s that fit form an
/// interval from 0 (bisection to 2⁻⁴⁰: no allocation, a fixed count).
#[inline]
fn largest_fitting(fits: impl Fn(f64) -> bool) -> f64 {
    if fits(1.0) {
        return 1.0;
    }
    let (mut ok, mut bad) = (0.0, 1.0);
    for _ in 0..40 {
        let mid = 0.5 * (ok + bad);
        if fits(mid) {
            ok = mid;
        } else {
            bad = mid;
        }
    }
    ok
}

/// The share of the thrust range the anti-windup allocation keeps free at each end for the
/// attitude: the collective flown stays within [F_min + δ, F_max − δ], δ = 10 % of the range.
pub const THRUST_MARGIN: f64 = 0.1;

/// The anti-windup allocation (`actuator.allocation = "anti_windup"`), thrust first: F as the law
/// asked it, kept within [F_min + δ, F_max − δ] ([`THRUST_MARGIN`]) so that some torque is always
/// left at the ends of the range; then as much of the yaw torque as the rotors give beside
/// (F, Mx, My); if even none fits, no yaw and as much of (Mx, My), along its own direction, as fits
/// beside F. Every speed lies inside its range with no clamp of its own, so the wrench flown is
/// the one allocated: the tilt keeps its axis and the yaw gives way first. Beyond the paper,
/// which clamps each rotor (the per-rotor [`allocate`]).
///
/// Why thrust before attitude, unlike a flight controller's air mode: under the paper's noise
/// AIBC-6's torque demands are mostly noise (no rotor reaches a limit without it). Given the
/// priority, they took the thrust and 18 of 20 seeded flights diverged (`sim --vehicle quad
/// --seeds 10`, measured); thrust first, none did.
pub fn allocate_prioritised(g: &Geometry, p: &QuadParams, wrench: [f64; 4]) -> QuadOutput {
    let (lo, hi) = (p.omega_min * p.omega_min, p.omega_max * p.omega_max);
    if wrench.iter().any(|w| !w.is_finite()) {
        // A law gone wrong: the per-rotor allocation takes NaN as the lowest speed, and counts it;
        // nothing of the wrench was kept.
        return QuadOutput { kept: Kept { roll_pitch: 0.0, yaw: 0.0, thrust_moved: 0.0 }, ..allocate(g, p, wrench) };
    }
    let m = &g.mix;
    let (f_min, f_max) = p.thrust_range();
    let margin = THRUST_MARGIN * (f_max - f_min);
    let f = wrench[0].clamp(f_min + margin, f_max - margin);
    let thrust = [0, 1, 2, 3].map(|i| m[i][0] * f);
    let rp = [0, 1, 2, 3].map(|i| m[i][1] * wrench[1] + m[i][2] * wrench[2]);
    let yaw = [0, 1, 2, 3].map(|i| m[i][3] * wrench[3]);
    let with = |k_rp: f64, k_yaw: f64| [0, 1, 2, 3].map(|i| thrust[i] + k_rp * rp[i] + k_yaw * yaw[i]);
    let fits = |w2: [f64; 4]| w2.iter().all(|&x| x >= lo * (1.0 - 1e-12) && x <= hi * (1.0 + 1e-12));
    let (k_rp, k_yaw) = if fits(with(1.0, 1.0)) {
        (1.0, 1.0)
    } else if fits(with(1.0, 0.0)) {
        (1.0, largest_fitting(|s| fits(with(1.0, s))))
    } else {
        (largest_fitting(|t| fits(with(t, 0.0))), 0.0)
    };
    let omega = with(k_rp, k_yaw).map(|x| x.clamp(lo, hi).sqrt());
    let kept = Kept { roll_pitch: k_rp, yaw: k_yaw, thrust_moved: f - wrench[0] };
    let saturated = k_rp < 1.0 || k_yaw < 1.0 || (f - wrench[0]).abs() > 1e-9 * (1.0 + wrench[0].abs());
    QuadOutput { omega, wrench, saturated, kept }
}

/// The allocation of a policy: the paper's per-rotor clamp, or thrust first (anti-windup).
#[inline]
pub fn allocate_with(policy: AllocationPolicy, g: &Geometry, p: &QuadParams, wrench: [f64; 4]) -> QuadOutput {
    match policy {
        AllocationPolicy::PerRotor => allocate(g, p, wrench),
        AllocationPolicy::AntiWindup => allocate_prioritised(g, p, wrench),
    }
}

/// A law for the quad: one measured state and reference in, rotor speeds out.
pub trait QuadController {
    /// One tick.
    fn update(&mut self, y: &QuadState, r: &QuadReference) -> QuadOutput;
    /// Its name.
    fn name(&self) -> &'static str;
    /// When the plant published the sample the next [`Self::update`] answers (ns on the host's
    /// monotonic clock, `runtime::realtime::now_ns`'s): for a law that measures its own latency
    /// from it. Called just before each update; nothing by default.
    #[inline]
    fn published(&mut self, _stamp_ns: u64) {}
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
    QuadOutput { omega, wrench, saturated, kept: Kept::default() }
}

/// A law of the table by name, `aibc` (AIBC-6) or `cpid` (CPID-6), built from the config: its
/// `[quad]`, the controller's gains, switching, P₃ₓ source and differentiator, and `sim.h`.
/// Refused, naming the field, when the gains fail their checks with this quad. The yaw loop's
/// gains are `[controller.yaw]` (24, 18, 9.5 by default: the altitude loop's).
pub fn law(name: &str, cfg: &Config) -> Result<Box<dyn QuadController>, common::ConfigError> {
    let c = &cfg.controller;
    let quad = cfg.quad;
    Ok(match name {
        "cpid" => Box::new(Cpid6::new(Cpid6Config {
            quad,
            gains: c.cpid.clone(),
            altitude: c.altitude.clone(),
            yaw: c.yaw,
            apd_fc: c.quad_apd_fc,
            h: cfg.sim.h,
            allocation: cfg.actuator.allocation,
        })?),
        _ => {
            let gains = c.aibc.gains();
            let p3 = match c.p3x {
                common::config::P3xSource::Printed => common::paper::P3X_140,
                common::config::P3xSource::Computed => aibc::computed_p3(&quad, &gains)?,
            };
            Box::new(Aibc6::new(Aibc6Config {
                quad,
                gains,
                p3,
                altitude: c.altitude.clone(),
                yaw: c.yaw,
                switching: c.switching,
                boundary_layer: c.boundary_layer,
                h: cfg.sim.h,
                allocation: cfg.actuator.allocation,
            })?)
        }
    })
}

/// The quad's law of the config (`controller.kind`: `aibc` flies AIBC-6, `cpid` CPID-6), built
/// from the config as [`law`] builds it; `ibc` has no 6-DoF form here and is refused by field.
pub fn from_config(cfg: &Config) -> Result<Box<dyn QuadController>, common::ConfigError> {
    of_kind(cfg, cfg.controller.kind)
}

/// The quad's law of `kind` with the config's gains ([`from_config`] for another kind).
pub fn of_kind(
    cfg: &Config,
    kind: common::config::ControllerKind,
) -> Result<Box<dyn QuadController>, common::ConfigError> {
    match kind {
        common::config::ControllerKind::Aibc => law("aibc", cfg),
        common::config::ControllerKind::Cpid => law("cpid", cfg),
        common::config::ControllerKind::Ibc => Err(common::ConfigError::Field {
            field: "controller.kind".into(),
            message: "the quad flies aibc (AIBC-6) or cpid (CPID-6); ibc has no 6-DoF form".into(),
        }),
    }
}

/// A law for the quad answering the wire's samples in the one controller loop
/// (`runtime::controller_loop::run_with`): a dropped-out slot (NaN) is its last reading, as for
/// the planar laws, except a position component whose velocity still reads, which is dead-reckoned
/// from it (trapezoid over the ticks since the last sample); the command carries the four speeds,
/// the wrench asked for and the reference position as telemetry.
pub struct QuadResponder {
    law: Box<dyn QuadController>,
    last: Slots,
    last_tick: Option<u64>,
    h: f64,
}

impl QuadResponder {
    /// A responder for `law`, whose samples come every `h` seconds (the Vehicle's step).
    pub fn new(law: Box<dyn QuadController>, h: f64) -> Self {
        Self { law, last: Slots::default(), last_tick: None, h }
    }

    /// The reading the law flies on: the sample, each dropped-out slot its last value, and a
    /// dropped-out position with a live velocity predicted from it. Deviation from the planar
    /// laws' hold: on a moving reference a held position is an error growing at the speed flown
    /// (0.5 m/s on the helix: 10 cm in 200 ms), which drives AIBC-6 into its rotor limits; a real
    /// flight controller's estimator flies on its velocity the same way.
    #[inline]
    fn reading(&mut self, sample: &Sample) -> QuadState {
        use common::wire::slot::{POS, VEL};
        let tick = sample.header.tick;
        let dt = self.last_tick.map_or(self.h, |k| tick.saturating_sub(k).max(1) as f64 * self.h);
        self.last_tick = Some(tick);
        let prev = self.last;
        let mut y = common::wire::or_last(sample.state, &mut self.last);
        for a in 0..3 {
            if sample.state[POS + a].is_nan() && !sample.state[VEL + a].is_nan() {
                y[POS + a] = prev[POS + a] + 0.5 * (prev[VEL + a] + y[VEL + a]) * dt;
                self.last[POS + a] = y[POS + a];
            }
        }
        QuadState::from_slots(&y)
    }
}

impl runtime::controller_loop::Respond for QuadResponder {
    #[inline]
    fn respond(&mut self, sample: &Sample, received_ns: u64, clock: fn() -> u64) -> (Command, Telemetry) {
        let y = self.reading(sample);
        let r = sample.quad_reference();
        self.law.published(sample.header.stamp_ns);
        let out = self.law.update(&y, &r);
        let now = clock();
        let mut omega = [0.0; MAX_ROTORS];
        omega[..4].copy_from_slice(&out.omega);
        let w = out.wrench;
        let cmd = Command {
            header: Header::new(sample.header.tick, if out.saturated { FLAG_SATURATED } else { 0 }, now),
            omega,
            f: w[0],
            torque: [w[1], w[2], w[3]],
            aux: [0.0; 4],
            p_d: [r.p[0].p, r.p[1].p, r.p[2].p],
            compute_ns: now.saturating_sub(received_ns),
        };
        // The planar telemetry's two slots that mean the same: the force and the pitch torque.
        (cmd, Telemetry { f: w[0], m: w[2], ..Telemetry::default() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::wire::slot::{POS, VEL};

    /// A law that flies nothing and keeps what it was handed (the responder's reading is tested).
    struct Seen(std::rc::Rc<std::cell::Cell<QuadState>>);
    impl QuadController for Seen {
        fn update(&mut self, y: &QuadState, _r: &QuadReference) -> QuadOutput {
            self.0.set(*y);
            QuadOutput::default()
        }
        fn name(&self) -> &'static str {
            "seen"
        }
    }

    #[test]
    fn a_dropped_out_position_is_dead_reckoned_from_its_velocity_and_the_rest_is_held() {
        use runtime::controller_loop::Respond;
        let seen = std::rc::Rc::new(std::cell::Cell::new(QuadState::default()));
        let mut r = QuadResponder::new(Box::new(Seen(seen.clone())), 1e-3);
        let state = QuadState { p: [1.0, 2.0, 3.0], v: [0.5, -1.0, 0.0], ..QuadState::default() };
        let sample = |tick, f: &dyn Fn(&mut Slots)| {
            let mut s = Sample::of_quad(Header::new(tick, 0, 0), &state, &QuadReference::default());
            f(&mut s.state);
            s
        };
        r.respond(&sample(0, &|_| {}), 0, || 0);
        // Tick 1: x and y lost with their velocities reading; z lost with its velocity too.
        let lost = |s: &mut Slots| {
            s[POS] = f64::NAN;
            s[POS + 1] = f64::NAN;
            s[POS + 2] = f64::NAN;
            s[VEL + 2] = f64::NAN;
        };
        r.respond(&sample(1, &lost), 0, || 0);
        let y = seen.get();
        assert_eq!(y.p, [1.0 + 0.5e-3, 2.0 - 1e-3, 3.0], "x, y predicted; z held (no velocity)");
        assert_eq!(y.v[2], 0.0, "a lost velocity is held");
        // Tick 4 after a gap of three ticks (two samples never came): three steps of prediction.
        r.respond(&sample(4, &lost), 0, || 0);
        let y = seen.get();
        assert!((y.p[0] - (1.0 + 4.0 * 0.5e-3)).abs() < 1e-12 && (y.p[1] - (2.0 - 4e-3)).abs() < 1e-12, "{:?}", y.p);
        // The fix comes back: the reading is the sample's own again.
        r.respond(&sample(5, &|_| {}), 0, || 0);
        assert_eq!(seen.get().p, state.p);
    }

    #[test]
    fn the_yaw_gains_of_the_config_are_the_laws() {
        let hover = common::quad::QuadTrajectory::Hover { p: [0.0, 0.0, 1.0], psi: 0.2 };
        let y = QuadState { p: [0.0, 0.0, 1.0], ..QuadState::default() };
        let mz = |kind: &str, kp: f64| {
            let cfg = common::Config::load(
                None,
                &["sim.vehicle=quad".into(), "noise.enabled=false".into(), format!("controller.yaw.kp={kp}")],
            )
            .unwrap();
            law(kind, &cfg).unwrap().update(&y, &hover.at(0.0)).wrench[3]
        };
        for kind in ["aibc", "cpid"] {
            let (a, b) = (mz(kind, 24.0), mz(kind, 48.0));
            // ψ below ψ_d: a positive yaw torque, twice the proportional part with twice k_pψ.
            assert!(a > 0.0 && b > a * 1.5, "{kind}: {a} then {b}");
        }
    }

    #[test]
    fn the_thrust_first_allocation_gives_up_yaw_first_then_keeps_the_tilt_axis() {
        let p = QuadParams::default();
        let g = Geometry::new(&p).unwrap();
        let (lo, hi) = (p.omega_min, p.omega_max);
        let hover = p.m * p.g;
        let flown = |o: &QuadOutput| g.wrench(&o.omega);
        let close = |a: [f64; 4], b: [f64; 4]| a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-9 * (1.0 + y.abs()));
        // A wrench the rotors give is flown as it is, by both allocations.
        let w = [hover, 0.01, -0.02, 0.001];
        let (a, b) = (allocate(&g, &p, w), allocate_prioritised(&g, &p, w));
        assert!(close(flown(&b), w) && a.omega == b.omega && !b.saturated, "{b:?}");
        // Too much yaw: the yaw gives way, F, Mx, My flown exactly, a rotor at its limit.
        let w = [hover, 0.05, 0.0, 0.2];
        let o = allocate_prioritised(&g, &p, w);
        let f = flown(&o);
        assert!(o.kept.roll_pitch == 1.0 && o.kept.yaw > 0.0 && o.kept.yaw < 1.0, "{:?}", o.kept);
        assert!(close(f, [w[0], w[1], w[2], o.kept.yaw * w[3]]), "{f:?}");
        // A rotor at a limit (in Ω², where the allocation works: to its bisection's 2⁻⁴⁰).
        let at_limit = |x: f64| (x * x - hi * hi).abs() < 1e-6 * hi * hi || (x * x - lo * lo).abs() < 1e-6 * hi * hi;
        assert!(o.omega.iter().all(|&x| x >= lo && x <= hi) && o.omega.iter().any(|&x| at_limit(x)), "{:?}", o.omega);
        // The per-rotor clamp of the same wrench flies another F and tilts another way.
        let pr = flown(&allocate(&g, &p, w));
        assert!((pr[0] - w[0]).abs() > 1e-3 || (pr[1] - w[1]).abs() > 1e-3, "{pr:?}");
        // Too much tilt: no yaw, the tilt scaled along its own direction, F exact.
        let w = [hover, 2.0, -1.0, 0.05];
        let o = allocate_prioritised(&g, &p, w);
        let f = flown(&o);
        let t = o.kept.roll_pitch;
        assert!(o.kept.yaw == 0.0 && t > 0.0 && t < 1.0, "{:?}", o.kept);
        assert!(close(f, [w[0], t * w[1], t * w[2], 0.0]), "{f:?} vs t = {t}");
        // At the top of the thrust range the collective gives way by the margin, so the tilt
        // keeps some authority; the move is reported for the conditional integration.
        let (_, f_max) = p.thrust_range();
        let o = allocate_prioritised(&g, &p, [f_max, 0.5, 0.0, 0.0]);
        assert!(o.kept.thrust_moved < -0.09 * f_max && o.kept.roll_pitch > 0.0 && o.saturated, "{:?}", o.kept);
        assert!(flown(&o)[1] > 0.0, "{:?}", flown(&o));
        // NaN is taken as the per-rotor allocation takes it: the lowest speed, counted.
        let o = allocate_prioritised(&g, &p, [f64::NAN, 0.0, 0.0, 0.0]);
        assert!(o.saturated && o.omega.iter().all(|&x| x == lo) && o.kept.roll_pitch == 0.0);
    }

    #[test]
    fn under_anti_windup_aibc6_holds_its_yaw_integral_while_the_yaw_gives_way() {
        let mk = |policy| aibc::Aibc6::new(aibc::Aibc6Config { allocation: policy, ..aibc::Aibc6Config::default() });
        // A yaw error of 3 rad at hover: more yaw torque than the rotors give beside the thrust.
        let r = common::quad::QuadTrajectory::Hover { p: [0.0, 0.0, 1.0], psi: 3.0 }.at(0.0);
        let y = QuadState { p: [0.0, 0.0, 1.0], ..QuadState::default() };
        let (mut paper, mut aw) = (mk(AllocationPolicy::PerRotor).unwrap(), mk(AllocationPolicy::AntiWindup).unwrap());
        let mut gave_way = 0;
        for _ in 0..100 {
            paper.update(&y, &r);
            gave_way += usize::from(aw.update(&y, &r).kept.yaw < 1.0);
        }
        assert!(gave_way > 90, "{gave_way}");
        let (ip, ia) = (paper.integrals().psi, aw.integrals().psi);
        assert!(ip < -0.25, "the paper's ∫e_ψ winds up: {ip}");
        assert_eq!(ia, 0.0, "held from its first step");
    }

    #[test]
    fn under_anti_windup_aibc6_holds_its_altitude_integral_against_the_thrust_clamp() {
        let mk = |policy| {
            let mut c = aibc::Aibc6Config { allocation: policy, ..aibc::Aibc6Config::default() };
            c.quad.omega_max = 700.0; // a thrust-to-weight of 1.27: the climb below saturates
            aibc::Aibc6::new(c).unwrap()
        };
        // Far below a hover point: F wants more than F_max, tick after tick.
        let r = common::quad::QuadTrajectory::Hover { p: [0.0, 0.0, 1.0], psi: 0.0 }.at(0.0);
        let y = QuadState { p: [0.0, 0.0, 0.5], ..QuadState::default() };
        let (mut paper, mut aw) = (mk(AllocationPolicy::PerRotor), mk(AllocationPolicy::AntiWindup));
        for _ in 0..200 {
            paper.update(&y, &r);
            aw.update(&y, &r);
        }
        let (ip, ia) = (paper.integrals().p[2], aw.integrals().p[2]);
        // The paper's integral winds up over the 0.2 s (−0.5 m × 0.2 s ≈ −0.1 m·s); the held one
        // never moves: tick 0 only records its error, and from tick 1 on the clamp is known.
        assert!(ip < -0.09, "{ip}");
        assert_eq!(ia, 0.0);
    }
}
