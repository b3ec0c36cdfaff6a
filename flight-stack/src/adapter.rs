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

use crate::frames::{fdm_packet, rc_packet, servo_motors, FDM_LEN, SERVO_LEN};
use crate::position::{PositionLoop, Sticks, IDLE_STICKS};
use crate::sitl::{Msp, MSP_SET_RAW_RC};

/// Ticks between two stick frames (100 Hz at h = 1 ms).
pub const RC_EVERY: u64 = 10;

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
    /// Stick frames (MSP_SET_RAW_RC) written whole.
    pub sticks_sent: AtomicU64,
    /// Stick frames the line could not take at once (dropped, never queued).
    pub sticks_dropped: AtomicU64,
    /// Stick frames not sent because the last one was not answered yet.
    pub sticks_superseded: AtomicU64,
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
    /// The line's sent and dropped counts before the flight (the arming's idle sticks).
    msp_before: (u64, u64),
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
    ) -> Result<Self, common::ConfigError> {
        let Shared { started, counters, dead } = shared;
        let (msp_sent, msp_dropped) = (msp.sent, msp.dropped);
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
            msp_before: (msp_sent, msp_dropped),
        })
    }

    fn omega(&self, v: f64) -> f64 {
        self.quad.omega_min + v.clamp(0.0, 1.0) * (self.quad.omega_max - self.quad.omega_min)
    }
}

impl QuadController for BetaflightLaw {
    fn update(&mut self, y: &QuadState, r: &QuadReference) -> QuadOutput {
        let c = &self.counters;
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
        if self.tick.is_multiple_of(RC_EVERY) {
            let s = self.position.update(y, r, self.h * RC_EVERY as f64);
            let answered = self.msp.drain();
            self.in_flight = self.in_flight.saturating_sub(answered);
            // One frame in flight at most: while Betaflight has not answered the last one (for up
            // to 100 ms), no other is sent (the next one carries newer sticks), so no queue builds
            // up in its serial task.
            if self.in_flight > 0 && self.tick < self.sent_at + 100 {
                c.sticks_superseded.fetch_add(1, Ordering::Relaxed);
            } else if self.msp.send(MSP_SET_RAW_RC, &sticks_payload(&s)) {
                (self.in_flight, self.sent_at) = (1, self.tick);
            }
            c.sticks_sent.store(self.msp.sent - self.msp_before.0, Ordering::Relaxed);
            c.sticks_dropped.store(self.msp.dropped - self.msp_before.1, Ordering::Relaxed);
        }
        self.tick += 1;
        while let Some(p) = self.link.try_motors() {
            self.motors = servo_motors(&p);
            c.late.fetch_add(1, Ordering::Relaxed);
        }
        let omega = self.motors.map(|v| self.omega(v));
        let thrust: f64 = omega.iter().map(|w| self.quad.c_t * w * w).sum();
        if self.link.send_state(&fdm_packet(y, thrust / self.quad.m)) {
            c.states.fetch_add(1, Ordering::Relaxed);
        }
        match self.link.wait_motors() {
            Some(p) => {
                self.motors = servo_motors(&p);
                c.replies.fetch_add(1, Ordering::Relaxed);
            }
            None => {
                c.no_reply.fetch_add(1, Ordering::Relaxed);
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
/// AUX1 from `arm` (µs), ANGLE on AUX2 and MSP OVERRIDE on AUX3 always on, the sticks centred and
/// the throttle low (MSP OVERRIDE replaces those four).
pub fn receiver(
    udp: UdpSocket,
    to: SocketAddr,
    arm: Arc<AtomicU16>,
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
