//! MSP (MultiWii Serial Protocol) v1 and v2 as Betaflight 4.6 speaks it: the framing, a
//! streaming parser, and the payloads of the few commands the ESC bridge exchanges with a
//! flight controller (request, then answer).
//!
//! # Framing (Betaflight `msp/msp_serial.c`)
//! - v1: `$M` + direction, size u8, cmd u8, payload, checksum = XOR of size, cmd and payload.
//!   For payloads of 255 bytes or more Betaflight sends a "jumbo" frame: size byte 255, then
//!   the real size as u16 LE, and the checksum also covers those two bytes. A v1 cmd of 255
//!   (`MSP_V2_FRAME_ID`) marks "MSPv2 over v1" to Betaflight, so the encoders refuse it; the
//!   parser returns such a frame as plain v1 cmd 255 (its payload holds the inner v2 frame).
//! - v2: `$X` + direction, flag u8, cmd u16 LE, size u16 LE, payload, CRC-8/DVB-S2
//!   (polynomial 0xD5, initial 0) over flag, cmd, size and payload. The flag is ignored.
//! - Direction: `<` request, `>` answer, `!` error answer (Betaflight's answer to an
//!   unknown or refused command). Betaflight itself never parses `!` frames; we do.
//!
//! # Parser
//! [`MspParser`] takes one byte at a time, never allocates and never panics. Rather than
//! committing to the first `$` it sees (as Betaflight does), it follows every frame start
//! that is still open (up to 16 at once), each with its own checksum, and returns a frame
//! at the very byte that completes it with a valid checksum. A corrupted header (say, a
//! size byte that grew) therefore cannot hide the good frame after it, even when the line
//! then goes quiet, which matters in a request/answer exchange; and a `$` met where a
//! header byte was expected is itself a frame start. A valid frame wins over everything it
//! overlaps: the frame starts still open when it completes are dropped. So a valid frame
//! nested inside another one (which a real flight controller does not send) would be
//! returned instead of the outer frame.
//!
//! # Payloads (Betaflight `msp/msp.c`)
//! Decoders for MSP_API_VERSION, MSP_FC_VARIANT, MSP_STATUS, MSP_MOTOR, MSP_MOTOR_CONFIG and
//! MSP_MOTOR_TELEMETRY; a builder for MSP_SET_MOTOR's payload. Every decoder returns `None`
//! for a payload shorter than its fixed part and reads fields that older firmware does not
//! send as `Option`s. All values are little-endian.

use serde::{Deserialize, Serialize};

/// MSP_API_VERSION (1): protocol version and API major.minor.
pub const MSP_API_VERSION: u16 = 1;
/// MSP_FC_VARIANT (2): 4-character firmware identifier (`BTFL` for Betaflight).
pub const MSP_FC_VARIANT: u16 = 2;
/// MSP_STATUS (101): cycle time, sensors, flight-mode flags (arming) and arming-disable flags.
pub const MSP_STATUS: u16 = 101;
/// MSP_MOTOR (104): the 8 motor outputs, in external (1000–2000 style) units.
pub const MSP_MOTOR: u16 = 104;
/// MSP_MOTOR_CONFIG (131): throttle limits, motor count, pole count, telemetry sources.
pub const MSP_MOTOR_CONFIG: u16 = 131;
/// MSP_MOTOR_TELEMETRY (139): per-motor rpm and telemetry quality.
pub const MSP_MOTOR_TELEMETRY: u16 = 139;
/// MSP_SET_MOTOR (214): sets the motor outputs (Betaflight applies them only while disarmed).
pub const MSP_SET_MOTOR: u16 = 214;
/// Largest payload the parser keeps (longer frames are skipped and counted as oversize).
pub const MAX_PAYLOAD: usize = 256;
/// Largest request frame encode_request writes (v2 header 8 + payload + crc).
pub const MAX_REQUEST: usize = 9 + MAX_REQUEST_PAYLOAD; // requests we send have at most 64 payload bytes

/// Largest payload [`encode_request`] accepts.
const MAX_REQUEST_PAYLOAD: usize = 64;
/// Largest payload a frame can declare (v2 size field, v1 jumbo size field).
const MAX_DECLARED: usize = u16::MAX as usize;
/// Frame starts the parser follows at once.
const MAX_OPEN: usize = 16;
/// Raw bytes the parser remembers (more than the longest frame it keeps: 8 + 256 + 1).
const RING: usize = 512;

/// MSP protocol version; serialised as the integer 1 or 2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(into = "u8", try_from = "u8")]
pub enum MspVersion {
    /// MSP v1: `$M`, 8-bit size and command, XOR checksum.
    V1,
    /// MSP v2 native: `$X`, 16-bit command and size, CRC-8/DVB-S2.
    V2,
}

impl MspVersion {
    /// The version's number: 1 or 2.
    pub fn number(self) -> u8 {
        match self {
            Self::V1 => 1,
            Self::V2 => 2,
        }
    }

    /// The byte after `$`: `M` or `X`.
    fn magic(self) -> u8 {
        match self {
            Self::V1 => b'M',
            Self::V2 => b'X',
        }
    }

    /// Adds one byte to a running checksum of this version.
    fn mix(self, check: u8, byte: u8) -> u8 {
        match self {
            Self::V1 => check ^ byte,
            Self::V2 => crc8_dvb_s2(check, byte),
        }
    }
}

impl From<MspVersion> for u8 {
    /// The version's number (as [`MspVersion::number`]).
    fn from(v: MspVersion) -> u8 {
        v.number()
    }
}

impl TryFrom<u8> for MspVersion {
    type Error = String;

    /// 1 → V1, 2 → V2, anything else is an error.
    fn try_from(n: u8) -> Result<Self, String> {
        match n {
            1 => Ok(Self::V1),
            2 => Ok(Self::V2),
            _ => Err(format!("MSP version {n} is not supported (1 or 2)")),
        }
    }
}

/// Who a frame is from: the byte after `$M`/`$X`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// `<`: a request (to the flight controller).
    Request,
    /// `>`: an answer (from the flight controller).
    Answer,
    /// `!`: an error answer (unknown command, bad payload).
    Error,
}

impl Direction {
    /// The direction byte: `<`, `>` or `!`.
    fn byte(self) -> u8 {
        match self {
            Self::Request => b'<',
            Self::Answer => b'>',
            Self::Error => b'!',
        }
    }

    /// The direction of a direction byte, `None` for any other byte.
    fn from_byte(b: u8) -> Option<Self> {
        match b {
            b'<' => Some(Self::Request),
            b'>' => Some(Self::Answer),
            b'!' => Some(Self::Error),
            _ => None,
        }
    }
}

/// One frame found on the line; borrows the parser's buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MspFrame<'a> {
    /// Framing version the frame came in.
    pub version: MspVersion,
    /// Request, answer or error answer.
    pub direction: Direction,
    /// Command number (0–255 for v1).
    pub cmd: u16,
    /// Payload bytes (at most [`MAX_PAYLOAD`]).
    pub payload: &'a [u8],
}

/// A frame that cannot be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// An MSP v1 command above 254 (255 is Betaflight's MSPv2-over-v1 marker).
    #[error("MSP v1 command {cmd} does not fit: v1 commands are 0..=254 (255 marks MSPv2 over v1)")]
    CmdOutOfRange {
        /// The command asked for.
        cmd: u16,
    },
    /// A payload longer than the frame (or, for requests, the bridge) allows.
    #[error("MSP payload of {len} bytes is longer than the {max} bytes allowed")]
    PayloadTooLong {
        /// Payload length asked for.
        len: usize,
        /// Longest payload allowed here.
        max: usize,
    },
    /// The output buffer is shorter than the frame.
    #[error("output buffer of {have} bytes is too short for a {need}-byte MSP frame")]
    OutTooShort {
        /// Length of the frame.
        need: usize,
        /// Length of the buffer.
        have: usize,
    },
}

/// CRC-8/DVB-S2 table (polynomial 0xD5), built at compile time.
const CRC8_DVB_S2: [u8; 256] = {
    let mut table = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = i as u8;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 0x80 != 0 { (crc << 1) ^ 0xD5 } else { crc << 1 };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
};

/// One step of CRC-8/DVB-S2 (polynomial 0xD5, no reflection, start at 0): Betaflight's `crc8_dvb_s2`.
pub fn crc8_dvb_s2(crc: u8, byte: u8) -> u8 {
    CRC8_DVB_S2[(crc ^ byte) as usize]
}

/// Encodes a request into `out`, returns its length. Errors (a small thiserror enum `EncodeError`) for a v1 cmd > 254
/// (255 is the MSPv2-over-v1 marker), a payload > 64 bytes. No allocation.
pub fn encode_request(
    v: MspVersion,
    cmd: u16,
    payload: &[u8],
    out: &mut [u8; MAX_REQUEST],
) -> Result<usize, EncodeError> {
    if payload.len() > MAX_REQUEST_PAYLOAD {
        return Err(EncodeError::PayloadTooLong { len: payload.len(), max: MAX_REQUEST_PAYLOAD });
    }
    encode_frame(v, Direction::Request, cmd, payload, out)
}

/// Encodes a frame of any direction into `out` (as Betaflight's `mspSerialEncode`, v1 jumbo frames
/// included for payloads of 255 bytes or more), returns its length; never panics, `Err` if `out` is too short.
pub fn encode_frame(
    v: MspVersion,
    dir: Direction,
    cmd: u16,
    payload: &[u8],
    out: &mut [u8],
) -> Result<usize, EncodeError> {
    let len = payload.len();
    if len > MAX_DECLARED {
        return Err(EncodeError::PayloadTooLong { len, max: MAX_DECLARED });
    }
    let size = (len as u16).to_le_bytes();
    // Header after "$", magic, direction; the checksum covers it.
    let mut hdr = [0u8; 5];
    let hdr_len = match v {
        MspVersion::V1 => {
            if cmd >= 255 {
                return Err(EncodeError::CmdOutOfRange { cmd });
            }
            hdr[1] = cmd as u8;
            if len >= 255 {
                // Jumbo: size byte 255, then the real size (msp_serial.c, JUMBO_FRAME_SIZE_LIMIT).
                hdr[0] = 255;
                hdr[2..4].copy_from_slice(&size);
                4
            } else {
                hdr[0] = len as u8;
                2
            }
        }
        MspVersion::V2 => {
            hdr[0] = 0; // flags
            hdr[1..3].copy_from_slice(&cmd.to_le_bytes());
            hdr[3..5].copy_from_slice(&size);
            5
        }
    };
    let need = 3 + hdr_len + len + 1;
    if out.len() < need {
        return Err(EncodeError::OutTooShort { need, have: out.len() });
    }
    out[0] = b'$';
    out[1] = v.magic();
    out[2] = dir.byte();
    out[3..3 + hdr_len].copy_from_slice(&hdr[..hdr_len]);
    out[3 + hdr_len..need - 1].copy_from_slice(payload);
    out[need - 1] = out[3..need - 1].iter().fold(0, |c, &b| v.mix(c, b));
    Ok(need)
}

/// Where an open frame start is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stage {
    /// After `$`: waiting for `M` or `X`.
    Magic,
    /// Waiting for `<`, `>` or `!`.
    Direction,
    /// Reading the size/cmd (v1, plus jumbo size) or flag/cmd/size (v2) header.
    Header,
    /// Reading the payload.
    Payload,
    /// Waiting for the checksum byte.
    Checksum,
    /// Complete; `good` when the checksum matched.
    Done { good: bool },
}

/// What one byte did to an open frame start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Step {
    /// Still open (or now complete: see its stage).
    Alive,
    /// Not a frame after all (bad magic or direction byte).
    Dead,
}

/// One frame start the parser follows.
#[derive(Debug, Clone, Copy)]
struct Open {
    /// Stream index of its `$`.
    start: u64,
    stage: Stage,
    version: MspVersion,
    direction: Direction,
    /// Header bytes after the direction byte.
    hdr: [u8; 5],
    hdr_len: usize,
    cmd: u16,
    /// Declared payload size.
    size: usize,
    /// Payload bytes still to come.
    left: usize,
    /// Running checksum (XOR or CRC).
    check: u8,
}

impl Open {
    const IDLE: Open = Open {
        start: 0,
        stage: Stage::Magic,
        version: MspVersion::V1,
        direction: Direction::Request,
        hdr: [0; 5],
        hdr_len: 0,
        cmd: 0,
        size: 0,
        left: 0,
        check: 0,
    };

    /// A frame start at stream index `start` (its `$`).
    fn new(start: u64) -> Self {
        Open { start, ..Self::IDLE }
    }

    /// Declares a payload longer than [`MAX_PAYLOAD`] (known once its header is complete).
    fn oversize(&self) -> bool {
        matches!(self.stage, Stage::Payload | Stage::Checksum | Stage::Done { .. }) && self.size > MAX_PAYLOAD
    }

    /// Takes the next byte of the stream.
    fn step(&mut self, b: u8) -> Step {
        match self.stage {
            Stage::Magic => {
                self.version = match b {
                    b'M' => MspVersion::V1,
                    b'X' => MspVersion::V2,
                    _ => return Step::Dead,
                };
                self.stage = Stage::Direction;
            }
            Stage::Direction => match Direction::from_byte(b) {
                Some(d) => {
                    self.direction = d;
                    self.stage = Stage::Header;
                }
                None => return Step::Dead,
            },
            Stage::Header => {
                self.hdr[self.hdr_len] = b;
                self.hdr_len += 1;
                self.check = self.version.mix(self.check, b);
                let h = self.hdr;
                let (need, cmd, size) = match self.version {
                    MspVersion::V1 if h[0] == 255 => (4, h[1] as u16, u16::from_le_bytes([h[2], h[3]])),
                    MspVersion::V1 => (2, h[1] as u16, h[0] as u16),
                    MspVersion::V2 => (5, u16::from_le_bytes([h[1], h[2]]), u16::from_le_bytes([h[3], h[4]])),
                };
                if self.hdr_len == need {
                    self.cmd = cmd;
                    self.size = size as usize;
                    self.left = self.size;
                    self.stage = if self.size == 0 { Stage::Checksum } else { Stage::Payload };
                }
            }
            Stage::Payload => {
                self.check = self.version.mix(self.check, b);
                self.left -= 1;
                if self.left == 0 {
                    self.stage = Stage::Checksum;
                }
            }
            Stage::Checksum => self.stage = Stage::Done { good: b == self.check },
            Stage::Done { .. } => {}
        }
        Step::Alive
    }
}

/// Streaming parser: bytes in one at a time, frames out; allocation-free (a fixed [u8; MAX_PAYLOAD] buffer);
/// resynchronises on '$' after garbage.
///
/// Every `$` opens a frame start, followed in parallel with the others still open (at most 16; when
/// full, the oldest start already known to be oversize, else the oldest, is given up). A start whose
/// magic or direction byte is wrong is dropped (and that byte may itself be the next `$`). A start
/// that completes with a valid checksum and a payload of at most [`MAX_PAYLOAD`] bytes is returned
/// by the `push` of its last byte, and every other start still open is dropped (it overlaps).
///
/// Counters:
/// - `frames`: good frames returned.
/// - `bad_checksums`: frames that completed by their declared size with a wrong checksum/CRC, once
///   each; counted only for the oldest open start, and not for one that began inside a frame
///   already counted (so a corrupted frame counts once, not once per `$` in it).
/// - `oversize`: frames declaring more than [`MAX_PAYLOAD`] bytes, consumed by their declared size
///   and counted once when their checksum is valid (a wrong one counts in `bad_checksums`: such
///   a "size" is more likely a corrupted header); same oldest-start rule.
/// - `garbage_bytes`: bytes that lie in no counted frame (good, bad-checksum or oversize): bytes
///   before a `$`, a `$` not followed by `M`/`X`, a bad direction byte, the bytes of a start that
///   was dropped because a good frame completed inside it. A byte is counted once nothing open
///   covers it any more, so the count can lag while a start is open.
#[derive(Debug, Clone)]
pub struct MspParser {
    /// Bytes outside every counted frame (see the type's documentation).
    pub garbage_bytes: u64,
    /// Frames whose checksum (v1 XOR) or CRC (v2) failed.
    pub bad_checksums: u64,
    /// Frames with a valid checksum declaring a payload above [`MAX_PAYLOAD`], skipped.
    pub oversize: u64,
    /// Good frames returned.
    pub frames: u64,
    /// The last [`RING`] bytes, by stream index modulo RING.
    ring: [u8; RING],
    /// Payload of the frame last returned.
    payload: [u8; MAX_PAYLOAD],
    /// Open frame starts, oldest first.
    open: [Open; MAX_OPEN],
    n_open: usize,
    /// Bytes pushed so far.
    pos: u64,
    /// Bytes before this stream index are accounted for (in a counted frame or as garbage).
    resolved: u64,
}

impl Default for MspParser {
    /// Same as [`MspParser::new`].
    fn default() -> Self {
        Self::new()
    }
}

impl MspParser {
    /// A parser that has seen no byte, all counters 0.
    pub fn new() -> Self {
        MspParser {
            garbage_bytes: 0,
            bad_checksums: 0,
            oversize: 0,
            frames: 0,
            ring: [0; RING],
            payload: [0; MAX_PAYLOAD],
            open: [Open::IDLE; MAX_OPEN],
            n_open: 0,
            pos: 0,
            resolved: 0,
        }
    }

    /// Feeds one byte; returns a complete, checksum-valid frame when this byte ends one.
    pub fn push(&mut self, byte: u8) -> Option<MspFrame<'_>> {
        let at = self.pos;
        self.pos += 1;
        self.ring[(at % RING as u64) as usize] = byte;

        // Feed every open start (oldest first); drop those that turn out not to be frames.
        let mut w = 0;
        for k in 0..self.n_open {
            let mut o = self.open[k];
            if o.step(byte) == Step::Alive {
                self.open[w] = o;
                w += 1;
            }
        }
        self.n_open = w;

        // A good frame ending here wins over everything open (all of which overlap it).
        let good = self.open[..self.n_open].iter().find(|o| o.stage == Stage::Done { good: true } && !o.oversize());
        if let Some(&o) = good {
            self.n_open = 0;
            self.garbage_bytes += o.start.saturating_sub(self.resolved);
            self.resolved = self.pos;
            self.frames += 1;
            // The payload is the `size` bytes before this (checksum) byte; size <= MAX_PAYLOAD < RING.
            let first = at - o.size as u64;
            for (j, slot) in self.payload[..o.size].iter_mut().enumerate() {
                *slot = self.ring[((first + j as u64) % RING as u64) as usize];
            }
            return Some(MspFrame {
                version: o.version,
                direction: o.direction,
                cmd: o.cmd,
                payload: &self.payload[..o.size],
            });
        }

        // Bad-checksum and oversize completions: counted for the oldest open start only, and only
        // if it did not begin inside a frame already counted.
        let mut w = 0;
        let mut older_open = false;
        for k in 0..self.n_open {
            let o = self.open[k];
            if let Stage::Done { good } = o.stage {
                if !older_open && o.start >= self.resolved {
                    if good {
                        self.oversize += 1;
                    } else {
                        self.bad_checksums += 1;
                    }
                    self.garbage_bytes += o.start - self.resolved;
                    self.resolved = self.pos;
                }
                continue;
            }
            older_open = true;
            self.open[w] = o;
            w += 1;
        }
        self.n_open = w;

        if byte == b'$' {
            self.open_start(at);
        }

        // Bytes below the oldest open start that no counted frame covers are garbage now.
        let floor = if self.n_open > 0 { self.open[0].start } else { self.pos };
        if floor > self.resolved {
            self.garbage_bytes += floor - self.resolved;
            self.resolved = floor;
        }
        None
    }

    /// Opens a frame start at stream index `at`, giving up an old one if all slots are taken.
    fn open_start(&mut self, at: u64) {
        if self.n_open == MAX_OPEN {
            // An oversize start can never yield a frame: give it up first.
            let victim = self.open.iter().position(Open::oversize).unwrap_or(0);
            self.open.copy_within(victim + 1.., victim);
            self.n_open -= 1;
        }
        self.open[self.n_open] = Open::new(at);
        self.n_open += 1;
    }
}

/// Reads a u16 LE at `at`.
fn le16(p: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes([*p.get(at)?, *p.get(at + 1)?]))
}

/// Reads a u32 LE at `at`.
fn le32(p: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes([*p.get(at)?, *p.get(at + 1)?, *p.get(at + 2)?, *p.get(at + 3)?]))
}

/// Answer of MSP_API_VERSION.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ApiVersion {
    /// MSP_PROTOCOL_VERSION (0 in Betaflight).
    pub protocol: u8,
    /// API_VERSION_MAJOR (1 in Betaflight 4.6).
    pub major: u8,
    /// API_VERSION_MINOR (47 in Betaflight 4.6).
    pub minor: u8,
}

/// Decodes MSP_API_VERSION: u8 MSP_PROTOCOL_VERSION, u8 API_VERSION_MAJOR, u8 API_VERSION_MINOR (msp.c).
pub fn parse_api_version(p: &[u8]) -> Option<ApiVersion> {
    match *p {
        [protocol, major, minor, ..] => Some(ApiVersion { protocol, major, minor }),
        _ => None,
    }
}

/// Decodes MSP_FC_VARIANT: the 4 bytes of flightControllerIdentifier, "BTFL" for Betaflight (msp.c).
pub fn parse_fc_variant(p: &[u8]) -> Option<[u8; 4]> {
    p.get(..4)?.try_into().ok()
}

/// Answer of MSP_MOTOR_CONFIG.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MotorConfig {
    /// Formerly minthrottle; Betaflight since 4.5 always sends 0.
    pub min_throttle: u16,
    /// motorConfig()->maxthrottle.
    pub max_throttle: u16,
    /// motorConfig()->mincommand (the disarmed/stopped output).
    pub min_command: u16,
    /// getMotorCount() (API 1.42+).
    pub motor_count: Option<u8>,
    /// motorConfig()->motorPoleCount (API 1.42+).
    pub pole_count: Option<u8>,
    /// Bidirectional DShot telemetry in use (API 1.42+).
    pub dshot_telemetry: Option<bool>,
    /// FEATURE_ESC_SENSOR enabled (API 1.42+).
    pub esc_sensor: Option<bool>,
}

/// Decodes MSP_MOTOR_CONFIG: u16 0 (was minthrottle), u16 maxthrottle, u16 mincommand; then (API 1.42+)
/// u8 motor count, u8 motor pole count, u8 useDshotTelemetry, u8 ESC sensor feature (msp.c); 6 bytes minimum.
pub fn parse_motor_config(p: &[u8]) -> Option<MotorConfig> {
    Some(MotorConfig {
        min_throttle: le16(p, 0)?,
        max_throttle: le16(p, 2)?,
        min_command: le16(p, 4)?,
        motor_count: p.get(6).copied(),
        pole_count: p.get(7).copied(),
        dshot_telemetry: p.get(8).map(|&b| b != 0),
        esc_sensor: p.get(9).map(|&b| b != 0),
    })
}

/// Answer of MSP_STATUS (the fields the bridge uses).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Status {
    /// Delta time of the PID task, µs.
    pub cycle_time_us: u16,
    /// I2C error counter.
    pub i2c_errors: u16,
    /// Sensors present: bit 0 acc, 1 baro, 2 mag, 3 GPS, 4 rangefinder, 5 gyro, 6 optical flow.
    pub sensors: u16,
    /// First 32 flight-mode flags, one bit per active box in box order (bit 0: ARM).
    pub mode_flags: u32,
    /// Current PID profile index.
    pub pid_profile: u8,
    /// Bit 0 of `mode_flags`: the flight controller is armed.
    pub armed: bool,
    /// getArmingDisableFlags() (bit 0 NO_GYRO … bit 28 ARM_SWITCH), `None` if the payload stops before it.
    pub arming_disable_flags: Option<u32>,
}

/// Decodes MSP_STATUS (msp.c, `case MSP_STATUS`; MSP_STATUS_EX has the same offsets): u16 PID task
/// delta time, u16 I2C errors, u16 sensor bits, u32 flight-mode flags (first 32 bits), u8 PID profile,
/// u16 system load, u16 0 (gyro cycle time), u8 count N of further flight-mode flag bytes (0..=15),
/// N bytes, u8 ARMING_DISABLE_FLAGS_COUNT, u32 arming-disable flags, then u8 config state, u16 CPU
/// temperature, u8 rate profile count. 11 bytes minimum.
pub fn parse_status(p: &[u8]) -> Option<Status> {
    let mode_flags = le32(p, 6)?;
    // The extra flag byte count sits at offset 15; the arming-disable flags follow the extra flag
    // bytes and their own count byte.
    let arming_disable_flags = p.get(15).and_then(|&n| le32(p, 16 + n as usize + 1));
    Some(Status {
        cycle_time_us: le16(p, 0)?,
        i2c_errors: le16(p, 2)?,
        sensors: le16(p, 4)?,
        mode_flags,
        pid_profile: *p.get(10)?,
        // packFlightModeFlags (msp_box.c) gives one bit per *active* box, in boxId order. BOXARM is
        // boxId 0 and initActiveBoxIds always enables it (BME(BOXARM) unconditionally), so the ARM
        // box is always bit 0, and getBoxIdState(BOXARM) is ARMING_FLAG(ARMED).
        armed: mode_flags & 1 != 0,
        arming_disable_flags,
    })
}

/// Decodes MSP_MOTOR: 8 × u16 motor outputs in external units (0 for a disabled motor) (msp.c).
pub fn parse_motor(p: &[u8]) -> Option<[u16; 8]> {
    let mut m = [0u16; 8];
    for (i, slot) in m.iter_mut().enumerate() {
        *slot = le16(p, 2 * i)?;
    }
    Some(m)
}

/// Answer of MSP_MOTOR_TELEMETRY (the fields the bridge uses).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MotorTelemetry {
    /// Motors reported (getMotorCount(), at most MAX_SUPPORTED_MOTORS = 8; clamped to 8).
    pub count: u8,
    /// Mechanical rpm per motor (DShot telemetry, else ESC sensor, else 0); 0 past `count`.
    pub rpm: [u32; 8],
    /// Invalid telemetry packets per motor in 0.01 % (10000 = 100.00 %: no telemetry); 0 past `count`.
    pub invalid_pct: [u16; 8],
}

/// Decodes MSP_MOTOR_TELEMETRY (msp.c): u8 motor count, then per motor 13 bytes: u32 rpm, u16 invalid
/// percent (0.01 %), u8 ESC temperature (°C), u16 ESC voltage, u16 ESC current, u16 ESC consumption (mAh).
/// `None` unless every record of the first (up to 8) motors is complete.
pub fn parse_motor_telemetry(p: &[u8]) -> Option<MotorTelemetry> {
    const RECORD: usize = 13;
    let count = (*p.first()?).min(8);
    let mut t = MotorTelemetry { count, rpm: [0; 8], invalid_pct: [0; 8] };
    for i in 0..count as usize {
        let base = 1 + RECORD * i;
        p.get(base..base + RECORD)?;
        t.rpm[i] = le32(p, base)?;
        t.invalid_pct[i] = le16(p, base + 4)?;
    }
    Some(t)
}

/// Builds the MSP_SET_MOTOR payload: 8 × u16 LE. Betaflight reads getMotorCount() of them into
/// motor_disarmed[], which drives the motors only while disarmed (msp.c, mixer.c).
pub fn set_motor_payload(values: &[u16; 8]) -> [u8; 16] {
    let mut p = [0u8; 16];
    for (chunk, v) in p.chunks_exact_mut(2).zip(values) {
        chunk.copy_from_slice(&v.to_le_bytes());
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame as returned, owned, with the index of the byte whose push returned it.
    #[derive(Debug, Clone, PartialEq, Eq)]
    struct Got {
        at: usize,
        version: MspVersion,
        direction: Direction,
        cmd: u16,
        payload: Vec<u8>,
    }

    /// Feeds `bytes` one at a time, collecting every frame returned.
    fn feed(p: &mut MspParser, bytes: &[u8]) -> Vec<Got> {
        let mut out = Vec::new();
        for (at, &b) in bytes.iter().enumerate() {
            if let Some(f) = p.push(b) {
                out.push(Got {
                    at,
                    version: f.version,
                    direction: f.direction,
                    cmd: f.cmd,
                    payload: f.payload.to_vec(),
                });
            }
        }
        out
    }

    /// Encodes a frame into a Vec (test helper).
    fn frame(v: MspVersion, dir: Direction, cmd: u16, payload: &[u8]) -> Vec<u8> {
        let mut out = vec![0u8; payload.len() + 16];
        let n = encode_frame(v, dir, cmd, payload, &mut out).unwrap();
        out.truncate(n);
        out
    }

    /// Parses `bytes` with a fresh parser and expects exactly one frame, ending at the last byte.
    fn only_frame(bytes: &[u8]) -> Got {
        let mut p = MspParser::new();
        let got = feed(&mut p, bytes);
        assert_eq!(got.len(), 1, "{got:?}");
        assert_eq!(got[0].at, bytes.len() - 1);
        assert_eq!((p.garbage_bytes, p.bad_checksums, p.oversize, p.frames), (0, 0, 0, 1));
        got[0].clone()
    }

    fn counters(p: &MspParser) -> (u64, u64, u64, u64) {
        (p.garbage_bytes, p.bad_checksums, p.oversize, p.frames)
    }

    const SITL_API_VERSION: &[u8] = &[0x24, 0x4d, 0x3e, 0x03, 0x01, 0x00, 0x01, 0x2f, 0x2c];
    const SITL_STATUS: &[u8] = &[
        0x24, 0x4d, 0x3e, 0x19, 0x65, 0x9c, 0x00, 0x00, 0x00, 0x23, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00,
        0x00, 0x00, 0x00, 0x1d, 0x04, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x04, 0xdf,
    ];

    // ------------------------------------------------------------ vectors

    #[test]
    fn v1_api_version_request_vector() {
        let mut out = [0u8; MAX_REQUEST];
        let n = encode_request(MspVersion::V1, MSP_API_VERSION, &[], &mut out).unwrap();
        assert_eq!(&out[..n], b"$M<\x00\x01\x01");
    }

    #[test]
    fn v2_request_vectors() {
        // CRC over flag 00, cmd 01 00, size 00 00. 0x45 and 0x8f were also computed with an
        // independent bitwise CRC-8/DVB-S2 in Python when writing this test.
        let mut out = [0u8; MAX_REQUEST];
        let n = encode_request(MspVersion::V2, MSP_API_VERSION, &[], &mut out).unwrap();
        let want_crc = reference_crc(&[0, 1, 0, 0, 0]);
        assert_eq!(&out[..n], &[b'$', b'X', b'<', 0, 1, 0, 0, 0, want_crc]);
        assert_eq!(want_crc, 0x45);
        let n = encode_request(MspVersion::V2, 100, &[], &mut out).unwrap();
        assert_eq!(&out[..n], b"$X<\x00\x64\x00\x00\x00\x8f");
    }

    #[test]
    fn sitl_api_version_answer() {
        let g = only_frame(SITL_API_VERSION);
        assert_eq!((g.version, g.direction, g.cmd), (MspVersion::V1, Direction::Answer, MSP_API_VERSION));
        assert_eq!(g.payload, [0x00, 0x01, 0x2f]);
        assert_eq!(parse_api_version(&g.payload), Some(ApiVersion { protocol: 0, major: 1, minor: 47 }));
        assert_eq!(parse_api_version(&g.payload[..2]), None);
        // Our encoder writes the same bytes Betaflight sent.
        assert_eq!(frame(MspVersion::V1, Direction::Answer, 1, &[0, 1, 0x2f]), SITL_API_VERSION);
    }

    #[test]
    fn fc_variant_answer() {
        let g = only_frame(b"$M>\x04\x02BTFL\x1a");
        assert_eq!(g.cmd, MSP_FC_VARIANT);
        assert_eq!(parse_fc_variant(&g.payload), Some(*b"BTFL"));
        assert_eq!(parse_fc_variant(b"BTF"), None);
    }

    #[test]
    fn motor_config_payload() {
        let p = [0x00, 0x00, 0xd0, 0x07, 0xe8, 0x03, 0x04, 0x0e, 0x00, 0x00];
        let want = MotorConfig {
            min_throttle: 0,
            max_throttle: 2000,
            min_command: 1000,
            motor_count: Some(4),
            pole_count: Some(14),
            dshot_telemetry: Some(false),
            esc_sensor: Some(false),
        };
        assert_eq!(parse_motor_config(&p), Some(want));
        // Older firmware (before API 1.42): only the three u16.
        let old = MotorConfig { motor_count: None, pole_count: None, dshot_telemetry: None, esc_sensor: None, ..want };
        assert_eq!(parse_motor_config(&p[..6]), Some(old));
        assert_eq!(parse_motor_config(&p[..5]), None);
        let on = parse_motor_config(&[0, 0, 0xd0, 7, 0xe8, 3, 2, 12, 1, 1]).unwrap();
        assert_eq!(
            (on.motor_count, on.pole_count, on.dshot_telemetry, on.esc_sensor),
            (Some(2), Some(12), Some(true), Some(true))
        );
    }

    #[test]
    fn sitl_status_answer() {
        let g = only_frame(SITL_STATUS);
        assert_eq!((g.cmd, g.payload.len()), (MSP_STATUS, 25));
        // 9c 00 cycle time 156 µs | 00 00 i2c errors | 23 00 sensors acc+baro+gyro | 00 00 00 00 mode flags
        // | 00 PID profile | 00 00 system load | 00 00 gyro cycle time | 00 extra flag bytes
        // | 1d arming-disable flag count 29 | 04 01 00 00 flags RX_FAILSAFE (bit 2) + ANGLE (bit 8)
        // | 00 config state | 00 00 CPU temperature | 04 rate profile count.
        let s = parse_status(&g.payload).unwrap();
        let want = Status {
            cycle_time_us: 156,
            i2c_errors: 0,
            sensors: 0x23,
            mode_flags: 0,
            pid_profile: 0,
            armed: false,
            arming_disable_flags: Some((1 << 2) | (1 << 8)),
        };
        assert_eq!(s, want);
        // ARMING_DISABLE_FLAGS_COUNT of 4.6.
        assert_eq!(g.payload[16], 29);
        // Truncated: no tail -> no arming-disable flags; below 11 bytes -> None.
        assert_eq!(parse_status(&g.payload[..11]).unwrap().arming_disable_flags, None);
        assert_eq!(parse_status(&g.payload[..20]).unwrap().arming_disable_flags, None);
        assert_eq!(parse_status(&g.payload[..21]), Some(want));
        assert_eq!(parse_status(&g.payload[..10]), None);
    }

    #[test]
    fn status_armed_with_extra_flag_bytes() {
        // Armed (bit 0), ANGLE box (bit 1), 2 extra flag bytes, arming-disable flags 0x1000_0001.
        let mut p = vec![0xe8, 0x03, 1, 0, 0x21, 0, 0x03, 0, 0, 0x80, 2, 5, 0, 0, 0];
        p.extend_from_slice(&[2, 0xaa, 0xbb, 29]);
        p.extend_from_slice(&0x1000_0001u32.to_le_bytes());
        p.extend_from_slice(&[0, 0, 0, 4]);
        let s = parse_status(&p).unwrap();
        assert_eq!((s.cycle_time_us, s.i2c_errors, s.sensors, s.pid_profile), (1000, 1, 0x21, 2));
        assert_eq!(s.mode_flags, 0x8000_0003);
        assert!(s.armed);
        assert_eq!(s.arming_disable_flags, Some(0x1000_0001));
        // Only bit 0 means armed.
        p[6] = 0x02;
        assert!(!parse_status(&p).unwrap().armed);
    }

    #[test]
    fn set_motor_request_and_ack() {
        let payload = set_motor_payload(&[1000, 1100, 1000, 1000, 1000, 1000, 1000, 2000]);
        assert_eq!(payload[..4], [0xe8, 0x03, 0x4c, 0x04]);
        assert_eq!(payload[14..], [0xd0, 0x07]);
        let mut out = [0u8; MAX_REQUEST];
        let n = encode_request(MspVersion::V1, MSP_SET_MOTOR, &set_motor_payload(&[1000; 8]), &mut out).unwrap();
        // Eight identical u16 XOR to 0, so the checksum is size ^ cmd = 0x10 ^ 0xd6 = 0xc6.
        let mut want = b"$M<\x10\xd6".to_vec();
        want.extend_from_slice(&[0xe8, 0x03].repeat(8));
        want.push(0xc6);
        assert_eq!(&out[..n], &want[..]);
        let g = only_frame(b"$M>\x00\xd6\xd6");
        assert_eq!((g.direction, g.cmd, g.payload.len()), (Direction::Answer, MSP_SET_MOTOR, 0));
    }

    #[test]
    fn motor_answer() {
        let mut bytes = b"$M>\x10\x68".to_vec();
        bytes.extend_from_slice(&[0x4c, 0x04].repeat(4));
        bytes.extend_from_slice(&[0; 8]);
        bytes.push(0x78);
        let g = only_frame(&bytes);
        assert_eq!(g.cmd, MSP_MOTOR);
        assert_eq!(parse_motor(&g.payload), Some([1100, 1100, 1100, 1100, 0, 0, 0, 0]));
        assert_eq!(parse_motor(&g.payload[..15]), None);
    }

    #[test]
    fn motor_telemetry_layout() {
        // count 2; per motor u32 rpm, u16 invalid %, u8 temp, u16 voltage, u16 current, u16 consumption.
        let mut p = vec![2u8];
        for (rpm, inv, temp) in [(12345u32, 250u16, 40u8), (70000, 10000, 41)] {
            p.extend_from_slice(&rpm.to_le_bytes());
            p.extend_from_slice(&inv.to_le_bytes());
            p.push(temp);
            p.extend_from_slice(&1600u16.to_le_bytes());
            p.extend_from_slice(&120u16.to_le_bytes());
            p.extend_from_slice(&33u16.to_le_bytes());
        }
        assert_eq!(p.len(), 1 + 2 * 13);
        let t = parse_motor_telemetry(&p).unwrap();
        assert_eq!(t.count, 2);
        assert_eq!(t.rpm, [12345, 70000, 0, 0, 0, 0, 0, 0]);
        assert_eq!(t.invalid_pct, [250, 10000, 0, 0, 0, 0, 0, 0]);
        assert_eq!(parse_motor_telemetry(&p[..p.len() - 1]), None);
        assert_eq!(parse_motor_telemetry(&[]), None);
        assert_eq!(parse_motor_telemetry(&[0]), Some(MotorTelemetry { count: 0, rpm: [0; 8], invalid_pct: [0; 8] }));
        // More than 8 motors claimed: clamped, needs the 8 first records only.
        let mut big = vec![9u8];
        for i in 0..8u32 {
            big.extend_from_slice(&(i * 100).to_le_bytes());
            big.extend_from_slice(&[7, 0, 0, 0, 0, 0, 0, 0, 0]);
        }
        let t = parse_motor_telemetry(&big).unwrap();
        assert_eq!((t.count, t.rpm[7], t.invalid_pct[3]), (8, 700, 7));
    }

    // ------------------------------------------------------------ CRC

    /// Bitwise CRC-8/DVB-S2, written from the definition (independent of the table).
    fn reference_crc(bytes: &[u8]) -> u8 {
        let mut crc = 0u8;
        for &b in bytes {
            crc ^= b;
            for _ in 0..8 {
                crc = if crc & 0x80 != 0 { (crc << 1) ^ 0xd5 } else { crc << 1 };
            }
        }
        crc
    }

    #[test]
    fn crc8_dvb_s2_known_values() {
        // By hand: crc(0, 0x01): 0x01 shifts left 7 times to 0x80 with no carry out; the 8th shift
        // carries out bit 7, so 0x00 ^ 0xD5 = 0xD5.
        assert_eq!(crc8_dvb_s2(0, 0x01), 0xd5);
        assert_eq!(crc8_dvb_s2(0, 0x00), 0x00);
        // Catalogue check value of CRC-8/DVB-S2 over "123456789".
        assert_eq!(b"123456789".iter().fold(0, |c, &b| crc8_dvb_s2(c, b)), 0xbc);
        assert_eq!(reference_crc(b"123456789"), 0xbc);
        // Every single step equals the bitwise definition (a step from `crc` over `b` is the CRC of
        // the one byte crc ^ b from 0).
        for crc in 0..=255u8 {
            for b in 0..=255u8 {
                assert_eq!(crc8_dvb_s2(crc, b), reference_crc(&[crc ^ b]), "{crc} {b}");
            }
        }
        // And longer runs agree too.
        let mut rng = Rng(7);
        for len in 0..100 {
            let bytes: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
            assert_eq!(bytes.iter().fold(0, |c, &b| crc8_dvb_s2(c, b)), reference_crc(&bytes));
        }
    }

    // ------------------------------------------------------------ encoding

    #[test]
    fn round_trip_all_directions_commands_and_lengths() {
        let dirs = [Direction::Request, Direction::Answer, Direction::Error];
        let mut p = MspParser::new();
        let mut n_frames = 0;
        for v in [MspVersion::V1, MspVersion::V2] {
            let cmds: &[u16] = match v {
                MspVersion::V1 => &[0, 1, 101, 139, 214, 254],
                MspVersion::V2 => &[0, 1, 214, 255, 256, 0x1001, 0x3002, 0xffff],
            };
            for dir in dirs {
                for &cmd in cmds {
                    for len in 0..=64usize {
                        let payload: Vec<u8> = (0..len).map(|i| (i * 37 + cmd as usize) as u8).collect();
                        let bytes = frame(v, dir, cmd, &payload);
                        assert_eq!(bytes.len(), len + if v == MspVersion::V1 { 6 } else { 9 });
                        let got = feed(&mut p, &bytes);
                        n_frames += 1;
                        let want = Got { at: bytes.len() - 1, version: v, direction: dir, cmd, payload };
                        assert_eq!(got, [want]);
                        if dir == Direction::Request {
                            let mut out = [0u8; MAX_REQUEST];
                            let n = encode_request(v, cmd, &got[0].payload, &mut out).unwrap();
                            assert_eq!(&out[..n], &bytes[..]);
                        }
                    }
                }
            }
        }
        assert_eq!(counters(&p), (0, 0, 0, n_frames));
    }

    #[test]
    fn encode_errors_and_short_buffers() {
        let mut out = [0u8; MAX_REQUEST];
        assert_eq!(encode_request(MspVersion::V1, 255, &[], &mut out), Err(EncodeError::CmdOutOfRange { cmd: 255 }));
        assert_eq!(encode_request(MspVersion::V1, 256, &[], &mut out), Err(EncodeError::CmdOutOfRange { cmd: 256 }));
        assert_eq!(
            encode_request(MspVersion::V2, 1, &[0; 65], &mut out),
            Err(EncodeError::PayloadTooLong { len: 65, max: 64 })
        );
        assert_eq!(encode_request(MspVersion::V2, 0xffff, &[0; 64], &mut out), Ok(MAX_REQUEST));
        assert_eq!(encode_request(MspVersion::V1, 254, &[0; 64], &mut out), Ok(70));
        let big = vec![0u8; 65536];
        let mut sink = vec![0u8; 70000];
        assert_eq!(
            encode_frame(MspVersion::V2, Direction::Answer, 1, &big, &mut sink),
            Err(EncodeError::PayloadTooLong { len: 65536, max: 65535 })
        );
        for v in [MspVersion::V1, MspVersion::V2] {
            let need = frame(v, Direction::Answer, 7, &[1, 2, 3]).len();
            for have in 0..need {
                let mut buf = vec![0u8; have];
                assert_eq!(
                    encode_frame(v, Direction::Answer, 7, &[1, 2, 3], &mut buf),
                    Err(EncodeError::OutTooShort { need, have })
                );
            }
        }
    }

    #[test]
    fn v1_jumbo_frames() {
        for len in [255usize, 256] {
            let payload: Vec<u8> = (0..len).map(|i| (i % 200) as u8).collect();
            let bytes = frame(MspVersion::V1, Direction::Answer, 116, &payload);
            // Betaflight's layout: size byte 255, cmd, real size u16 LE, payload, XOR of all after "$M>".
            assert_eq!(&bytes[..7], &[b'$', b'M', b'>', 255, 116, len as u8, (len >> 8) as u8]);
            assert_eq!(bytes.len(), 7 + len + 1);
            assert_eq!(*bytes.last().unwrap(), bytes[3..bytes.len() - 1].iter().fold(0, |a, b| a ^ b));
            let g = only_frame(&bytes);
            assert_eq!((g.version, g.cmd, g.payload), (MspVersion::V1, 116, payload));
        }
        assert_eq!(frame(MspVersion::V1, Direction::Answer, 1, &[0; 254])[3], 254);
    }

    #[test]
    fn msp_version_serde_as_integers() {
        assert_eq!(serde_json::to_string(&MspVersion::V1).unwrap(), "1");
        assert_eq!(serde_json::to_string(&MspVersion::V2).unwrap(), "2");
        assert_eq!(serde_json::from_str::<MspVersion>("2").unwrap(), MspVersion::V2);
        assert_eq!(serde_json::from_str::<MspVersion>("1").unwrap(), MspVersion::V1);
        assert!(serde_json::from_str::<MspVersion>("3").is_err());
        assert!(serde_json::from_str::<MspVersion>("\"V1\"").is_err());
        assert_eq!((MspVersion::V1.number(), MspVersion::V2.number()), (1, 2));
    }

    // ------------------------------------------------------------ parser robustness

    #[test]
    fn garbage_before_and_between_frames_is_counted_exactly() {
        let mut p = MspParser::new();
        let mut s = b"hello".to_vec();
        s.extend_from_slice(SITL_API_VERSION);
        s.extend_from_slice(b"xy\x00\xff");
        s.extend_from_slice(b"$M>\x00\xd6\xd6");
        s.extend_from_slice(b"tail");
        let got = feed(&mut p, &s);
        assert_eq!(got.len(), 2);
        assert_eq!((got[0].at, got[0].cmd), (5 + 9 - 1, MSP_API_VERSION));
        assert_eq!((got[1].at, got[1].cmd), (5 + 9 + 4 + 6 - 1, MSP_SET_MOTOR));
        assert_eq!(counters(&p), (5 + 4 + 4, 0, 0, 2));
    }

    #[test]
    fn dollar_inside_garbage() {
        for (junk, garbage) in [
            (&b"ab$cd"[..], 5),
            (b"$", 1),
            (b"$$$", 3),
            (b"$M", 2),
            (b"$X", 2),
            (b"$M?", 3),
            (b"$X$", 3),
            (b"$M$M", 4),
            (b"$$M", 3),
            (b"M<\x00\x01\x01", 5),
        ] {
            let mut p = MspParser::new();
            let mut s = junk.to_vec();
            s.extend_from_slice(SITL_API_VERSION);
            let got = feed(&mut p, &s);
            assert_eq!(got.len(), 1, "{junk:?}");
            assert_eq!((got[0].at, got[0].payload.as_slice()), (s.len() - 1, &[0u8, 1, 0x2f][..]), "{junk:?}");
            assert_eq!(counters(&p), (garbage, 0, 0, 1), "{junk:?}");
        }
    }

    #[test]
    fn flipped_payload_bit_is_one_bad_checksum_and_the_next_frame_parses() {
        for v in [MspVersion::V1, MspVersion::V2] {
            for bit in 0..8 {
                let mut bad = frame(v, Direction::Answer, MSP_MOTOR, &set_motor_payload(&[1100; 8]));
                let at = bad.len() - 3;
                bad[at] ^= 1 << bit;
                let good = frame(v, Direction::Answer, MSP_STATUS, &SITL_STATUS[5..30]);
                let mut p = MspParser::new();
                let got = feed(&mut p, &[bad.clone(), good.clone()].concat());
                assert_eq!(got.len(), 1);
                assert_eq!((got[0].at, got[0].cmd), (bad.len() + good.len() - 1, MSP_STATUS));
                assert_eq!(counters(&p), (0, 1, 0, 1), "{v:?} bit {bit}");
            }
        }
    }

    #[test]
    fn corrupted_headers_followed_by_a_good_frame() {
        let good = SITL_API_VERSION;
        let base = frame(MspVersion::V1, Direction::Answer, MSP_MOTOR, &[0x4c, 0x04, 0x4c, 0x04]);
        let base2 = frame(MspVersion::V2, Direction::Answer, MSP_MOTOR, &[0x4c, 0x04, 0x4c, 0x04]);
        // (corrupted frame, expected garbage, expected bad checksums)
        let mut cases: Vec<(Vec<u8>, u64, u64)> = Vec::new();
        let with = |b: &[u8], i: usize, x: u8| {
            let mut c = b.to_vec();
            c[i] = x;
            c
        };
        let n1 = base.len() as u64;
        let n2 = base2.len() as u64;
        cases.push((with(&base, 0, b'#'), n1, 0)); // no '$': all garbage
        cases.push((with(&base, 1, b'Q'), n1, 0)); // bad magic
        cases.push((with(&base, 1, b'$'), n1, 0)); // magic replaced by '$' (followed by '>')
        cases.push((with(&base, 2, b'?'), n1, 0)); // bad direction
        cases.push((with(&base, 2, b'$'), n1, 0)); // direction replaced by '$' (followed by size 4)
        cases.push((with(&base, 3, 200), n1, 0)); // size grew: still open when the good frame ends
        cases.push((with(&base, 3, 255), n1, 0)); // size 255: a jumbo header that swallows bytes
        cases.push((with(&base, 3, 1), 3, 1)); // size shrank: completes early, bad; 3 bytes left over
        cases.push((with(&base, 4, 0x69), 0, 1)); // cmd changed: bad checksum
        cases.push((with(&base2, 7, 0x40), n2, 0)); // v2 size high byte: oversize start left open
        cases.push((with(&base2, 6, 0x30), n2, 0)); // v2 size low byte grew
        cases.push((with(&base2, 3, 1), 0, 1)); // v2 flag byte: CRC fails

        // Truncated frame (header only): it takes 4 bytes of the good frame as its payload, fails
        // its checksum (counted: it was the oldest open start), and the good frame still parses.
        cases.push((base[..5].to_vec(), 0, 1));
        cases.push((base2[..4].to_vec(), 4, 0)); // its size is read from the good frame: oversize, open
        for (i, (bad, garbage, bads)) in cases.iter().enumerate() {
            let mut p = MspParser::new();
            let s = [bad.as_slice(), good].concat();
            let got = feed(&mut p, &s);
            // Found at its very last byte: nothing after it is needed (a quiet line does not hide it).
            assert_eq!(got.len(), 1, "case {i}: {got:?}");
            assert_eq!((got[0].at, got[0].cmd), (s.len() - 1, MSP_API_VERSION), "case {i}");
            assert_eq!(counters(&p), (*garbage, *bads, 0, 1), "case {i}");
            // And the parser is back in step: a second good frame parses too.
            let more = feed(&mut p, good);
            assert_eq!(more.len(), 1, "case {i}");
            assert_eq!(counters(&p), (*garbage, *bads, 0, 2), "case {i}");
        }
    }

    #[test]
    fn oversize_frames_are_skipped_and_the_next_frame_parses() {
        let big: Vec<u8> = (0..300u32).map(|i| (i % 31) as u8).collect();
        for v in [MspVersion::V1, MspVersion::V2] {
            let over = frame(v, Direction::Answer, 0x70, &big);
            let mut p = MspParser::new();
            let s = [over.clone(), b"zz".to_vec(), SITL_API_VERSION.to_vec()].concat();
            let got = feed(&mut p, &s);
            assert_eq!(got.len(), 1);
            assert_eq!(got[0].at, s.len() - 1);
            assert_eq!(counters(&p), (2, 0, 1, 1), "{v:?}");
            // Largest kept payload still parses.
            let max = frame(v, Direction::Answer, 0x70, &big[..MAX_PAYLOAD]);
            assert_eq!(feed(&mut p, &max).len(), 1);
            let one_more = frame(v, Direction::Answer, 0x70, &big[..MAX_PAYLOAD + 1]);
            assert_eq!(feed(&mut p, &one_more).len(), 0);
            assert_eq!(counters(&p), (2, 0, 2, 2), "{v:?}");
            // An oversize frame with a wrong checksum counts as a bad checksum.
            let mut broken = over.clone();
            let last = broken.len() - 1;
            broken[last] ^= 0x55;
            assert_eq!(feed(&mut p, &broken).len(), 0);
            assert_eq!(counters(&p), (2, 1, 2, 2), "{v:?}");
        }
    }

    #[test]
    fn error_answers_parse() {
        let bytes = frame(MspVersion::V2, Direction::Error, 0x3001, &[]);
        assert_eq!(&bytes[..3], b"$X!");
        let g = only_frame(&bytes);
        assert_eq!((g.direction, g.cmd), (Direction::Error, 0x3001));
        let g = only_frame(b"$M!\x00\x05\x05");
        assert_eq!((g.version, g.direction, g.cmd), (MspVersion::V1, Direction::Error, 5));
    }

    #[test]
    fn many_open_starts_do_not_hide_a_frame() {
        // 40 v2 headers that all declare 60000 bytes (oversize, never complete), then a good frame.
        let mut s = Vec::new();
        for _ in 0..40 {
            s.extend_from_slice(&[b'$', b'X', b'>', 0, 1, 0, 0x60, 0xea]);
        }
        s.extend_from_slice(SITL_API_VERSION);
        let mut p = MspParser::new();
        let got = feed(&mut p, &s);
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].at, s.len() - 1);
        assert_eq!(counters(&p), (40 * 8, 0, 0, 1));
    }

    #[test]
    fn a_valid_frame_nested_in_another_wins() {
        // The documented trade-off of following every start: an answer whose payload holds a complete
        // valid frame (a flight controller does not send one) yields the inner frame, not the outer.
        let payload = [SITL_API_VERSION, &[1, 2]].concat();
        let outer = frame(MspVersion::V1, Direction::Answer, 5, &payload);
        let mut p = MspParser::new();
        let got = feed(&mut p, &outer);
        assert_eq!(got.len(), 1);
        assert_eq!((got[0].at, got[0].cmd), (5 + SITL_API_VERSION.len() - 1, MSP_API_VERSION));
        // The outer header (5 bytes), its last two payload bytes and its checksum are garbage.
        assert_eq!(counters(&p), (8, 0, 0, 1));
    }

    #[test]
    fn a_bad_start_inside_an_open_frame_is_not_counted() {
        // The payload holds "$M>" size 0, cmd 5, checksum 0 (should be 5): that start completes with a
        // bad checksum while the real frame is still open, so it is not counted.
        let payload = [&b"ab$M>\x00\x05\x00"[..], &[7; 20]].concat();
        let outer = frame(MspVersion::V1, Direction::Answer, MSP_MOTOR, &payload);
        let mut p = MspParser::new();
        let got = feed(&mut p, &outer);
        assert_eq!(got.len(), 1);
        assert_eq!((got[0].at, got[0].payload.as_slice()), (outer.len() - 1, payload.as_slice()));
        assert_eq!(counters(&p), (0, 0, 0, 1));
    }

    #[test]
    fn when_all_slots_are_taken_an_oversize_start_is_given_up_first() {
        // A real frame whose payload holds 20 v2 headers declaring 60000 bytes each: 21 starts open
        // at once; the real (oldest) one must survive.
        let mut payload = Vec::new();
        for _ in 0..20 {
            payload.extend_from_slice(&[b'$', b'X', b'>', 0, 1, 0, 0x60, 0xea]);
        }
        payload.extend_from_slice(&[9; 40]);
        let outer = frame(MspVersion::V1, Direction::Answer, 0x70, &payload);
        let mut p = MspParser::new();
        let got = feed(&mut p, &outer);
        assert_eq!(got.len(), 1);
        assert_eq!((got[0].at, got[0].payload.as_slice()), (outer.len() - 1, payload.as_slice()));
        assert_eq!(counters(&p), (0, 0, 0, 1));
    }

    // ------------------------------------------------------------ random streams

    /// xorshift64* (deterministic noise for the tests).
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
        }
        fn below(&mut self, n: u64) -> u64 {
            self.next() % n
        }
        /// A byte, often one of the framing characters (to make many false starts).
        fn byte(&mut self) -> u8 {
            if self.below(10) < 3 {
                b"$MX<>!"[self.below(6) as usize]
            } else {
                self.next() as u8
            }
        }
    }

    /// Whole-buffer reference: the complete valid frame (end index, frame) starting at `s[0]`, if any.
    fn frame_at(s: &[u8]) -> Option<(usize, Got)> {
        let version = match s.get(1)? {
            b'M' => MspVersion::V1,
            b'X' => MspVersion::V2,
            _ => return None,
        };
        let direction = match s.get(2)? {
            b'<' => Direction::Request,
            b'>' => Direction::Answer,
            b'!' => Direction::Error,
            _ => return None,
        };
        let (hdr, cmd, size) = match version {
            MspVersion::V1 if *s.get(3)? == 255 => (4, *s.get(4)? as u16, u16::from_le_bytes([*s.get(5)?, *s.get(6)?])),
            MspVersion::V1 => (2, *s.get(4)? as u16, *s.get(3)? as u16),
            MspVersion::V2 => {
                (5, u16::from_le_bytes([*s.get(4)?, *s.get(5)?]), u16::from_le_bytes([*s.get(6)?, *s.get(7)?]))
            }
        };
        let size = size as usize;
        let end = 3 + hdr + size; // index of the checksum byte
        let covered = s.get(3..end)?;
        let check = match version {
            MspVersion::V1 => covered.iter().fold(0, |a, b| a ^ b),
            MspVersion::V2 => reference_crc(covered),
        };
        if size > MAX_PAYLOAD || *s.get(end)? != check {
            return None;
        }
        Some((end, Got { at: end, version, direction, cmd, payload: s[3 + hdr..end].to_vec() }))
    }

    /// Whole-buffer reference of the parser's rule: valid frames by end; one is returned unless it
    /// started before the end of the frame returned before it (then it overlapped that frame).
    fn reference_frames(s: &[u8]) -> Vec<(usize, Got)> {
        let mut all: Vec<(usize, Got)> = (0..s.len())
            .filter(|&i| s[i] == b'$')
            .filter_map(|i| frame_at(&s[i..]).map(|(end, g)| (i, Got { at: i + end, ..g })))
            .collect();
        all.sort_by_key(|(start, g)| (g.at, *start));
        let mut out = Vec::new();
        let mut next_free = 0;
        for (start, g) in all {
            if start >= next_free {
                next_free = g.at + 1;
                out.push((start, g));
            }
        }
        out
    }

    #[test]
    fn random_streams_with_frames_match_the_reference() {
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        let mut s = Vec::new();
        let mut inserted: Vec<(usize, Got)> = Vec::new();
        for _ in 0..3000 {
            for _ in 0..rng.below(300) {
                s.push(rng.byte());
            }
            let v = if rng.below(2) == 0 { MspVersion::V1 } else { MspVersion::V2 };
            let dir = [Direction::Request, Direction::Answer, Direction::Error][rng.below(3) as usize];
            let cmd = match v {
                MspVersion::V1 => rng.below(255) as u16,
                MspVersion::V2 => rng.next() as u16,
            };
            let payload: Vec<u8> = (0..rng.below(65)).map(|_| rng.byte()).collect();
            let bytes = frame(v, dir, cmd, &payload);
            let start = s.len();
            s.extend_from_slice(&bytes);
            inserted.push((start, Got { at: s.len() - 1, version: v, direction: dir, cmd, payload }));
        }
        let mut p = MspParser::new();
        let got = feed(&mut p, &s);
        let want = reference_frames(&s);
        // Byte-at-a-time streaming agrees exactly with the whole-buffer reference.
        assert_eq!(got.len(), want.len());
        for (g, (_, w)) in got.iter().zip(&want) {
            assert_eq!(g, w);
        }
        assert_eq!(p.frames, got.len() as u64);
        assert!(p.garbage_bytes < s.len() as u64);
        // Every inserted frame is found, unless an accidental valid frame made of noise bytes ended
        // inside it (the only way to overlap it: inserted frames do not overlap each other).
        let mut missed = 0;
        for (start, ins) in &inserted {
            if got.contains(ins) {
                continue;
            }
            missed += 1;
            let hidden_by = want
                .iter()
                .any(|(_, w)| w.at >= *start && w.at <= ins.at && w != ins && !inserted.iter().any(|(_, i)| i == w));
            assert!(hidden_by, "inserted frame at {start} lost: {ins:?}");
        }
        let accidental = got.iter().filter(|g| !inserted.iter().any(|(_, i)| i == *g)).count();
        assert!(missed <= accidental, "{missed} missed, {accidental} accidental");
        assert!(missed * 100 <= inserted.len(), "{missed} of {} missed", inserted.len());
        eprintln!("{} inserted, {missed} missed, {accidental} accidental, {:?}", inserted.len(), counters(&p));
        assert!(p.bad_checksums > 0 && p.oversize + p.bad_checksums > 0);
    }

    #[test]
    fn pure_noise_never_panics_and_closes_every_start() {
        let mut rng = Rng(12345);
        let mut p = MspParser::new();
        let mut n = 0u64;
        for _ in 0..200_000 {
            let _ = p.push(rng.byte());
            n += 1;
        }
        // Close every open start with plain garbage long enough to outlast any declared size.
        for _ in 0..70_000 {
            let _ = p.push(0);
            n += 1;
        }
        assert_eq!(p.n_open, 0);
        // Good frames made of noise are rare; false starts are many.
        assert!(p.frames < 20, "{}", p.frames);
        assert!(p.bad_checksums > 0, "{}", p.bad_checksums);
        assert!(p.garbage_bytes <= n);
    }
}
