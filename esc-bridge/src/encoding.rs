//! Output encodings of the two motor commands, behind one trait: DShot (to a
//! DShot-generating MCU over serial), MSP `MSP_SET_MOTOR` (to a Betaflight-style
//! flight controller over serial) and PWM/OneShot125 pulse widths (to a
//! pulse-generating MCU over serial).
//!
//! Every codec is a pure function of its input, encodes into a caller-supplied
//! buffer (no allocation) and has a decoder, so the frames are tested by
//! round trip over their whole range and against hand-computed vectors.
//!
//! Serial framings (documented in `esc-bridge/README.md`):
//! - DShot: `0x44 ('D')`, flags (`rate/150` in bits 0–2: 1, 2 or 4; bit 7 =
//!   bidirectional), motor 1 frame (u16 big-endian), motor 2 frame (u16 BE),
//!   checksum = XOR of the flags and the four frame bytes: 7 bytes per tick.
//! - MSP v1: `$M<`, size 16, command 214, 8 × u16 little-endian (motors 3–8 = 1000),
//!   checksum = XOR of size, command and payload: 22 bytes per tick.
//! - PWM/OneShot125: `0x50 ('P')`, kind (1 = PWM, 2 = OneShot125), motor 1 pulse
//!   width in ns (u32 BE), motor 2 (u32 BE), checksum = XOR of the kind and the
//!   eight width bytes: 11 bytes per tick.

use serde::{Deserialize, Serialize};

/// Motors the framings for your own MCU carry ('D', 'P': Ω₁, Ω₂, the planar vehicle's).
pub const FRAMED_MOTORS: usize = 2;
/// Motors the bridge drives at most (Ω₁…Ω₄ in motor order: the quad's four over MSP; the planar
/// vehicle's two, motors 3 and 4 at motor stop).
pub const MOTORS: usize = 4;
/// Largest frame of any encoding (MSP: 22 bytes).
pub const MAX_FRAME: usize = 22;

/// What one motor is told in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motor {
    /// Motor stop (DShot command 0, the minimum pulse otherwise).
    Stop,
    /// Throttle as a fraction of the protocol's throttle range, in [0, 1].
    Throttle(f64),
}

/// A frame that does not decode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// Fewer bytes than one frame.
    #[error("short frame: {have} of {need} bytes")]
    Short {
        /// Bytes available.
        have: usize,
        /// Bytes needed.
        need: usize,
    },
    /// The start bytes are not this encoding's.
    #[error("bad start byte(s) {0:02x?}")]
    BadStart(Vec<u8>),
    /// Checksum or CRC mismatch.
    #[error("checksum: computed {computed:#04x}, frame says {found:#04x}")]
    Checksum {
        /// What the payload gives.
        computed: u8,
        /// What the frame carries.
        found: u8,
    },
    /// A field outside its protocol range.
    #[error("value {0} outside the protocol's range")]
    Range(u32),
}

/// Which protocol the ESCs speak.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
#[value(rename_all = "lower")]
pub enum Protocol {
    /// DShot150 ('D' framing for your own MCU: no device answers it).
    Dshot150,
    /// DShot300 ('D' framing for your own MCU: no device answers it).
    Dshot300,
    /// DShot600 ('D' framing for your own MCU: no device answers it).
    Dshot600,
    /// MSP_SET_MOTOR to a flight controller (Betaflight), request and answer: the default.
    #[default]
    Msp,
    /// PWM 1000–2000 µs ('P' framing for your own MCU: no device answers it).
    Pwm,
    /// OneShot125, 125–250 µs ('P' framing for your own MCU: no device answers it).
    Oneshot125,
}

impl Protocol {
    /// Lower-case name as in `esc.toml` and `--protocol`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Dshot150 => "dshot150",
            Self::Dshot300 => "dshot300",
            Self::Dshot600 => "dshot600",
            Self::Msp => "msp",
            Self::Pwm => "pwm",
            Self::Oneshot125 => "oneshot125",
        }
    }

    /// What the line is: a flight controller that answers, or a framing for your own MCU.
    pub fn line_note(self) -> &'static str {
        match self {
            Self::Msp => "MSP request and answer with a flight controller: a frame counts as applied when acknowledged",
            _ => {
                "a framing for your own MCU: no device shipped with quadstep reads it and nothing acknowledges \
                  these frames, so written is all that is known"
            }
        }
    }

    /// Whether the device at the other end answers (MSP).
    pub fn answers(self) -> bool {
        self == Self::Msp
    }

    /// All protocols.
    pub const ALL: [Protocol; 6] =
        [Self::Dshot150, Self::Dshot300, Self::Dshot600, Self::Msp, Self::Pwm, Self::Oneshot125];

    /// The encoder of this protocol (`bidirectional` applies to DShot only).
    pub fn encoder(self, bidirectional: bool) -> Box<dyn Encoder> {
        match self {
            Self::Dshot150 => Box::new(Dshot { rate: 150, bidirectional }),
            Self::Dshot300 => Box::new(Dshot { rate: 300, bidirectional }),
            Self::Dshot600 => Box::new(Dshot { rate: 600, bidirectional }),
            Self::Msp => Box::new(Msp::default()),
            Self::Pwm => Box::new(Pulse::Pwm),
            Self::Oneshot125 => Box::new(Pulse::Oneshot125),
        }
    }
}

/// One output encoding: motor commands → protocol values → serial frame, and back.
pub trait Encoder: Send {
    /// The protocol.
    fn protocol(&self) -> Protocol;
    /// Bytes of one frame on the serial line.
    fn frame_len(&self) -> usize;
    /// The protocol value of a motor command (DShot 0 or 48–2047, MSP 1000–2000, pulse width ns).
    fn value(&self, m: Motor) -> u32;
    /// Whether a protocol value is the motor-stop value.
    fn is_stop(&self, v: u32) -> bool;
    /// Encodes one frame of protocol values into `out`; returns its length.
    fn encode(&self, values: [u32; FRAMED_MOTORS], out: &mut [u8; MAX_FRAME]) -> usize;
    /// Decodes the frame at the start of `bytes` into its protocol values.
    fn decode(&self, bytes: &[u8]) -> Result<[u32; FRAMED_MOTORS], FrameError>;
}

/// Rounds a throttle fraction onto `lo..=hi` (NaN → `lo`).
#[inline]
fn scale(frac: f64, lo: u32, hi: u32) -> u32 {
    let f = if frac.is_nan() { 0.0 } else { frac.clamp(0.0, 1.0) };
    lo + (f * (hi - lo) as f64).round() as u32
}

// ---------------------------------------------------------------- DShot

/// DShot motor-stop command.
pub const DSHOT_STOP: u16 = 0;
/// Lowest DShot throttle value (0–47 are commands).
pub const DSHOT_MIN_THROTTLE: u16 = 48;
/// Highest DShot throttle value (11 bits).
pub const DSHOT_MAX_THROTTLE: u16 = 2047;

/// The 4-bit DShot CRC of a 12-bit packet `(value << 1) | telemetry`: XOR of its
/// three nibbles, inverted for bidirectional DShot.
#[inline]
pub fn dshot_crc(packet12: u16, bidirectional: bool) -> u16 {
    let c = (packet12 ^ (packet12 >> 4) ^ (packet12 >> 8)) & 0xF;
    if bidirectional {
        !c & 0xF
    } else {
        c
    }
}

/// The 16-bit DShot frame of an 11-bit value (values above 2047 are masked to 11 bits).
#[inline]
pub fn dshot_frame(value: u16, telemetry: bool, bidirectional: bool) -> u16 {
    let packet = ((value & 0x7FF) << 1) | telemetry as u16;
    (packet << 4) | dshot_crc(packet, bidirectional)
}

/// Value and telemetry bit of a 16-bit DShot frame, checking its CRC.
pub fn dshot_parse(frame: u16, bidirectional: bool) -> Result<(u16, bool), FrameError> {
    let packet = frame >> 4;
    let crc = dshot_crc(packet, bidirectional);
    if crc != frame & 0xF {
        return Err(FrameError::Checksum { computed: crc as u8, found: (frame & 0xF) as u8 });
    }
    Ok((packet >> 1, packet & 1 == 1))
}

/// DShot at `rate` kbit/s to an MCU that generates the DShot signal from the serial frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dshot {
    /// 150, 300 or 600.
    pub rate: u16,
    /// Bidirectional DShot (inverted CRC).
    pub bidirectional: bool,
}

impl Dshot {
    fn flags(&self) -> u8 {
        (self.rate / 150) as u8 | if self.bidirectional { 0x80 } else { 0 }
    }
}

impl Encoder for Dshot {
    fn protocol(&self) -> Protocol {
        match self.rate {
            150 => Protocol::Dshot150,
            300 => Protocol::Dshot300,
            _ => Protocol::Dshot600,
        }
    }
    fn frame_len(&self) -> usize {
        7
    }
    fn value(&self, m: Motor) -> u32 {
        match m {
            Motor::Stop => DSHOT_STOP as u32,
            Motor::Throttle(f) => scale(f, DSHOT_MIN_THROTTLE as u32, DSHOT_MAX_THROTTLE as u32),
        }
    }
    fn is_stop(&self, v: u32) -> bool {
        v == DSHOT_STOP as u32
    }
    fn encode(&self, values: [u32; FRAMED_MOTORS], out: &mut [u8; MAX_FRAME]) -> usize {
        out[0] = b'D';
        out[1] = self.flags();
        for (i, v) in values.iter().enumerate() {
            // Telemetry bit 0: the bridge sends throttle and motor stop only.
            let f = dshot_frame(*v as u16, false, self.bidirectional);
            out[2 + 2 * i..4 + 2 * i].copy_from_slice(&f.to_be_bytes());
        }
        out[6] = out[1..6].iter().fold(0, |a, b| a ^ b);
        7
    }
    fn decode(&self, b: &[u8]) -> Result<[u32; FRAMED_MOTORS], FrameError> {
        if b.len() < 7 {
            return Err(FrameError::Short { have: b.len(), need: 7 });
        }
        if b[0] != b'D' || b[1] != self.flags() {
            return Err(FrameError::BadStart(b[..2].to_vec()));
        }
        let x = b[1..6].iter().fold(0, |a, b| a ^ b);
        if x != b[6] {
            return Err(FrameError::Checksum { computed: x, found: b[6] });
        }
        let mut v = [0u32; FRAMED_MOTORS];
        for (i, slot) in v.iter_mut().enumerate() {
            let (value, _telemetry) =
                dshot_parse(u16::from_be_bytes([b[2 + 2 * i], b[3 + 2 * i]]), self.bidirectional)?;
            *slot = value as u32;
        }
        Ok(v)
    }
}

// ---------------------------------------------------------------- MSP

/// MSP command MSP_SET_MOTOR.
pub const MSP_SET_MOTOR: u8 = 214;
/// Motor slots of MSP_SET_MOTOR.
pub const MSP_MOTORS: usize = 8;
/// MSP motor value of a stopped (or unused) motor.
pub const MSP_STOP: u16 = 1000;
/// Highest MSP motor value.
pub const MSP_MAX: u16 = 2000;

/// Writes the MSP v1 frame of MSP_SET_MOTOR with 8 motor values (22 bytes).
pub fn msp_set_motor(values: &[u16; MSP_MOTORS], out: &mut [u8; MAX_FRAME]) {
    out[0] = b'$';
    out[1] = b'M';
    out[2] = b'<';
    out[3] = (2 * MSP_MOTORS) as u8;
    out[4] = MSP_SET_MOTOR;
    for (i, v) in values.iter().enumerate() {
        out[5 + 2 * i..7 + 2 * i].copy_from_slice(&v.to_le_bytes());
    }
    out[21] = out[3..21].iter().fold(0, |a, b| a ^ b);
}

/// Parses an MSP v1 MSP_SET_MOTOR frame, checking header, size, command and checksum.
pub fn msp_parse_set_motor(b: &[u8]) -> Result<[u16; MSP_MOTORS], FrameError> {
    if b.len() < 22 {
        return Err(FrameError::Short { have: b.len(), need: 22 });
    }
    if &b[..5] != b"$M<\x10\xd6" {
        return Err(FrameError::BadStart(b[..5].to_vec()));
    }
    let x = b[3..21].iter().fold(0, |a, b| a ^ b);
    if x != b[21] {
        return Err(FrameError::Checksum { computed: x, found: b[21] });
    }
    let mut v = [0u16; MSP_MOTORS];
    for (i, slot) in v.iter_mut().enumerate() {
        *slot = u16::from_le_bytes([b[5 + 2 * i], b[6 + 2 * i]]);
    }
    Ok(v)
}

/// MSP_SET_MOTOR to a Betaflight-style flight controller: motors 1 and 2, the rest at motor stop.
///
/// The throttle range is the board's (`MSP_MOTOR_CONFIG`: mincommand = motor stop = 0 %,
/// maxthrottle = 100 %), 1000–2000 by default.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Msp {
    /// Motor stop and 0 % throttle.
    pub lo: u16,
    /// 100 % throttle.
    pub hi: u16,
}

impl Default for Msp {
    fn default() -> Self {
        Self { lo: MSP_STOP, hi: MSP_MAX }
    }
}

impl Encoder for Msp {
    fn protocol(&self) -> Protocol {
        Protocol::Msp
    }
    fn frame_len(&self) -> usize {
        22
    }
    fn value(&self, m: Motor) -> u32 {
        match m {
            Motor::Stop => self.lo as u32,
            Motor::Throttle(f) => scale(f, self.lo as u32, self.hi as u32),
        }
    }
    fn is_stop(&self, v: u32) -> bool {
        v == self.lo as u32
    }
    fn encode(&self, values: [u32; FRAMED_MOTORS], out: &mut [u8; MAX_FRAME]) -> usize {
        let mut all = [self.lo; MSP_MOTORS];
        for (slot, v) in all.iter_mut().zip(values) {
            *slot = v.clamp(self.lo as u32, self.hi as u32) as u16;
        }
        msp_set_motor(&all, out);
        22
    }
    fn decode(&self, b: &[u8]) -> Result<[u32; FRAMED_MOTORS], FrameError> {
        let v = msp_parse_set_motor(b)?;
        if let Some(bad) = v.iter().find(|&&x| !(self.lo..=self.hi).contains(&x)) {
            return Err(FrameError::Range(*bad as u32));
        }
        Ok([v[0] as u32, v[1] as u32])
    }
}

// ---------------------------------------------------------------- PWM / OneShot125

/// Pulse-width protocols: the frame carries the pulse widths (ns) an MCU generates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pulse {
    /// 1000–2000 µs.
    Pwm,
    /// 125–250 µs.
    Oneshot125,
}

impl Pulse {
    /// Shortest and longest pulse (ns); the shortest is also motor stop.
    pub fn range_ns(self) -> (u32, u32) {
        match self {
            Self::Pwm => (1_000_000, 2_000_000),
            Self::Oneshot125 => (125_000, 250_000),
        }
    }
    fn kind(self) -> u8 {
        match self {
            Self::Pwm => 1,
            Self::Oneshot125 => 2,
        }
    }
}

impl Encoder for Pulse {
    fn protocol(&self) -> Protocol {
        match self {
            Self::Pwm => Protocol::Pwm,
            Self::Oneshot125 => Protocol::Oneshot125,
        }
    }
    fn frame_len(&self) -> usize {
        11
    }
    fn value(&self, m: Motor) -> u32 {
        let (lo, hi) = self.range_ns();
        match m {
            Motor::Stop => lo,
            Motor::Throttle(f) => scale(f, lo, hi),
        }
    }
    fn is_stop(&self, v: u32) -> bool {
        v == self.range_ns().0
    }
    fn encode(&self, values: [u32; FRAMED_MOTORS], out: &mut [u8; MAX_FRAME]) -> usize {
        let (lo, hi) = self.range_ns();
        out[0] = b'P';
        out[1] = self.kind();
        for (i, v) in values.iter().enumerate() {
            out[2 + 4 * i..6 + 4 * i].copy_from_slice(&(*v).clamp(lo, hi).to_be_bytes());
        }
        out[10] = out[1..10].iter().fold(0, |a, b| a ^ b);
        11
    }
    fn decode(&self, b: &[u8]) -> Result<[u32; FRAMED_MOTORS], FrameError> {
        if b.len() < 11 {
            return Err(FrameError::Short { have: b.len(), need: 11 });
        }
        if b[0] != b'P' || b[1] != self.kind() {
            return Err(FrameError::BadStart(b[..2].to_vec()));
        }
        let x = b[1..10].iter().fold(0, |a, b| a ^ b);
        if x != b[10] {
            return Err(FrameError::Checksum { computed: x, found: b[10] });
        }
        let (lo, hi) = self.range_ns();
        let mut v = [0u32; FRAMED_MOTORS];
        for (i, slot) in v.iter_mut().enumerate() {
            let w = u32::from_be_bytes([b[2 + 4 * i], b[3 + 4 * i], b[4 + 4 * i], b[5 + 4 * i]]);
            if !(lo..=hi).contains(&w) {
                return Err(FrameError::Range(w));
            }
            *slot = w;
        }
        Ok(v)
    }
}

/// Splits a byte stream into frames of `enc` (stops at the first bad or incomplete frame).
pub fn decode_stream(enc: &dyn Encoder, bytes: &[u8]) -> Result<Vec<[u32; FRAMED_MOTORS]>, (usize, FrameError)> {
    let n = enc.frame_len();
    let mut out = Vec::with_capacity(bytes.len() / n);
    let mut at = 0;
    while at < bytes.len() {
        out.push(enc.decode(&bytes[at..]).map_err(|e| (at, e))?);
        at += n;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cli_names_are_the_esc_toml_names() {
        use clap::ValueEnum;
        for p in Protocol::ALL {
            assert_eq!(p.to_possible_value().unwrap().get_name(), p.name());
        }
        assert_eq!(Protocol::value_variants(), &Protocol::ALL);
    }

    #[test]
    fn dshot_known_vectors_computed_by_hand() {
        // 1046, telemetry 0: packet = 1046 << 1 = 2092 = 0x82C; nibbles 8, 2, C;
        // 8 ^ 2 = A, A ^ C = 6 → CRC 0x6, frame 0x82C6 (not 0x82C3).
        assert_eq!(dshot_frame(1046, false, false), 0x82C6);
        // Bidirectional: CRC inverted, !6 & F = 9 → 0x82C9.
        assert_eq!(dshot_frame(1046, false, true), 0x82C9);
        // 48 (lowest throttle): packet 96 = 0x060; 0 ^ 6 ^ 0 = 6 → 0x0606.
        assert_eq!(dshot_frame(48, false, false), 0x0606);
        // 0 (motor stop): packet 0, CRC 0 → 0x0000; bidirectional CRC F → 0x000F.
        assert_eq!(dshot_frame(0, false, false), 0x0000);
        assert_eq!(dshot_frame(0, false, true), 0x000F);
        // 2047 (full): packet 4094 = 0xFFE; F ^ F ^ E = E → 0xFFEE.
        assert_eq!(dshot_frame(2047, false, false), 0xFFEE);
        // 47 with telemetry 1: packet 95 = 0x05F; 0 ^ 5 ^ F = A → 0x05FA.
        assert_eq!(dshot_frame(47, true, false), 0x05FA);
        // 1000 with telemetry 1: packet 2001 = 0x7D1; 7 ^ D = A, A ^ 1 = B → 0x7D1B.
        assert_eq!(dshot_frame(1000, true, false), 0x7D1B);
        assert_eq!(dshot_crc(0x82C, false), 0x6);
        assert_eq!(dshot_crc(0x82C, true), 0x9);
    }

    #[test]
    fn dshot_decode_of_encode_is_identity_over_the_whole_range() {
        for bidir in [false, true] {
            for telem in [false, true] {
                for v in 0..=2047u16 {
                    let f = dshot_frame(v, telem, bidir);
                    assert_eq!(dshot_parse(f, bidir), Ok((v, telem)), "v {v} telem {telem} bidir {bidir}");
                    // The other CRC convention never accepts it (a normal and a bidirectional CRC
                    // differ in all four bits).
                    assert!(dshot_parse(f, !bidir).is_err());
                    // A flipped bit in the payload is caught.
                    assert!(dshot_parse(f ^ 0x0010, bidir).is_err());
                }
            }
        }
        for rate in [150, 300, 600] {
            for bidir in [false, true] {
                let e = Dshot { rate, bidirectional: bidir };
                let mut buf = [0u8; MAX_FRAME];
                for v in (0..=2047u32).step_by(1) {
                    let w = 2047 - v;
                    assert_eq!(e.encode([v, w], &mut buf), 7);
                    assert_eq!(e.decode(&buf[..7]), Ok([v, w]));
                }
            }
        }
    }

    #[test]
    fn dshot_serial_framing_and_values() {
        let e = Dshot { rate: 600, bidirectional: false };
        let mut b = [0u8; MAX_FRAME];
        e.encode([1046, 48], &mut b);
        // 'D', flags 600/150 = 4, 0x82C6, 0x0606, XOR(04, 82, C6, 06, 06) = 04^82=86, 86^C6=40, 40^06=46, 46^06=40.
        assert_eq!(&b[..7], &[0x44, 0x04, 0x82, 0xC6, 0x06, 0x06, 0x40]);
        assert_eq!(e.value(Motor::Stop), 0);
        assert_eq!(e.value(Motor::Throttle(0.0)), 48);
        assert_eq!(e.value(Motor::Throttle(1.0)), 2047);
        assert_eq!(e.value(Motor::Throttle(0.5)), 48 + 1000); // 0.5·1999 = 999.5 → 1000
        assert_eq!(e.value(Motor::Throttle(f64::NAN)), 48);
        assert!(e.is_stop(0) && !e.is_stop(48));
        let mut bad = b;
        bad[3] ^= 1;
        assert!(e.decode(&bad[..7]).is_err());
        let bd = Dshot { rate: 300, bidirectional: true };
        bd.encode([0, 0], &mut b);
        assert_eq!(&b[..7], &[0x44, 0x82, 0x00, 0x0F, 0x00, 0x0F, 0x82]);
    }

    #[test]
    fn msp_known_frames_and_checksum() {
        let mut b = [0u8; MAX_FRAME];
        msp_set_motor(&[1000; 8], &mut b);
        // 1000 = 0x03E8 → E8 03 LE; each pair XORs to EB, eight pairs cancel: checksum = 0x10 ^ 0xD6 = 0xC6.
        let mut want = vec![0x24, 0x4D, 0x3C, 0x10, 0xD6];
        for _ in 0..8 {
            want.extend([0xE8, 0x03]);
        }
        want.push(0xC6);
        assert_eq!(&b[..], &want[..]);
        // Motors 1500 (DC 05), 1200 (B0 04), rest 1000: payload XOR = D9 ^ B4 = 6D;
        // checksum = 10 ^ D6 ^ 6D = C6 ^ 6D = AB.
        Msp::default().encode([1500, 1200], &mut b);
        assert_eq!(&b[5..9], &[0xDC, 0x05, 0xB0, 0x04]);
        assert_eq!(b[21], 0xAB);
        assert_eq!(Msp::default().decode(&b), Ok([1500, 1200]));
        assert_eq!(Msp::default().value(Motor::Throttle(0.25)), 1250);
        assert_eq!(Msp::default().value(Motor::Stop), 1000);
        b[21] ^= 0xFF;
        assert!(matches!(Msp::default().decode(&b), Err(FrameError::Checksum { .. })));
    }

    #[test]
    fn msp_decode_of_encode_is_identity_over_the_whole_range() {
        let mut b = [0u8; MAX_FRAME];
        for v in 1000..=2000u32 {
            let w = 3000 - v;
            Msp::default().encode([v, w], &mut b);
            assert_eq!(Msp::default().decode(&b), Ok([v, w]));
            let all = msp_parse_set_motor(&b).unwrap();
            assert_eq!(&all[2..], &[1000; 6], "unused motors stay at 1000");
        }
    }

    #[test]
    fn pulse_widths_and_round_trip() {
        let mut b = [0u8; MAX_FRAME];
        for p in [Pulse::Pwm, Pulse::Oneshot125] {
            let (lo, hi) = p.range_ns();
            assert_eq!(p.value(Motor::Stop), lo);
            assert_eq!(p.value(Motor::Throttle(1.0)), hi);
            for v in (lo..=hi).step_by(((hi - lo) / 1000) as usize) {
                p.encode([v, hi + lo - v], &mut b);
                assert_eq!(p.decode(&b[..11]), Ok([v, hi + lo - v]));
            }
        }
        assert_eq!(Pulse::Pwm.value(Motor::Throttle(0.5)), 1_500_000); // 1500 µs
        assert_eq!(Pulse::Oneshot125.value(Motor::Throttle(0.5)), 187_500); // 187.5 µs
        Pulse::Oneshot125.encode([125_000, 250_000], &mut b);
        // 'P', 2, 0001E848, 0003D090, XOR(02, 00,01,E8,48, 00,03,D0,90).
        let x = [0x02u8, 0x00, 0x01, 0xE8, 0x48, 0x00, 0x03, 0xD0, 0x90].iter().fold(0, |a, b| a ^ b);
        assert_eq!(&b[..11], &[0x50, 0x02, 0x00, 0x01, 0xE8, 0x48, 0x00, 0x03, 0xD0, 0x90, x]);
    }

    #[test]
    fn stream_decoding_splits_frames() {
        let e = Protocol::Dshot600.encoder(false);
        let mut b = [0u8; MAX_FRAME];
        let mut s = Vec::new();
        for v in [0u32, 48, 1046, 2047] {
            let n = e.encode([v, v], &mut b);
            s.extend_from_slice(&b[..n]);
        }
        assert_eq!(decode_stream(&*e, &s).unwrap(), vec![[0, 0], [48, 48], [1046, 1046], [2047, 2047]]);
        assert!(decode_stream(&*e, &s[..10]).is_err());
    }
}
