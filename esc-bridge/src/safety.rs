//! The safety layer between the controller's rotor speeds and the wire:
//! arming (motor-stop frames for a set time before the first throttle), the
//! throttle rate limit, and disarm (motor stop, latched). Throttle leaves only
//! through [`Safety::output`], which gives [`Motor::Stop`] unless armed, so no
//! throttle frame can go out while arming or disarmed.

use serde::{Deserialize, Serialize};

use crate::encoding::{Encoder, Motor, FRAMED_MOTORS, MAX_FRAME, MOTORS};
use crate::serial::ByteSink;

/// Where the safety state machine is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Sending motor stop until the arming time is over.
    Arming,
    /// Throttle allowed.
    Armed,
    /// Motor stop until the bridge exits (latched).
    Disarmed,
}

impl Phase {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Arming => "arming",
            Self::Armed => "armed",
            Self::Disarmed => "disarmed",
        }
    }
}

/// Why the bridge disarmed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DisarmReason {
    /// `failsafe.after_misses` consecutive deadline misses.
    Failsafe,
    /// The controller's node is dead or gone.
    DeadController,
    /// The controller said it stops.
    ControllerStopped,
    /// SIGINT or SIGTERM.
    Signal,
    /// iceoryx2 failed mid-run.
    TransportFailed,
    /// Free pace: every answer of the controller was refused for `lockstep.startup_timeout_ms`.
    CommandsRejected,
    /// The line failed (a write or read error, or the flight controller closed the connection).
    LineFailed,
    /// The flight controller stopped answering for `esc.msp.timeout_ms`.
    DeviceSilent,
    /// The run is over (all ticks, or the replay ran out).
    Exit,
}

/// Arming, rate limit and disarm.
#[derive(Debug, Clone, PartialEq)]
pub struct Safety {
    phase: Phase,
    arm_left: u64,
    max_step: f64,
    last: [f64; MOTORS],
    /// Motors the vehicle has (2 planar, 4 quad); the others are always at motor stop.
    rotors: usize,
}

impl Safety {
    /// Arms after `arm_frames` motor-stop frames; throttle moves at most `max_step` per frame;
    /// motors `rotors` + 1 … [`MOTORS`] are never given throttle.
    pub fn new(arm_frames: u64, max_step: f64, rotors: usize) -> Self {
        let phase = if arm_frames == 0 { Phase::Armed } else { Phase::Arming };
        Self { phase, arm_left: arm_frames, max_step, last: [0.0; MOTORS], rotors: rotors.min(MOTORS) }
    }

    /// The phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// One arming frame: motor stop; arms once the arming frames are done.
    #[inline]
    pub fn arming_frame(&mut self) -> [Motor; MOTORS] {
        if self.phase == Phase::Arming {
            self.arm_left = self.arm_left.saturating_sub(1);
            if self.arm_left == 0 {
                self.phase = Phase::Armed;
            }
        }
        [Motor::Stop; MOTORS]
    }

    /// The motor commands of one frame for target throttles: rate-limited when armed, stop otherwise.
    #[inline]
    pub fn output(&mut self, target: [f64; MOTORS]) -> [Motor; MOTORS] {
        if self.phase != Phase::Armed {
            return [Motor::Stop; MOTORS];
        }
        let mut out = [Motor::Stop; MOTORS];
        for i in 0..self.rotors {
            let t = if target[i].is_nan() { 0.0 } else { target[i].clamp(0.0, 1.0) };
            // The step starts from 0 (motor stop) at the first armed frame: a soft start.
            let v = t.clamp(self.last[i] - self.max_step, self.last[i] + self.max_step);
            self.last[i] = v;
            out[i] = Motor::Throttle(v);
        }
        out
    }

    /// Disarms for good: every later frame is motor stop.
    pub fn disarm(&mut self) {
        self.phase = Phase::Disarmed;
        self.last = [0.0; MOTORS];
    }
}

/// The ESC line: an encoder and a sink, with a preallocated frame buffer.
///
/// Dropping it (early return, error, panic unwinding) sends `stop_frames` motor-stop frames.
pub struct EscWriter<S: ByteSink> {
    enc: Box<dyn Encoder>,
    sink: S,
    buf: [u8; MAX_FRAME],
    stop_frames: u32,
    stopped: bool,
    /// Frames written.
    pub frames: u64,
    /// Bytes written.
    pub bytes: u64,
}

impl<S: ByteSink> EscWriter<S> {
    /// A writer of `enc` frames to `sink`; `stop_frames` on disarm and drop.
    pub fn new(enc: Box<dyn Encoder>, sink: S, stop_frames: u32) -> Self {
        Self { enc, sink, buf: [0; MAX_FRAME], stop_frames, stopped: false, frames: 0, bytes: 0 }
    }

    /// The encoder.
    pub fn encoder(&self) -> &dyn Encoder {
        &*self.enc
    }

    /// Encodes and writes one frame of motors 1 and 2 (the framings carry [`FRAMED_MOTORS`]);
    /// returns the protocol values sent, motors 3 and 4 at motor stop. Allocation-free.
    #[inline]
    pub fn send(&mut self, m: [Motor; MOTORS]) -> std::io::Result<[u32; MOTORS]> {
        let framed = [self.enc.value(m[0]), self.enc.value(m[1])];
        let n = self.enc.encode(framed, &mut self.buf);
        self.sink.write_frame(&self.buf[..n])?;
        self.frames += 1;
        self.bytes += n as u64;
        let stop = self.enc.value(Motor::Stop);
        let mut values = [stop; MOTORS];
        values[..FRAMED_MOTORS].copy_from_slice(&framed);
        Ok(values)
    }

    /// Writes the motor-stop frames, each after `pace` (called with the frame index), then drains the line.
    pub fn stop(&mut self, mut pace: impl FnMut(u32)) -> std::io::Result<()> {
        self.stopped = true;
        for i in 0..self.stop_frames {
            pace(i);
            self.send([Motor::Stop; MOTORS])?;
        }
        self.sink.drain()
    }

    /// The sink (tests).
    pub fn sink(&self) -> &S {
        &self.sink
    }
}

impl<S: ByteSink> Drop for EscWriter<S> {
    fn drop(&mut self) {
        if !self.stopped {
            let _ = self.stop(|_| {});
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encoding::{decode_stream, Protocol};

    #[test]
    fn arming_precedes_throttle_and_the_rate_limit_holds() {
        let mut s = Safety::new(3, 0.1, 2);
        let nan = f64::NAN;
        assert_eq!(s.output([0.5, 0.5, nan, nan]), [Motor::Stop; 4], "no throttle before arming");
        for _ in 0..3 {
            assert_eq!(s.phase(), Phase::Arming);
            assert_eq!(s.arming_frame(), [Motor::Stop; 4]);
        }
        assert_eq!(s.phase(), Phase::Armed);
        let a = s.output([0.5, 0.05, 1.0, 1.0]);
        assert_eq!(a, [Motor::Throttle(0.1), Motor::Throttle(0.05), Motor::Stop, Motor::Stop], "two rotors: 3, 4 stop");
        let b = s.output([0.5, 0.0, nan, nan]);
        assert!(matches!(b[0], Motor::Throttle(v) if (v - 0.2).abs() < 1e-12));
        let mut last = 0.2;
        for _ in 0..10 {
            if let [Motor::Throttle(v), ..] = s.output([0.0, 1.0, nan, nan]) {
                assert!((last - v) <= 0.1 + 1e-12);
                last = v;
            }
        }
        assert_eq!(last, 0.0);
        s.disarm();
        assert_eq!(s.output([1.0; 4]), [Motor::Stop; 4]);
        assert_eq!(s.arming_frame(), [Motor::Stop; 4]);
        assert_eq!(s.phase(), Phase::Disarmed, "disarm is latched");
        assert_eq!(Safety::new(2, 1.0, 2).output([nan, 2.0, nan, nan]), [Motor::Stop; 4]);
        // The quad's four motors each get their own rate-limited throttle.
        let mut q = Safety::new(0, 0.1, 4);
        assert_eq!(q.output([0.05, 0.5, 0.0, 1.0]), [0.05, 0.1, 0.0, 0.1].map(Motor::Throttle));
    }

    struct Shared(std::rc::Rc<std::cell::RefCell<Vec<u8>>>);
    impl ByteSink for Shared {
        fn write_frame(&mut self, bytes: &[u8]) -> std::io::Result<()> {
            self.0.borrow_mut().extend_from_slice(bytes);
            Ok(())
        }
    }

    #[test]
    fn dropping_the_writer_sends_motor_stop_frames() {
        let dec = Protocol::Dshot300.encoder(false);
        let buf = std::rc::Rc::new(std::cell::RefCell::new(Vec::new()));
        let mut w = EscWriter::new(Protocol::Dshot300.encoder(false), Shared(buf.clone()), 4);
        let values = w.send([Motor::Throttle(1.0), Motor::Throttle(0.0), Motor::Stop, Motor::Stop]).unwrap();
        assert_eq!(values, [2047, 48, 0, 0]);
        drop(w);
        let frames = decode_stream(&*dec, &buf.borrow()).unwrap();
        assert_eq!(frames, vec![[2047, 48], [0, 0], [0, 0], [0, 0], [0, 0]]);
        // An explicit stop is not repeated on drop.
        let buf = std::rc::Rc::new(std::cell::RefCell::new(Vec::new()));
        let mut w = EscWriter::new(Protocol::Dshot300.encoder(false), Shared(buf.clone()), 2);
        w.stop(|_| {}).unwrap();
        drop(w);
        assert_eq!(decode_stream(&*dec, &buf.borrow()).unwrap().len(), 2);
    }
}
