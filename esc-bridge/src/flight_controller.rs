//! MSP with a flight controller is request and answer, and this module keeps it so.
//!
//! Betaflight (and every MSP flight controller) handles MSP in a scheduler task of
//! about 100 Hz, not at the 1 kHz of the loop: `MSP_SET_MOTOR` frames written faster
//! than it answers overflow its receive buffer and are lost without a word (measured
//! against Betaflight 4.6 SITL: 177 of 2000 answered at 1 kHz). So [`MspLine`]:
//! - reads and parses every answer ([`crate::msp::MspParser`]: v1 and v2, checksums
//!   checked, garbage between frames skipped and counted);
//! - keeps at most `esc.msp.window` requests outstanding; while the flight
//!   controller has not answered, the newest motor values wait in one slot and replace
//!   the ones waiting there (counted as superseded), so the motors always get the
//!   latest speeds and nothing piles up on the line;
//! - counts a frame as applied only when it is acknowledged (`$M>`/`$X>` 214), and a
//!   refusal (`$M!`/`$X!`) as refused; no answer at all for `esc.msp.timeout_ms` is a
//!   silent flight controller: the bridge disarms as for a dead line;
//! - MSP answers carry no sequence number, only their command, and come in the order of
//!   the requests. A request unanswered for `esc.msp.retry_ms` is given up: it leaves the
//!   window but keeps its place in the queue, and the next request is a barrier of
//!   another command (an `MSP_MOTOR` read) with nothing else written until its answer:
//!   a late answer before the barrier's belongs to the oldest given-up request (counted
//!   acknowledged, late), and the given-up requests still unanswered when the barrier's
//!   answer comes were lost (counted unanswered). With a window of 1 (the default) an answer
//!   is so never credited to the wrong frame. With a larger window, a request lost inside the
//!   window (not late: never answered) shifts the credit of the next answer of its command
//!   onto it, until the barrier: the totals stay right, a frame's `acked` and round trip may not;
//! - interleaves an `MSP_MOTOR` read every `esc.msp.readback_every` acknowledgements:
//!   what the firmware drives, compared with what it acknowledged (equal; lagging = an
//!   earlier frame acknowledged within `timeout_ms`, the firmware's mixer has not written the
//!   newer ones yet; off = 0, the firmware does not drive that motor (yet: its mixer has not
//!   run since boot); unacknowledged = a frame written whose answer never came whole (the
//!   board took it); differs = none of them: the board is armed, or something else drives
//!   the motors);
//! - knows what the device drives ([`MspLine::device`]): the latest acknowledged or
//!   read-back values, which is what a simulated vehicle then flies on.
//!
//! The line is looked at once per tick (and while arming or stopping), without waiting:
//! an acknowledgement's round trip is measured from the write to the tick that finds
//! it, so it has the tick's resolution (an upper bound by less than h).
//!
//! Nothing here allocates after [`MspLine::new`]: the in-flight requests are a fixed
//! ring, the receive and send buffers are arrays, the histogram is preallocated.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::encoding::MOTORS;
use crate::msp::{self, Direction, MspParser, MspVersion, MAX_REQUEST, MSP_MOTOR, MSP_MOTOR_TELEMETRY, MSP_SET_MOTOR};
use crate::serial::ByteSink;
use runtime::histogram::{LatencyHistogram, Percentiles};

/// Most requests that may be outstanding at once.
pub const MAX_WINDOW: usize = 8;
/// Bytes read from the line per read call.
const RX_CHUNK: usize = 1024;
/// Read calls per look at the line: a peer that never stops sending (a spewing line) costs a
/// tick at most this many chunks; the rest waits for the next tick.
const RX_CHUNKS_PER_POLL: usize = 4;
/// Acknowledged frames remembered for the read-back comparison.
const ACK_HISTORY: usize = 64;

/// How the bridge talks MSP (from `[esc.msp]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MspSettings {
    /// MSP v1 or v2 framing.
    pub version: MspVersion,
    /// Requests outstanding at most, [1, MAX_WINDOW].
    pub window: usize,
    /// No answer for this long: the flight controller is silent (ns).
    pub timeout_ns: u64,
    /// A request unanswered this long is given up (ns).
    pub retry_ns: u64,
    /// An `MSP_MOTOR` read every this many acknowledgements (0: never).
    pub readback_every: u32,
    /// The board reports rotor speeds (bidirectional DShot telemetry): every other read is an
    /// `MSP_MOTOR_TELEMETRY`.
    pub telemetry: bool,
}

/// What the flight controller did with the bridge's requests (`esc.json`'s `msp`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct MspCounts {
    /// Motor values offered to the line (arming, ticks, the final stop): each is written or
    /// superseded.
    pub offered: u64,
    /// `MSP_SET_MOTOR` frames written.
    pub set_motor_sent: u64,
    /// Of those, acknowledged: taken by the flight controller.
    pub acknowledged: u64,
    /// Of those, refused (`$M!`/`$X!`).
    pub refused: u64,
    /// Of those, never answered (lost, found by a barrier, or outstanding at the end).
    pub unanswered: u64,
    /// Of the acknowledged, those answered after `esc.msp.retry_ms` (given up, then answered late).
    pub late: u64,
    /// Motor values that waited for a free window slot and were replaced by newer ones, never written.
    pub superseded: u64,
    /// `MSP_MOTOR` reads written.
    pub readbacks_sent: u64,
    /// `MSP_MOTOR` answers.
    pub readbacks: u64,
    /// Read-backs equal to the latest acknowledged frame.
    pub readback_equal: u64,
    /// Read-backs equal to an earlier frame acknowledged within `timeout_ms` (the firmware had
    /// not yet written the newer ones to its motors).
    pub readback_lagging: u64,
    /// `MSP_MOTOR_TELEMETRY` reads written (a board that reports rpm).
    pub telemetry_sent: u64,
    /// `MSP_MOTOR_TELEMETRY` answers.
    pub telemetry_reads: u64,
    /// Read-backs equal to a frame written within `timeout_ms` whose acknowledgement never came
    /// (lost or corrupted on the way back): the board took it all the same.
    pub readback_unacknowledged: u64,
    /// Read-backs of 0: the firmware's motor output is off (Betaflight answers 0 for a motor it
    /// does not drive, and its motors read 0 until its mixer first ran, just after boot).
    pub readback_off: u64,
    /// Read-backs equal to none of those: the firmware drives something else.
    pub readback_differs: u64,
    /// The first read-back that differed: what the firmware drove, and the latest acknowledged values.
    pub first_difference: Option<([u16; MOTORS], Option<[u16; MOTORS]>)>,
    /// Answers to nothing outstanding (or to another command than the next one).
    pub unexpected_answers: u64,
    /// Bytes between frames that belong to no frame.
    pub garbage_bytes: u64,
    /// Frames whose checksum failed.
    pub bad_checksums: u64,
    /// Frames too long to keep, skipped.
    pub oversize: u64,
}

/// Frame indices of the `MSP_SET_MOTOR` acknowledged in one look at the line (at most a window's).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Acked {
    len: u8,
    frames: [u64; RING],
}

impl Acked {
    /// Adds one (a look at the line answers at most the queue: [`RING`] requests).
    pub fn push(&mut self, frame: u64) {
        if (self.len as usize) < RING {
            self.frames[self.len as usize] = frame;
            self.len += 1;
        }
    }
    /// The frames, in the order acknowledged.
    pub fn iter(&self) -> impl Iterator<Item = u64> + '_ {
        self.frames[..self.len as usize].iter().copied()
    }
    /// The last one acknowledged.
    pub fn last(&self) -> Option<u64> {
        self.iter().last()
    }
    /// None acknowledged.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// What one look at the line (or one offer) did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LineEvents {
    /// The last `MSP_SET_MOTOR` written (its frame index on the line).
    pub wrote: Option<u64>,
    /// The `MSP_SET_MOTOR` acknowledged (their frame indices).
    pub acked: Acked,
    /// The motor values read back (the vehicle's motors; the others at motor stop).
    pub readback: Option<[u16; MOTORS]>,
    /// Rotor speeds the board reported (the vehicle's motors, rpm; `None` for a motor whose
    /// telemetry is invalid, or that the vehicle does not have).
    pub rpm: Option<[Option<u32>; MOTORS]>,
}

impl LineEvents {
    /// Both: the later write and read-back win, the acknowledgements add up.
    pub fn merge(self, later: LineEvents) -> LineEvents {
        let mut acked = self.acked;
        for f in later.acked.iter() {
            acked.push(f);
        }
        LineEvents {
            wrote: later.wrote.or(self.wrote),
            acked,
            readback: later.readback.or(self.readback),
            rpm: later.rpm.or(self.rpm),
        }
    }
}

/// Why the line to the flight controller failed.
#[derive(Debug, thiserror::Error)]
pub enum MspFailure {
    /// The board answers, but did not acknowledge the final motor stop.
    #[error("the flight controller answered but did not acknowledge the motor stop in {tries} tries")]
    StopNotTaken {
        /// Sends of the stop values.
        tries: u32,
    },
    /// Requests outstanding and no answer for `esc.msp.timeout_ms`.
    #[error("the flight controller stopped answering: no MSP answer for {ms} ms (esc.msp.timeout_ms)")]
    Silent {
        /// The time-out (ms).
        ms: u64,
    },
    /// Writing or reading the line failed (or the peer closed it).
    #[error("{}", describe(.0))]
    Line(#[from] std::io::Error),
}

/// The words for a line's error: the line's own errors carry a kind only (they are made on the
/// tick, where nothing allocates), so they are said here.
fn describe(e: &std::io::Error) -> String {
    use std::io::ErrorKind as K;
    match e.kind() {
        K::UnexpectedEof => "the peer closed the connection".into(),
        K::TimedOut => {
            format!("the device took nothing for {} s (a write time-out)", crate::serial::WRITE_TIMEOUT.as_secs())
        }
        K::WriteZero => "the device took no byte".into(),
        _ => e.to_string(),
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct InFlight {
    cmd: u16,
    frame: u64,
    values: [u16; MOTORS],
    sent_ns: u64,
    /// Out of the window after `retry_ms`, still in the queue (a late answer is its).
    given_up: bool,
}

/// Requests in the queue at most: a window of them given up, and as many in the window.
const RING: usize = 2 * MAX_WINDOW + 1;

/// Motor values with a time each, the newest [`ACK_HISTORY`], for the read-back comparison.
#[derive(Debug, Clone, Copy)]
struct History {
    items: [([u16; MOTORS], u64); ACK_HISTORY],
    len: usize,
    next: usize,
}

impl Default for History {
    fn default() -> Self {
        Self { items: [([0; MOTORS], 0); ACK_HISTORY], len: 0, next: 0 }
    }
}

impl History {
    fn push(&mut self, v: [u16; MOTORS], t: u64) {
        self.items[self.next] = (v, t);
        self.next = (self.next + 1) % ACK_HISTORY;
        self.len = (self.len + 1).min(ACK_HISTORY);
    }
    /// Whether `v` is among them, no older than `within` ns at `now`.
    fn has(&self, v: [u16; MOTORS], now: u64, within: u64) -> bool {
        self.items[..self.len].iter().any(|(x, t)| *x == v && now.saturating_sub(*t) <= within)
    }
}

/// Times the final motor stop is sent when the board answers but its acknowledgement is lost.
pub const STOP_TRIES: u32 = 3;

/// How the final motor stop went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopOutcome {
    /// The board acknowledged the stop values.
    Acknowledged,
    /// The board answered, but no acknowledgement of the stop values came whole, in `tries` sends.
    NotAcknowledged {
        /// Sends of the stop values.
        tries: u32,
    },
    /// The board stopped answering (for `timeout_ms`).
    Silent,
}

/// The MSP line to a flight controller: flow control, answers, read-back.
pub struct MspLine<S: ByteSink> {
    sink: S,
    parser: MspParser,
    set: MspSettings,
    /// The value of a stopped (or unused) motor: the bottom of the throttle range.
    stop_value: u16,
    /// Motors the vehicle has (2 planar, 4 quad): the others are written and read as motor stop.
    rotors: usize,
    tx: [u8; MAX_REQUEST],
    rx: [u8; RX_CHUNK],
    ring: [InFlight; RING],
    head: usize,
    /// Requests in the queue (in the window or given up).
    len: usize,
    /// Requests in the window (not given up).
    active: usize,
    /// A request was given up: the next is a barrier, and nothing else until its answer.
    resync: bool,
    pending: Option<[u16; MOTORS]>,
    unanswered_since: Option<u64>,
    acks_since_readback: u32,
    acked_values: Option<[u16; MOTORS]>,
    /// Acknowledged values with the time of their acknowledgement, a ring, for the read-back
    /// comparison (the firmware's mixer writes the motors later than it acknowledges, by time:
    /// a starved firmware lags by many frames).
    ack_history: History,
    /// Written values with the time of their write (a read-back may show a frame whose
    /// acknowledgement was lost: the board took it, the answer never came whole).
    write_history: History,
    device: Option<[u16; MOTORS]>,
    /// What the flight controller did with the requests.
    pub counts: MspCounts,
    /// `MSP_SET_MOTOR` written → its acknowledgement seen (ns).
    pub ack_rtt: LatencyHistogram,
    /// Requests written (`MSP_SET_MOTOR` and `MSP_MOTOR`).
    pub frames: u64,
    /// Bytes written.
    pub bytes: u64,
    stopped: bool,
}

impl<S: ByteSink> MspLine<S> {
    /// A line over `sink` for a vehicle of `rotors` motors; `stop_value` is motor stop (and the
    /// value of the motors beyond them, up to 8).
    pub fn new(sink: S, set: MspSettings, stop_value: u16, rotors: usize) -> Self {
        Self {
            sink,
            parser: MspParser::new(),
            set,
            stop_value,
            rotors: rotors.min(MOTORS),
            tx: [0; MAX_REQUEST],
            rx: [0; RX_CHUNK],
            ring: [InFlight::default(); RING],
            head: 0,
            len: 0,
            active: 0,
            resync: false,
            pending: None,
            unanswered_since: None,
            acks_since_readback: 0,
            acked_values: None,
            ack_history: History::default(),
            write_history: History::default(),
            device: None,
            counts: MspCounts::default(),
            ack_rtt: LatencyHistogram::new(),
            frames: 0,
            bytes: 0,
            stopped: false,
        }
    }

    /// The settings.
    pub fn settings(&self) -> &MspSettings {
        &self.set
    }

    /// What the firmware drives on the vehicle's motors (the others: motor stop), as far as it
    /// has said: the latest
    /// acknowledged or read-back values; `None` before its first answer.
    pub fn device(&self) -> Option<[u16; MOTORS]> {
        self.device
    }

    /// Requests in the window: written, not answered, not given up.
    pub fn outstanding(&self) -> usize {
        self.active
    }

    /// Whether motor values wait for a free slot.
    pub fn has_pending(&self) -> bool {
        self.pending.is_some()
    }

    /// The line (tests).
    pub fn sink(&self) -> &S {
        &self.sink
    }

    /// Offers this tick's motor values: written at once if the window has room, else
    /// waiting in the slot (replacing, and counting as superseded, what waited there).
    #[inline]
    pub fn offer(&mut self, values: [u16; MOTORS], now_ns: u64) -> Result<LineEvents, MspFailure> {
        self.counts.offered += 1;
        if self.pending.replace(values).is_some() {
            self.counts.superseded += 1;
        }
        self.fill(now_ns)
    }

    /// Writes what waits if the window has room (a tick that offers nothing new).
    #[inline]
    pub fn flush(&mut self, now_ns: u64) -> Result<LineEvents, MspFailure> {
        self.fill(now_ns)
    }

    /// Reads and handles every answer that has arrived and gives up requests older than
    /// `retry_ms` (writing nothing: [`MspLine::offer`] or [`MspLine::flush`] next); an
    /// error when the line failed or the flight controller has been silent for `timeout_ms`.
    #[inline]
    pub fn poll(&mut self, now_ns: u64) -> Result<LineEvents, MspFailure> {
        let mut ev = LineEvents::default();
        let mut chunks = 0;
        loop {
            let n = self.sink.read_available(&mut self.rx)?;
            if n == 0 {
                break;
            }
            for i in 0..n {
                let b = self.rx[i];
                let got = self.parser.push(b).map(|f| {
                    let answer = f.direction == Direction::Answer;
                    let motors = if f.cmd == MSP_MOTOR && answer { msp::parse_motor(f.payload) } else { None };
                    let rotors = self.rotors;
                    let rpm = if f.cmd == MSP_MOTOR_TELEMETRY && answer {
                        msp::parse_motor_telemetry(f.payload).map(|t| {
                            // 10000 (100.00 %) invalid: no telemetry from that motor.
                            std::array::from_fn(|i| {
                                (i < rotors && i < t.count as usize && t.invalid_pct[i] < 10_000).then_some(t.rpm[i])
                            })
                        })
                    } else {
                        None
                    };
                    (f.direction, f.cmd, motors, rpm)
                });
                if let Some((dir, cmd, motors, rpm)) = got {
                    if cmd == MSP_MOTOR_TELEMETRY && dir == Direction::Answer {
                        self.telemetry_answer(rpm, now_ns, &mut ev);
                    } else {
                        self.answer(dir, cmd, motors, now_ns, &mut ev);
                    }
                }
            }
            self.counts.garbage_bytes = self.parser.garbage_bytes;
            self.counts.bad_checksums = self.parser.bad_checksums;
            self.counts.oversize = self.parser.oversize;
            chunks += 1;
            if n < self.rx.len() || chunks == RX_CHUNKS_PER_POLL {
                break;
            }
        }
        // Give up requests that were not answered in time: out of the window, kept in the queue.
        for i in 0..self.len {
            let f = &mut self.ring[(self.head + i) % RING];
            if !f.given_up && now_ns.saturating_sub(f.sent_ns) > self.set.retry_ns {
                f.given_up = true;
                self.active -= 1;
                self.resync = true;
            }
        }
        if let Some(t) = self.unanswered_since {
            if now_ns.saturating_sub(t) > self.set.timeout_ns {
                // The line is given up: whatever is in the queue was never answered.
                while self.len > 0 {
                    self.pop_unanswered();
                }
                return Err(MspFailure::Silent { ms: self.set.timeout_ns / 1_000_000 });
            }
        }
        Ok(ev)
    }

    /// Writes what the window has room for: a due read-back first, then the waiting values.
    fn fill(&mut self, now_ns: u64) -> Result<LineEvents, MspFailure> {
        let mut ev = LineEvents::default();
        while self.active < self.set.window && self.len < RING {
            if self.resync {
                // A barrier after a give-up, and nothing else until it is answered.
                if !self.in_flight(MSP_MOTOR) {
                    self.write(MSP_MOTOR, [0; MOTORS], now_ns)?;
                    self.counts.readbacks_sent += 1;
                }
                break;
            }
            let readback_due = self.set.readback_every > 0
                && self.acks_since_readback >= self.set.readback_every
                && !self.in_flight(MSP_MOTOR)
                && !self.in_flight(MSP_MOTOR_TELEMETRY);
            if readback_due {
                self.acks_since_readback = 0;
                // A board that reports rpm: motor values and rotor speeds read in turn.
                if self.set.telemetry && self.counts.telemetry_sent < self.counts.readbacks_sent {
                    self.write(MSP_MOTOR_TELEMETRY, [0; MOTORS], now_ns)?;
                    self.counts.telemetry_sent += 1;
                } else {
                    self.write(MSP_MOTOR, [0; MOTORS], now_ns)?;
                    self.counts.readbacks_sent += 1;
                }
            } else if let Some(v) = self.pending.take() {
                ev.wrote = Some(self.write(MSP_SET_MOTOR, v, now_ns)?);
                self.counts.set_motor_sent += 1;
            } else {
                break;
            }
        }
        Ok(ev)
    }

    /// Whether a request of `cmd` is in the window.
    fn in_flight(&self, cmd: u16) -> bool {
        (0..self.len).any(|i| {
            let f = &self.ring[(self.head + i) % RING];
            f.cmd == cmd && !f.given_up
        })
    }

    /// Writes one request; returns its frame index.
    fn write(&mut self, cmd: u16, values: [u16; MOTORS], now_ns: u64) -> Result<u64, MspFailure> {
        let n = if cmd == MSP_SET_MOTOR {
            let mut all = [self.stop_value; 8];
            all[..MOTORS].copy_from_slice(&values);
            let payload = msp::set_motor_payload(&all);
            msp::encode_request(self.set.version, cmd, &payload, &mut self.tx)
        } else {
            msp::encode_request(self.set.version, cmd, &[], &mut self.tx)
        }
        .map_err(|e| MspFailure::Line(std::io::Error::other(e)))?;
        self.sink.write_frame(&self.tx[..n])?;
        let frame = self.frames;
        self.frames += 1;
        self.bytes += n as u64;
        if cmd == MSP_SET_MOTOR {
            self.write_history.push(values, now_ns);
        }
        let slot = (self.head + self.len) % RING;
        self.ring[slot] = InFlight { cmd, frame, values, sent_ns: now_ns, given_up: false };
        self.len += 1;
        self.active += 1;
        self.unanswered_since.get_or_insert(now_ns);
        Ok(frame)
    }

    /// Takes the oldest request off the queue.
    fn pop(&mut self) -> InFlight {
        let f = self.ring[self.head];
        self.head = (self.head + 1) % RING;
        self.len -= 1;
        if !f.given_up {
            self.active -= 1;
        }
        f
    }

    /// Takes the oldest request off the queue as never answered.
    fn pop_unanswered(&mut self) {
        if self.pop().cmd == MSP_SET_MOTOR {
            self.counts.unanswered += 1;
        }
    }

    /// An `MSP_MOTOR_TELEMETRY` answer: matched as any answer, its rotor speeds told.
    fn telemetry_answer(&mut self, rpm: Option<[Option<u32>; MOTORS]>, now_ns: u64, ev: &mut LineEvents) {
        let before = self.counts.unexpected_answers;
        self.answer(Direction::Answer, MSP_MOTOR_TELEMETRY, None, now_ns, ev);
        if self.counts.unexpected_answers == before {
            self.counts.telemetry_reads += 1;
            ev.rpm = rpm;
        }
    }

    /// One answer (or error answer) from the flight controller, matched to the oldest
    /// outstanding request of its command; the older ones before it were lost.
    fn answer(&mut self, dir: Direction, cmd: u16, motors: Option<[u16; 8]>, now_ns: u64, ev: &mut LineEvents) {
        let found = (0..self.len).find(|&i| self.ring[(self.head + i) % RING].cmd == cmd);
        let (Some(pos), false) = (found, dir == Direction::Request) else {
            self.counts.unexpected_answers += 1;
            return;
        };
        // Answers come in the order of the requests: the ones before this were lost.
        for _ in 0..pos {
            self.pop_unanswered();
        }
        let f = self.pop();
        self.unanswered_since = if self.active == 0 { None } else { Some(now_ns) };
        if cmd == MSP_MOTOR && !(0..self.len).any(|i| self.ring[(self.head + i) % RING].given_up) {
            self.resync = false;
        }
        match (cmd, dir) {
            (MSP_SET_MOTOR, Direction::Answer) => {
                self.counts.acknowledged += 1;
                self.counts.late += f.given_up as u64;
                self.ack_rtt.record(now_ns.saturating_sub(f.sent_ns));
                self.ack_history.push(f.values, now_ns);
                self.acked_values = Some(f.values);
                self.device = Some(f.values);
                self.acks_since_readback += 1;
                ev.acked.push(f.frame);
            }
            (MSP_SET_MOTOR, _) => self.counts.refused += 1,
            (MSP_MOTOR_TELEMETRY, Direction::Answer) => {}
            (MSP_MOTOR, Direction::Answer) => {
                let Some(m) = motors else {
                    self.counts.unexpected_answers += 1;
                    return;
                };
                self.counts.readbacks += 1;
                // The vehicle's motors as read; the ones beyond them are ours to keep at motor
                // stop, whatever a board without them reads there (0 on a two-motor mixer).
                let got: [u16; MOTORS] = std::array::from_fn(|i| if i < self.rotors { m[i] } else { self.stop_value });
                if got[..self.rotors].contains(&0) {
                    self.counts.readback_off += 1;
                } else if Some(got) == self.acked_values {
                    self.counts.readback_equal += 1;
                } else if self.ack_history.has(got, now_ns, self.set.timeout_ns) {
                    self.counts.readback_lagging += 1;
                } else if self.write_history.has(got, now_ns, self.set.timeout_ns) {
                    self.counts.readback_unacknowledged += 1;
                } else {
                    self.counts.readback_differs += 1;
                    self.counts.first_difference.get_or_insert((got, self.acked_values));
                }
                self.device = Some(got);
                ev.readback = Some(got);
            }
            _ => self.counts.unexpected_answers += 1,
        }
    }

    /// Waits (not on the tick: arming, stopping) until nothing is outstanding or waiting, up
    /// to `timeout_ms`; true when the flight controller answered everything. `seen` is told
    /// what each look at the line did (acknowledgements, writes of what waited).
    pub fn settle(&mut self, now: impl Fn() -> u64, mut seen: impl FnMut(LineEvents)) -> Result<bool, MspFailure> {
        let t0 = now();
        loop {
            let ev = match self.poll(now()) {
                Ok(ev) => ev,
                Err(MspFailure::Silent { .. }) => return Ok(false),
                Err(e) => return Err(e),
            };
            seen(ev.merge(self.flush(now())?));
            if self.active == 0 && self.pending.is_none() && !self.resync {
                return Ok(true);
            }
            if now().saturating_sub(t0) > self.set.timeout_ns {
                return Ok(false);
            }
            self.sink.wait_readable(Duration::from_millis(1))?;
        }
    }

    /// Motor stop: what waits is replaced by stop values, which are written and waited for (up
    /// to `timeout_ms`); a board that answers everything but whose acknowledgement of them was
    /// lost (a corrupted answer) is sent them again, [`STOP_TRIES`] times in all. `seen` is told
    /// what each look at the line did, the write of the stop values first.
    pub fn stop(&mut self, now: impl Fn() -> u64, seen: impl FnMut(LineEvents)) -> Result<StopOutcome, MspFailure> {
        let stop = [self.stop_value; MOTORS];
        let mut seen = seen;
        let mut outcome = StopOutcome::NotAcknowledged { tries: STOP_TRIES };
        for _ in 0..STOP_TRIES {
            // What waits is superseded by the stop values, which go out after what is in flight.
            seen(self.offer(stop, now())?);
            if !self.settle(&now, &mut seen)? {
                outcome = StopOutcome::Silent;
                break;
            }
            if self.acked_values == Some(stop) {
                outcome = StopOutcome::Acknowledged;
                break;
            }
        }
        // Whatever is still outstanding now will never be answered within the run.
        while self.len > 0 {
            self.pop_unanswered();
        }
        // Stop values that never got a window slot are dropped (counted superseded) ...
        if self.pending.take().is_some() {
            self.counts.superseded += 1;
        }
        self.stopped = true;
        if outcome != StopOutcome::Acknowledged {
            // ... and, not taken (the board went silent, or no slot came), one more motor stop
            // goes out, outside the window and unwaited: counted written and unanswered.
            if self.write_stop_unwaited() {
                self.counts.set_motor_sent += 1;
                self.counts.unanswered += 1;
            }
        }
        self.sink.drain()?;
        Ok(outcome)
    }

    /// One motor-stop frame, written outside the window, nothing waited for; true when written.
    fn write_stop_unwaited(&mut self) -> bool {
        let payload = msp::set_motor_payload(&[self.stop_value; 8]);
        let Ok(n) = msp::encode_request(self.set.version, MSP_SET_MOTOR, &payload, &mut self.tx) else {
            return false;
        };
        let ok = self.sink.write_frame(&self.tx[..n]).is_ok();
        if ok {
            self.frames += 1;
            self.bytes += n as u64;
        }
        ok
    }

    /// The acknowledgement round trips.
    pub fn ack_percentiles(&self) -> Percentiles {
        self.ack_rtt.percentiles()
    }
}

impl<S: ByteSink> Drop for MspLine<S> {
    /// An error or a panic unwinding out of the loop still tells the motors to stop (one frame, no wait).
    fn drop(&mut self) {
        if !self.stopped {
            let _ = self.write_stop_unwaited();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::{Cell, RefCell};
    use std::collections::VecDeque;
    use std::rc::Rc;

    const MS: u64 = 1_000_000;

    /// What the in-process flight controller does with a request.
    #[derive(Clone, Copy, PartialEq)]
    enum Reply {
        /// Answers after the delay.
        Answer,
        /// Answers `$M!`.
        Refuse,
        /// Never answers (a motor frame is taken all the same: the answer is lost on the way back).
        Drop,
        /// Answers after this many ns instead of the delay (answers still leave in order).
        Late(u64),
    }

    /// A flight controller on the other side of an in-process line: it parses the requests
    /// with a parser of its own, answers each `delay` after it was written (on the shared
    /// clock), drives the motors it acknowledged (after `mixer_lag` ns), and can put garbage
    /// before its answers.
    struct Fc {
        clock: Rc<Cell<u64>>,
        delay: u64,
        parser: MspParser,
        version: MspVersion,
        queue: VecDeque<(u64, Vec<u8>)>,
        taken: Rc<RefCell<Vec<[u16; 8]>>>,
        motors: [u16; 8],
        /// What MSP_MOTOR answers instead of the taken values (an armed board's mixer output).
        drives: Option<[u16; 8]>,
        script: Rc<RefCell<VecDeque<Reply>>>,
        garbage: &'static [u8],
    }

    impl Fc {
        fn new(clock: &Rc<Cell<u64>>, delay: u64, version: MspVersion) -> Self {
            Self {
                clock: clock.clone(),
                delay,
                parser: MspParser::new(),
                version,
                queue: VecDeque::new(),
                taken: Rc::default(),
                motors: [1000; 8],
                drives: None,
                script: Rc::default(),
                garbage: b"",
            }
        }
        fn frame(&self, dir: Direction, cmd: u16, payload: &[u8]) -> Vec<u8> {
            let mut out = [0u8; 300];
            let n = msp::encode_frame(self.version, dir, cmd, payload, &mut out).unwrap();
            let mut v = self.garbage.to_vec();
            v.extend_from_slice(&out[..n]);
            v
        }
    }

    impl ByteSink for Fc {
        fn write_frame(&mut self, bytes: &[u8]) -> std::io::Result<()> {
            for &b in bytes {
                let Some(f) = self.parser.push(b) else { continue };
                assert_eq!(f.direction, Direction::Request);
                let (cmd, payload) = (f.cmd, f.payload.to_vec());
                let mut reply = self.script.borrow_mut().pop_front().unwrap_or(Reply::Answer);
                let mut at = self.clock.get() + self.delay;
                if let Reply::Late(d) = reply {
                    (reply, at) = (Reply::Answer, self.clock.get() + d);
                }
                if cmd == MSP_SET_MOTOR && reply == Reply::Drop {
                    // Taken, never answered (the answer lost on the way back).
                    let mut m = [0u16; 8];
                    for (i, v) in m.iter_mut().enumerate() {
                        *v = u16::from_le_bytes([payload[2 * i], payload[2 * i + 1]]);
                    }
                    self.taken.borrow_mut().push(m);
                    self.motors = m;
                }
                match (reply, cmd) {
                    (Reply::Drop | Reply::Late(_), _) => {}
                    (Reply::Refuse, _) => {
                        let a = self.frame(Direction::Error, cmd, &[]);
                        self.queue.push_back((at, a));
                    }
                    (Reply::Answer, MSP_SET_MOTOR) => {
                        let mut m = [0u16; 8];
                        for (i, v) in m.iter_mut().enumerate() {
                            *v = u16::from_le_bytes([payload[2 * i], payload[2 * i + 1]]);
                        }
                        self.taken.borrow_mut().push(m);
                        self.motors = m;
                        let a = self.frame(Direction::Answer, cmd, &[]);
                        self.queue.push_back((at, a));
                    }
                    (Reply::Answer, MSP_MOTOR) => {
                        let m = self.drives.unwrap_or(self.motors);
                        let a = self.frame(Direction::Answer, cmd, &msp::set_motor_payload(&m));
                        self.queue.push_back((at, a));
                    }
                    (Reply::Answer, _) => {
                        let a = self.frame(Direction::Error, cmd, &[]);
                        self.queue.push_back((at, a));
                    }
                }
            }
            Ok(())
        }
        fn read_available(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            let now = self.clock.get();
            let mut n = 0;
            while let Some((at, bytes)) = self.queue.front() {
                if *at > now || n + bytes.len() > buf.len() {
                    break;
                }
                buf[n..n + bytes.len()].copy_from_slice(bytes);
                n += bytes.len();
                self.queue.pop_front();
            }
            Ok(n)
        }
    }

    fn settings(window: usize, readback_every: u32) -> MspSettings {
        MspSettings {
            version: MspVersion::V1,
            window,
            timeout_ns: 250 * MS,
            retry_ns: 50 * MS,
            readback_every,
            telemetry: false,
        }
    }

    /// Ticks 1 ms apart, each offering new values; the line's accounting after each.
    fn fly(line: &mut MspLine<Fc>, clock: &Rc<Cell<u64>>, ticks: u64) -> Vec<LineEvents> {
        let mut evs = Vec::new();
        let offered0 = line.counts.offered;
        for k in 0..ticks {
            clock.set(clock.get() + MS);
            let v = [1000 + (k % 1000) as u16, 2000 - (k % 1000) as u16, 1000, 1000];
            let ev = line.poll(clock.get()).unwrap().merge(line.offer(v, clock.get()).unwrap());
            evs.push(ev);
            let c = &line.counts;
            // Every offer was written, superseded, or waits; every write answered, lost, or outstanding.
            assert_eq!(c.offered, c.set_motor_sent + c.superseded + line.has_pending() as u64);
            assert_eq!(c.offered, offered0 + k + 1);
            let set_outstanding = (0..line.len).filter(|&i| line.ring[(line.head + i) % RING].cmd == MSP_SET_MOTOR);
            assert_eq!(c.set_motor_sent, c.acknowledged + c.refused + c.unanswered + set_outstanding.count() as u64);
            assert!(line.outstanding() <= line.settings().window);
        }
        evs
    }

    #[test]
    fn a_slow_flight_controller_gets_the_newest_values_and_the_rest_is_superseded() {
        let clock = Rc::new(Cell::new(0));
        let fc = Fc::new(&clock, 10 * MS, MspVersion::V1);
        let taken = fc.taken.clone();
        let mut line = MspLine::new(fc, settings(1, 0), 1000, 2);
        let evs = fly(&mut line, &clock, 200);
        let c = line.counts;
        // One request every 10 ms answered at once by the next tick: 200 ticks → 20 writes.
        assert_eq!((c.set_motor_sent, c.acknowledged, c.refused, c.unanswered), (20, 19, 0, 0));
        assert_eq!(c.superseded, 200 - 20 - line.has_pending() as u64);
        // Each write carried the values of its own tick: the newest, never a stale one.
        for (k, ev) in evs.iter().enumerate() {
            if ev.wrote.is_some() {
                let k = k as u16;
                let last = *taken.borrow().iter().find(|m| m[0] == 1000 + k).unwrap();
                assert_eq!(&last[..3], &[1000 + k, 2000 - k, 1000], "tick {k}: motors 3-8 at motor stop");
            }
        }
        // What the device drives is the last acknowledged frame, as the flight controller took it.
        let last = taken.borrow()[18];
        assert_eq!(line.device(), Some([last[0], last[1], 1000, 1000]));
        let rtt = line.ack_percentiles();
        assert_eq!((rtt.count, rtt.p50 / MS, rtt.max / MS), (19, 10, 10), "tick resolution: 10 ms exactly here");
    }

    #[test]
    fn a_window_of_two_doubles_the_rate() {
        let clock = Rc::new(Cell::new(0));
        let mut line = MspLine::new(Fc::new(&clock, 10 * MS, MspVersion::V2), settings(2, 0), 1000, 2);
        fly(&mut line, &clock, 200);
        assert_eq!((line.counts.set_motor_sent, line.counts.acknowledged), (40, 38));
    }

    #[test]
    fn refusals_losses_and_silence_are_counted_and_named() {
        let clock = Rc::new(Cell::new(0));
        let fc = Fc::new(&clock, 2 * MS, MspVersion::V1);
        let script = fc.script.clone();
        script.borrow_mut().extend([Reply::Refuse, Reply::Drop, Reply::Answer]);
        let mut line = MspLine::new(fc, settings(1, 0), 1000, 2);
        fly(&mut line, &clock, 100);
        let c = line.counts;
        assert_eq!((c.refused, c.unanswered), (1, 1), "one refusal, one request given up after retry_ms");
        assert!(c.acknowledged > 10);
        // From now on it never answers: 250 ms later the line says the flight controller is silent.
        script.borrow_mut().extend(std::iter::repeat_n(Reply::Drop, 1000));
        let mut err = None;
        for _ in 0..400 {
            clock.set(clock.get() + MS);
            match line.poll(clock.get()).and_then(|_| line.offer([1500, 1500, 1000, 1000], clock.get())) {
                Ok(_) => {}
                Err(e) => {
                    err = Some(e);
                    break;
                }
            }
        }
        let e = err.expect("silence is an error").to_string();
        assert!(e.contains("stopped answering") && e.contains("250 ms") && e.contains("esc.msp.timeout_ms"), "{e}");
    }

    #[test]
    fn read_backs_of_what_was_not_acknowledged_are_told_apart() {
        // A board whose motors show an earlier acknowledged frame (its mixer not yet run), a frame
        // whose acknowledgement was lost, zero, or something never sent (armed: its mixer drives).
        let clock = Rc::new(Cell::new(0));
        let mut line = MspLine::new(Fc::new(&clock, 2 * MS, MspVersion::V1), settings(1, 2), 1000, 2);
        fly(&mut line, &clock, 40);
        let first = line.sink().taken.borrow()[3];
        line.sink.drives = Some(first);
        fly(&mut line, &clock, 20);
        assert!(line.counts.readback_lagging > 0, "{:?}", line.counts);
        // A frame of its own values, taken, its acknowledgement lost.
        line.set.readback_every = 0;
        while line.outstanding() > 0 || line.has_pending() {
            clock.set(clock.get() + MS);
            line.poll(clock.get()).unwrap();
            line.flush(clock.get()).unwrap();
        }
        line.sink.script.borrow_mut().push_back(Reply::Drop);
        assert!(line.offer([1777, 1222, 1000, 1000], clock.get()).unwrap().wrote.is_some());
        line.set.readback_every = 2;
        line.sink.drives = Some([1777, 1222, 1000, 1000, 1000, 1000, 1000, 1000]);
        fly(&mut line, &clock, 120);
        assert!(line.counts.readback_unacknowledged > 0, "{:?}", line.counts);
        line.sink.drives = Some([0; 8]);
        fly(&mut line, &clock, 20);
        assert!(line.counts.readback_off > 0, "{:?}", line.counts);
        line.sink.drives = Some([1234, 1567, 0, 0, 0, 0, 0, 0]);
        fly(&mut line, &clock, 20);
        let c = line.counts;
        assert!(c.readback_differs > 0, "{c:?}");
        assert_eq!(c.first_difference.map(|d| d.0), Some([1234, 1567, 1000, 1000]), "{c:?}");
        assert_eq!(
            c.readbacks,
            c.readback_equal + c.readback_lagging + c.readback_unacknowledged + c.readback_off + c.readback_differs
        );
    }

    #[test]
    fn a_late_answer_is_credited_to_its_own_frame_through_the_barrier() {
        let clock = Rc::new(Cell::new(0));
        let fc = Fc::new(&clock, 2 * MS, MspVersion::V1);
        let (script, taken) = (fc.script.clone(), fc.taken.clone());
        // The third request is answered after 80 ms, past retry_ms = 50.
        script.borrow_mut().extend([Reply::Answer, Reply::Answer, Reply::Late(80 * MS)]);
        let mut line = MspLine::new(fc, settings(1, 0), 1000, 2);
        fly(&mut line, &clock, 200);
        let c = line.counts;
        assert_eq!((c.late, c.unanswered, c.unexpected_answers, c.refused), (1, 0, 0, 0), "{c:?}");
        assert_eq!(c.readbacks_sent, 1, "one barrier after the give-up");
        assert_eq!((c.readback_equal, c.readback_differs), (1, 0), "the barrier reads the late frame back: {c:?}");
        // The flight controller took every frame written but the one still in flight, and the
        // bridge acknowledged exactly those: no credit went astray.
        assert_eq!(c.acknowledged, taken.borrow().len() as u64 - line.outstanding() as u64);
    }

    #[test]
    fn read_backs_are_interleaved_and_compared_with_what_was_acknowledged() {
        let clock = Rc::new(Cell::new(0));
        let mut fc = Fc::new(&clock, 3 * MS, MspVersion::V1);
        fc.garbage = b"$M\x00junk$"; // 8 bytes: `$M` and a bad direction byte, "junk", a lone `$`
        let mut line = MspLine::new(fc, settings(1, 2), 1000, 2);
        let evs = fly(&mut line, &clock, 300);
        let c = line.counts;
        assert!(c.readbacks_sent > 10 && c.readbacks + 1 >= c.readbacks_sent, "{c:?}");
        assert_eq!((c.readback_equal, c.readback_lagging, c.readback_differs), (c.readbacks, 0, 0));
        // One read for every two acknowledgements.
        assert!(c.acknowledged / 2 >= c.readbacks_sent - 1 && c.acknowledged / 2 <= c.readbacks_sent + 1, "{c:?}");
        assert!(evs.iter().any(|e| e.readback.is_some()));
        // Every answer had 8 garbage bytes before it: counted, and no answer lost to them.
        let answers = c.acknowledged + c.readbacks;
        assert_eq!(c.garbage_bytes, 8 * answers, "{c:?}");
        assert_eq!((c.bad_checksums, c.unanswered, c.unexpected_answers), (0, 0, 0));
    }

    #[test]
    fn a_silent_board_at_the_end_still_gets_a_motor_stop_frame() {
        let clock = Rc::new(Cell::new(0));
        let fc = Fc::new(&clock, 0, MspVersion::V1);
        let (script, taken) = (fc.script.clone(), fc.taken.clone());
        let mut line = MspLine::new(fc, settings(1, 0), 1000, 2);
        fly(&mut line, &clock, 20);
        // From now on it takes what it is sent but answers nothing.
        script.borrow_mut().extend(std::iter::repeat_n(Reply::Drop, 100));
        let sent = line.counts.set_motor_sent;
        // The clock moves on while the line waits for answers that do not come.
        let t = std::cell::Cell::new(clock.get());
        let now = || {
            t.set(t.get() + MS);
            t.get()
        };
        assert_eq!(line.stop(now, |_| {}).unwrap(), StopOutcome::Silent);
        assert_eq!(taken.borrow().last().unwrap()[..2], [1000, 1000], "the last frame the board took is motor stop");
        let c = line.counts;
        assert!(c.set_motor_sent > sent, "{c:?}");
        assert_eq!(c.set_motor_sent, c.acknowledged + c.refused + c.unanswered, "{c:?}");
        assert_eq!(c.offered, c.set_motor_sent + c.superseded - 1, "the unwaited stop frame is no offer: {c:?}");
        drop(line);
        assert_eq!(taken.borrow().last().unwrap()[..2], [1000, 1000]);
    }

    #[test]
    fn stop_waits_for_the_acknowledged_motor_stop() {
        let clock = Rc::new(Cell::new(0));
        let fc = Fc::new(&clock, 0, MspVersion::V1);
        let taken = fc.taken.clone();
        let mut line = MspLine::new(fc, settings(1, 0), 1000, 2);
        fly(&mut line, &clock, 20);
        let (mut acked, mut wrote) = (Vec::new(), Vec::new());
        let outcome = line
            .stop(
                || clock.get(),
                |ev| {
                    acked.extend(ev.acked.iter());
                    wrote.extend(ev.wrote);
                },
            )
            .unwrap();
        assert_eq!(outcome, StopOutcome::Acknowledged);
        assert_eq!(wrote, [line.frames - 1], "one stop frame, the last written");
        assert_eq!(acked, [line.frames - 2, line.frames - 1], "the last tick's frame, then the stop frame");
        assert_eq!(taken.borrow().last().unwrap()[..2], [1000, 1000]);
        assert_eq!(line.device(), Some([1000; 4]));
    }

    #[test]
    fn the_quads_four_motors_go_out_and_come_back_and_a_two_motor_board_reads_its_own() {
        let clock = Rc::new(Cell::new(0));
        let fc = Fc::new(&clock, 2 * MS, MspVersion::V1);
        let taken = fc.taken.clone();
        let mut line = MspLine::new(fc, settings(1, 2), 1000, 4);
        for k in 0..100u16 {
            clock.set(clock.get() + MS);
            let v = [1100 + k, 1200 + k, 1300 + k, 1400 + k];
            line.poll(clock.get()).unwrap();
            line.offer(v, clock.get()).unwrap();
        }
        let c = line.counts;
        assert!(c.acknowledged > 10 && c.readbacks > 0, "{c:?}");
        // Each frame carried the four motors in order, 5–8 at motor stop; the read-back is four.
        for m in taken.borrow().iter() {
            assert_eq!((m[1] - m[0], m[2] - m[0], m[3] - m[0]), (100, 200, 300), "{m:?}");
            assert_eq!(&m[4..], &[1000; 4]);
        }
        assert_eq!(c.readback_differs + c.readback_off, 0, "{c:?}");
        let d = line.device().unwrap();
        assert_eq!((d[1] - d[0], d[3] - d[0]), (100, 300), "{d:?}");
        // A two-motor vehicle on a board whose motors 3 and 4 read 0 (a two-motor mixer): the
        // read-back is of its own two, equal to what was acknowledged, never "off".
        let mut two = MspLine::new(Fc::new(&clock, 2 * MS, MspVersion::V1), settings(1, 2), 1000, 2);
        two.sink.drives = None;
        fly(&mut two, &clock, 20);
        two.set.readback_every = 0;
        while two.outstanding() > 0 || two.has_pending() {
            clock.set(clock.get() + MS);
            two.poll(clock.get()).unwrap();
            two.flush(clock.get()).unwrap();
        }
        let acked = two.device().unwrap();
        two.sink.drives = Some([acked[0], acked[1], 0, 0, 0, 0, 0, 0]);
        two.set.readback_every = 1;
        let before = two.counts;
        for _ in 0..20 {
            clock.set(clock.get() + MS);
            two.poll(clock.get()).unwrap();
            two.flush(clock.get()).unwrap();
        }
        let c = two.counts;
        assert!(c.readbacks > before.readbacks, "{c:?}");
        assert_eq!((c.readback_off, c.readback_differs), (before.readback_off, before.readback_differs), "{c:?}");
        assert_eq!(two.device(), Some([acked[0], acked[1], 1000, 1000]));
    }
}
