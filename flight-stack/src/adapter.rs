//! The adapter: to quadstep, a controller written with the Rust SDK ([`ctrl_proc::serve_quad`]);
//! to Betaflight, a simulator and a companion computer.
//!
//! Each Sample becomes an `fdm_packet` ([`crate::frames`]); Betaflight's next PID loop answers
//! with a `servo_packet`, whose motor outputs become the Command's rotor speeds through the
//! calibration Ω = Ω_min + v·(Ω_max − Ω_min). Every 10th tick (100 Hz, the rate of Betaflight's
//! serial task) the position loop ([`crate::position`]) sends ANGLE-mode sticks with
//! `MSP_SET_RAW_RC` over MSP, where MSP OVERRIDE takes roll, pitch, throttle and yaw from it; the
//! arming, ANGLE and override switches come from the SITL's RC port as from a receiver, and stay
//! off MSP.

use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, AtomicU16, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::quad::{Geometry, QuadParams};
use common::wire::{QuadReference, QuadState};
use ctrl_proc::quad::{Kept, QuadController, QuadOutput};

use runtime::histogram::LatencyHistogram;

use crate::frames::{fdm_packet, rc_packet, servo_motors, FDM_LEN, SERVO_LEN};
use crate::position::{PositionLoop, Setpoint, Sticks, IDLE_STICKS};
use crate::sitl::{Msp, MSP_SET_RAW_RC, MSP_STATUS};

/// Ticks between two stick frames (100 Hz at h = 1 ms).
pub const RC_EVERY: u64 = 10;

/// Ticks between two MSP_STATUS requests in flight (2 Hz), half-way between two stick frames: each
/// takes one of the 100 Hz serial task's turns from the sticks (`msp_serial.c` serves "one command
/// at a time"). Three 10 s hovers each, interleaved: at 10 Hz z RMSE 10.0-10.7 mm against 8.3-8.5 mm
/// without; at 2 Hz 4.2-13.2 mm (median 8.8) against 7.3-8.8 mm (median 7.7).
pub const STATUS_EVERY: u64 = 500;

/// A switch channel's value with the switch off and on (µs).
pub const SWITCH_OFF: u16 = 1000;
/// See [`SWITCH_OFF`].
pub const SWITCH_ON: u16 = 2000;

/// The landing: the reference on the ground (below this height, m, and slower than
/// [`LAND_SPEED`]) and the reading's average below [`TOUCHDOWN_Z`] for [`SETTLE_TICKS`] ticks
/// with the throttle low, then the arming switch goes off.
pub const LAND_Z: f64 = 0.02;
/// See [`LAND_Z`] (m/s).
pub const LAND_SPEED: f64 = 0.05;
/// See [`LAND_Z`]: the averaged height reading (m) taken as on the ground.
pub const TOUCHDOWN_Z: f64 = 0.05;
/// See [`LAND_Z`].
pub const SETTLE_TICKS: u64 = 500;
/// The averaged height (m) above which the quad counts as having flown (the landing logic waits
/// for it, so a mission's start on the ground is no landing).
pub const AIRBORNE_Z: f64 = 0.3;
/// Time constant of the averaged height reading (s): the paper's noise on z (σ ≈ 3 cm) averaged
/// to a few millimetres.
pub const Z_AVERAGE_S: f64 = 0.1;

/// A flight event's tick; `u64::MAX` until it happens.
#[derive(Debug)]
pub struct EventTick(AtomicU64);

impl Default for EventTick {
    fn default() -> Self {
        Self(AtomicU64::new(u64::MAX))
    }
}

impl EventTick {
    /// Keeps the first tick it is set to.
    pub fn set(&self, tick: u64) {
        let _ = self.0.compare_exchange(u64::MAX, tick, Ordering::AcqRel, Ordering::Acquire);
    }

    /// The tick, if it happened.
    pub fn get(&self) -> Option<u64> {
        Some(self.0.load(Ordering::Acquire)).filter(|&t| t != u64::MAX)
    }
}

/// The flight's events, as the adapter did or Betaflight said them (its MSP_STATUS answers).
#[derive(Debug, Default)]
pub struct Events {
    /// The landing began: the reference on the ground and the quad down on it; throttle low.
    pub touchdown: EventTick,
    /// The adapter turned the arming switch off after the landing.
    pub disarm_switched: EventTick,
    /// The receiver's link was lost (the FAILSAFE switch, the receiver's failsafe flag).
    pub rc_lost: EventTick,
    /// Betaflight's MSP_STATUS first said its failsafe runs.
    pub bf_failsafe: EventTick,
    /// Betaflight's MSP_STATUS first said it is disarmed, in flight.
    pub bf_disarmed: EventTick,
}

/// One row of `setpoints.csv`: what the position loop asked at a tick (100 Hz).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SetpointRow {
    /// The tick.
    pub tick: u64,
    /// What was asked.
    pub sp: Setpoint,
    /// The sticks sent for it (µs: roll, pitch, throttle, yaw), or not sent (superseded).
    pub sticks: Sticks,
    /// Whether the frame went out.
    pub sent: bool,
}

/// What the law hands back when it is dropped (after the flight, off the tick path): the flight
/// stack's latency and the set-points.
pub struct LawReport {
    /// Sample published (the plant's stamp) → Betaflight's motor packet received, per answered tick.
    pub flight_stack: LatencyHistogram,
    /// Every set-point row.
    pub setpoints: Vec<SetpointRow>,
}

/// What the adapter counted, shared with the process that reports it (atomics: the tick path
/// only adds).
#[derive(Debug, Default)]
pub struct Counters {
    /// State packets sent in the flight.
    pub states: AtomicU64,
    /// Motor packets that answered a state packet within the wait.
    pub replies: AtomicU64,
    /// State packets whose answer did not come within the wait (the last motors were kept).
    pub no_reply: AtomicU64,
    /// Motor packets that came late, found waiting at the next tick (taken as the newest).
    pub late: AtomicU64,
    /// Stick frames (MSP_SET_RAW_RC) written (whole, or begun with the rest sent next).
    pub sticks_sent: AtomicU64,
    /// Stick frames the line could not take at once (dropped, never queued).
    pub sticks_dropped: AtomicU64,
    /// Stick frames the line took only in part at first (their rest went before any other byte).
    pub sticks_partial: AtomicU64,
    /// Stick frames not sent because the last one was not answered yet.
    pub sticks_superseded: AtomicU64,
    /// MSP_STATUS answers read in flight.
    pub statuses: AtomicU64,
    /// Betaflight's PID loop period as its MSP_STATUS answers in flight said it (µs): the
    /// smallest, the largest and the last (0 before the first answer).
    pub pid_cycle_us_min: AtomicU64,
    /// See [`Counters::pid_cycle_us_min`].
    pub pid_cycle_us_max: AtomicU64,
    /// See [`Counters::pid_cycle_us_min`].
    pub pid_cycle_us_last: AtomicU64,
}

/// What the law shares with its process.
#[derive(Debug, Clone, Default)]
pub struct Shared {
    /// Set at the first tick: the pre-flight feeder stops.
    pub started: Arc<AtomicBool>,
    /// What the law counts.
    pub counters: Arc<Counters>,
    /// Set when the firmware's process is gone.
    pub dead: Arc<AtomicBool>,
    /// The receiver's arming switch (µs).
    pub arm: Arc<AtomicU16>,
    /// The receiver's FAILSAFE switch (µs): on, the receiver says its link is lost.
    pub failsafe_switch: Arc<AtomicU16>,
    /// The flight's events.
    pub events: Arc<Events>,
}

/// The motor packets' socket and where state packets go.
pub struct Link {
    /// Bound to the SITL's motor port; state packets leave from it.
    pub udp: UdpSocket,
    /// The SITL's state port.
    pub fdm_to: SocketAddr,
}

impl Link {
    /// Sends a state packet.
    pub fn send_state(&self, pkt: &[u8; FDM_LEN]) -> bool {
        self.udp.send_to(pkt, self.fdm_to).is_ok()
    }

    /// One motor packet if one waits (never blocks).
    pub fn try_motors(&self) -> Option<[u8; SERVO_LEN]> {
        let mut buf = [0u8; 64];
        // SAFETY: a valid descriptor and a buffer of its length.
        let n = unsafe { libc::recv(self.udp.as_raw_fd(), buf.as_mut_ptr().cast(), buf.len(), libc::MSG_DONTWAIT) };
        (n == SERVO_LEN as isize).then(|| {
            let mut p = [0u8; SERVO_LEN];
            p.copy_from_slice(&buf[..SERVO_LEN]);
            p
        })
    }

    /// One motor packet, waiting up to the socket's read time-out.
    pub fn wait_motors(&self) -> Option<[u8; SERVO_LEN]> {
        let mut buf = [0u8; 64];
        match self.udp.recv(&mut buf) {
            Ok(SERVO_LEN) => {
                let mut p = [0u8; SERVO_LEN];
                p.copy_from_slice(&buf[..SERVO_LEN]);
                Some(p)
            }
            _ => None,
        }
    }
}

/// The law the SDK runs: a tick is one state packet out and one motor packet back.
pub struct BetaflightLaw {
    link: Link,
    msp: Msp,
    position: PositionLoop,
    quad: QuadParams,
    geometry: Geometry,
    motors: [f64; 4],
    tick: u64,
    h: f64,
    started: Arc<AtomicBool>,
    counters: Arc<Counters>,
    /// Set when the firmware's process is gone: from then on no command is valid.
    dead: Arc<AtomicBool>,
    /// Stick frames sent and not answered yet (0 or 1).
    in_flight: u64,
    /// The tick the last stick frame went at.
    sent_at: u64,
    arm: Arc<AtomicU16>,
    failsafe_switch: Arc<AtomicU16>,
    events: Arc<Events>,
    /// The tick at which the receiver's link is lost, if the flight asks it.
    rc_lost_at: Option<u64>,
    /// MSP_STATUS's FAILSAFE bit (from MSP_BOXIDS), if the mode is active.
    failsafe_bit: Option<u32>,
    /// The last MSP_STATUS answer seen (its count).
    statuses_seen: u64,
    /// The averaged height reading (m), whether the quad has flown, since when it is down.
    z_avg: f64,
    airborne: bool,
    down_since: Option<u64>,
    /// The plant's stamp of the sample being answered (ns).
    stamp: u64,
    flight_stack: LatencyHistogram,
    setpoints: Vec<SetpointRow>,
    /// Where the report goes when the law is dropped.
    report: Option<std::sync::mpsc::SyncSender<LawReport>>,
}

/// What the law is told beyond its links: the flight's ticks, when to lose the receiver's link,
/// MSP_STATUS's FAILSAFE bit, and where its report goes.
pub struct LawOptions {
    /// Ticks of the flight (room for the set-points).
    pub ticks: u64,
    /// The tick at which the receiver's link is lost (`--rc-lost-at`), if any.
    pub rc_lost_at: Option<u64>,
    /// MSP_STATUS's FAILSAFE bit.
    pub failsafe_bit: Option<u32>,
    /// Where the report goes when the law is dropped.
    pub report: std::sync::mpsc::SyncSender<LawReport>,
}

impl BetaflightLaw {
    /// The law over `link` and `msp` for `quad` at step `h`, sharing `shared` with its process.
    pub fn new(
        link: Link,
        msp: Msp,
        position: PositionLoop,
        quad: QuadParams,
        h: f64,
        shared: Shared,
        opts: LawOptions,
    ) -> Result<Self, common::ConfigError> {
        let Shared { started, counters, dead, arm, failsafe_switch, events } = shared;
        let mut setpoints = Vec::with_capacity((opts.ticks / RC_EVERY + 16) as usize);
        runtime::realtime::prefault(&mut setpoints);
        Ok(Self {
            link,
            msp,
            position,
            geometry: Geometry::new(&quad)?,
            quad,
            motors: [0.0; 4],
            tick: 0,
            h,
            started,
            counters,
            dead,
            in_flight: 0,
            sent_at: 0,
            arm,
            failsafe_switch,
            events,
            rc_lost_at: opts.rc_lost_at,
            failsafe_bit: opts.failsafe_bit,
            statuses_seen: 0,
            z_avg: 0.0,
            airborne: false,
            down_since: None,
            stamp: 0,
            flight_stack: LatencyHistogram::new(),
            setpoints,
            report: Some(opts.report),
        })
    }

    /// The landing and the receiver's faults at this tick; whether the throttle is held low.
    fn mission(&mut self, y: &QuadState, r: &QuadReference) -> bool {
        let k = self.h / Z_AVERAGE_S;
        self.z_avg = if self.tick == 0 { y.p[2] } else { self.z_avg + k * (y.p[2] - self.z_avg) };
        self.airborne |= self.z_avg > AIRBORNE_Z;
        if self.rc_lost_at == Some(self.tick) {
            self.failsafe_switch.store(SWITCH_ON, Ordering::Release);
            self.events.rc_lost.set(self.tick);
        }
        let landing = self.airborne && r.p[2].p < LAND_Z && r.p[2].d1.abs() < LAND_SPEED && self.z_avg < TOUCHDOWN_Z;
        let settled = matches!(self.down_since, Some(t) if landing && self.tick >= t + SETTLE_TICKS);
        if landing && self.down_since.is_none() {
            self.down_since = Some(self.tick);
            self.events.touchdown.set(self.tick);
        } else if settled && self.arm.swap(SWITCH_OFF, Ordering::AcqRel) != SWITCH_OFF {
            self.events.disarm_switched.set(self.tick);
        }
        self.down_since.is_some()
    }

    /// What the last MSP_STATUS answer says: Betaflight's failsafe, its disarming.
    fn status(&mut self) {
        if self.msp.statuses == self.statuses_seen {
            return;
        }
        self.statuses_seen = self.msp.statuses;
        self.counters.statuses.store(self.msp.statuses, Ordering::Relaxed);
        if let Some(st) = self.msp.status {
            let cycle = u64::from(st.cycle_time_us);
            let c = &self.counters;
            if c.pid_cycle_us_last.swap(cycle, Ordering::Relaxed) == 0 {
                c.pid_cycle_us_min.store(cycle, Ordering::Relaxed);
            }
            c.pid_cycle_us_min.fetch_min(cycle, Ordering::Relaxed);
            c.pid_cycle_us_max.fetch_max(cycle, Ordering::Relaxed);
            if self.failsafe_bit.is_some_and(|b| st.mode_flags & b != 0) {
                self.events.bf_failsafe.set(self.tick);
            }
            if !st.armed {
                self.events.bf_disarmed.set(self.tick);
            }
        }
    }

    fn omega(&self, v: f64) -> f64 {
        self.quad.omega_min + v.clamp(0.0, 1.0) * (self.quad.omega_max - self.quad.omega_min)
    }
}

impl QuadController for BetaflightLaw {
    fn update(&mut self, y: &QuadState, r: &QuadReference) -> QuadOutput {
        if self.dead.load(Ordering::Acquire) {
            // No flight stack, no motor command: NaN speeds, which the plant refuses, so it
            // counts misses and enters its failsafe as for any controller that stops answering.
            let nan = [f64::NAN; 4];
            return QuadOutput { omega: nan, wrench: nan, saturated: false, kept: Kept::default() };
        }
        if self.tick == 0 {
            self.started.store(true, Ordering::Release);
            // What the pre-flight feeder's packets were answered with.
            while let Some(p) = self.link.try_motors() {
                self.motors = servo_motors(&p);
            }
        }
        // The rest of a frame the line took in part goes out first, not 10 ms later.
        self.msp.flush();
        let low = self.mission(y, r);
        if self.tick % STATUS_EVERY == RC_EVERY / 2 {
            // A stick frame's answer read here counts as read: the next frame may go.
            self.in_flight = self.in_flight.saturating_sub(self.msp.drain());
            self.status();
            let _ = self.msp.send(MSP_STATUS, &[]);
        }
        if !self.tick.is_multiple_of(RC_EVERY) {
            self.position.observe(y);
        } else {
            let mut s = self.position.update(y, r, self.h * RC_EVERY as f64);
            if low {
                // Down on the ground: level sticks, the throttle low, until the arming switch goes off.
                s = IDLE_STICKS;
            }
            let answered = self.msp.drain();
            self.status();
            self.in_flight = self.in_flight.saturating_sub(answered);
            // One frame in flight at most: while Betaflight has not answered the last one (for up
            // to 100 ms), no other is sent (the next one carries newer sticks), so no queue builds
            // up in its serial task.
            let mut sent = false;
            if self.in_flight > 0 && self.tick < self.sent_at + 100 {
                self.counters.sticks_superseded.fetch_add(1, Ordering::Relaxed);
            } else {
                let partial = self.msp.partial;
                if self.msp.send(MSP_SET_RAW_RC, &sticks_payload(&s)) {
                    (self.in_flight, self.sent_at, sent) = (1, self.tick, true);
                    self.counters.sticks_sent.fetch_add(1, Ordering::Relaxed);
                    self.counters.sticks_partial.fetch_add(self.msp.partial - partial, Ordering::Relaxed);
                } else {
                    self.counters.sticks_dropped.fetch_add(1, Ordering::Relaxed);
                }
            }
            if self.setpoints.len() < self.setpoints.capacity() {
                self.setpoints.push(SetpointRow { tick: self.tick, sp: self.position.last(), sticks: s, sent });
            }
        }
        self.tick += 1;
        while let Some(p) = self.link.try_motors() {
            self.motors = servo_motors(&p);
            self.counters.late.fetch_add(1, Ordering::Relaxed);
        }
        let omega = self.motors.map(|v| self.omega(v));
        let thrust: f64 = omega.iter().map(|w| self.quad.c_t * w * w).sum();
        if self.link.send_state(&fdm_packet(y, thrust / self.quad.m)) {
            self.counters.states.fetch_add(1, Ordering::Relaxed);
        }
        match self.link.wait_motors() {
            Some(p) => {
                self.flight_stack.record(runtime::realtime::now_ns().saturating_sub(self.stamp));
                self.motors = servo_motors(&p);
                self.counters.replies.fetch_add(1, Ordering::Relaxed);
            }
            None => {
                self.counters.no_reply.fetch_add(1, Ordering::Relaxed);
            }
        }
        let omega = self.motors.map(|v| self.omega(v));
        let b = &self.geometry.b;
        let w2 = omega.map(|w| w * w);
        let wrench = [0, 1, 2, 3].map(|k| (0..4).map(|i| b[k][i] * w2[i]).sum());
        QuadOutput { omega, wrench, saturated: false, kept: Kept::default() }
    }

    fn name(&self) -> &'static str {
        "betaflight"
    }

    #[inline]
    fn published(&mut self, stamp_ns: u64) {
        self.stamp = stamp_ns;
    }
}

impl Drop for BetaflightLaw {
    /// Hands the latency and the set-points to the process (after the flight).
    fn drop(&mut self) {
        if let Some(tx) = self.report.take() {
            let _ = tx.send(LawReport {
                flight_stack: std::mem::take(&mut self.flight_stack),
                setpoints: std::mem::take(&mut self.setpoints),
            });
        }
    }
}

/// `MSP_SET_RAW_RC`'s payload: the four sticks, u16 little-endian.
pub fn sticks_payload(s: &Sticks) -> [u8; 8] {
    let mut p = [0u8; 8];
    for (i, v) in s.iter().enumerate() {
        p[2 * i..2 * i + 2].copy_from_slice(&v.to_le_bytes());
    }
    p
}

/// The receiver: RC packets at 50 Hz to the SITL's RC port until `stop`, the arming switch on
/// AUX1 from `arm` (µs), ANGLE on AUX2 and MSP OVERRIDE on AUX3 always on, FAILSAFE on AUX4 from
/// `failsafe` (the receiver's link-lost flag, as an SBUS receiver's failsafe bit), the sticks
/// centred and the throttle low (MSP OVERRIDE replaces those four).
pub fn receiver(
    udp: UdpSocket,
    to: SocketAddr,
    arm: Arc<AtomicU16>,
    failsafe: Arc<AtomicU16>,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let mut sent = 0;
        while !stop.load(Ordering::Acquire) {
            let mut ch = [1500u16; 16];
            ch[2] = 1000;
            ch[4] = arm.load(Ordering::Acquire);
            ch[5] = 2000;
            ch[6] = 2000;
            ch[7] = failsafe.load(Ordering::Acquire);
            if udp.send_to(&rc_packet(&ch), to).is_ok() {
                sent += 1;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        sent
    })
}

/// Feeds level, resting state packets at 1 kHz (a quad on the ground, as the SITL needs to boot,
/// calibrate and arm) until `stop`; the motor packets are left for the law to drain.
pub fn feeder(
    udp: UdpSocket,
    to: SocketAddr,
    at: QuadState,
    g: f64,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let (mut sent, start) = (0u64, Instant::now());
        let pkt = fdm_packet(&at, g);
        while !stop.load(Ordering::Acquire) {
            if udp.send_to(&pkt, to).is_ok() {
                sent += 1;
            }
            let due = start + Duration::from_micros(1000 * (sent + 1));
            std::thread::sleep(due.saturating_duration_since(Instant::now()));
        }
        sent
    })
}

/// Sends idle sticks over MSP (so that MSP OVERRIDE holds level sticks and a low throttle while
/// arming).
pub fn idle_sticks(msp: &mut Msp) {
    let _ = msp.send(MSP_SET_RAW_RC, &sticks_payload(&IDLE_STICKS));
    let _ = msp.drain();
}
