//! Start-up against the flight controller: before the loop, the bridge asks the board
//! what it is and refuses what cannot work.
//!
//! `MSP_API_VERSION`, `MSP_FC_VARIANT`, `MSP_MOTOR_CONFIG` (the throttle range, mincommand
//! to maxthrottle, becomes the encoder's unless `esc.msp.range` sets one; fewer motors than
//! the vehicle needs is refused) and `MSP_STATUS` (an armed board is refused:
//! `MSP_SET_MOTOR` only acts while the flight controller is disarmed, as the configurator's
//! motor test). Each request waits for its answer up to the start-up time-out and a board
//! that does not answer is refused by name, never a hang.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::msp::{self, Direction, MspParser, MspVersion, MAX_REQUEST};
use crate::serial::ByteSink;

/// What the flight controller said at start-up (`esc.json`'s `board`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BoardInfo {
    /// `MSP_FC_VARIANT`, e.g. `BTFL`.
    pub variant: String,
    /// `MSP_API_VERSION` major.minor, e.g. `1.47`.
    pub api_version: String,
    /// Motors the board drives (`MSP_MOTOR_CONFIG`), if it says.
    pub motor_count: Option<u8>,
    /// `mincommand`: motor stop.
    pub min_command: u16,
    /// `maxthrottle`: full throttle.
    pub max_throttle: u16,
    /// Whether the board runs bidirectional DShot telemetry (rpm), if it says.
    pub dshot_telemetry: Option<bool>,
    /// The throttle range the bridge uses `[motor stop = 0 %, 100 %]`.
    pub range: [u16; 2],
    /// Where the range came from: `board` or `esc.toml`.
    pub range_from: String,
}

/// The board is refused.
#[derive(Debug, thiserror::Error)]
pub enum BoardError {
    /// No answer to a request within the start-up time-out.
    #[error(
        "the flight controller at {endpoint} did not answer {request} within {ms} ms (lockstep.startup_timeout_ms): \
         is it an MSP port (Betaflight: MSP enabled on that UART), at this baud rate?"
    )]
    Silent {
        /// The line.
        endpoint: String,
        /// The MSP request.
        request: &'static str,
        /// The time-out (ms).
        ms: u64,
    },
    /// The line failed during start-up.
    #[error("the line to {endpoint} failed during start-up: {}", describe(.cause))]
    Line {
        /// The line.
        endpoint: String,
        /// What failed (said in the message, so not chained as a source).
        cause: std::io::Error,
    },
    /// The board answered with an MSP error.
    #[error("the flight controller at {endpoint} refused {request} (an MSP error answer)")]
    Refused {
        /// The line.
        endpoint: String,
        /// The MSP request.
        request: &'static str,
    },
    /// The answer is too short for its command.
    #[error("the flight controller at {endpoint} answered {request} with {len} bytes, too few for it")]
    Malformed {
        /// The line.
        endpoint: String,
        /// The MSP request.
        request: &'static str,
        /// Payload bytes.
        len: usize,
    },
    /// The board is armed.
    #[error("the flight controller is armed: MSP_SET_MOTOR only acts disarmed; disarm it and start again")]
    Armed,
    /// Fewer motors than the vehicle.
    #[error("the flight controller has {have} motor output(s) (MSP_MOTOR_CONFIG), the vehicle needs {need}")]
    TooFewMotors {
        /// Motors on the board.
        have: u8,
        /// Rotors of the vehicle.
        need: usize,
    },
    /// The board's range is unusable and none is configured.
    #[error(
        "the flight controller's throttle range mincommand {min_command} .. maxthrottle {max_throttle} is empty; \
         set esc.msp.range = [low, high]"
    )]
    BadRange {
        /// mincommand.
        min_command: u16,
        /// maxthrottle.
        max_throttle: u16,
    },
}

/// The words for a start-up line error: a peer that closes the connection at once is usually a
/// port another client holds (Betaflight serves one MSP client per UART).
fn describe(e: &std::io::Error) -> String {
    match e.kind() {
        std::io::ErrorKind::UnexpectedEof => "the flight controller closed the connection (does another client, \
             a configurator or a second bridge, hold its MSP port? Betaflight serves one client per UART)"
            .into(),
        _ => e.to_string(),
    }
}

/// Sends one request and waits for its answer (or error answer), up to `timeout`.
fn ask<S: ByteSink>(
    line: &mut S,
    version: MspVersion,
    cmd: u16,
    request: &'static str,
    timeout: Duration,
    endpoint: &str,
) -> Result<Vec<u8>, BoardError> {
    let io = |cause| BoardError::Line { endpoint: endpoint.to_string(), cause };
    let mut tx = [0u8; MAX_REQUEST];
    let n = msp::encode_request(version, cmd, &[], &mut tx).map_err(|e| io(std::io::Error::other(e)))?;
    line.write_frame(&tx[..n]).map_err(io)?;
    let mut parser = MspParser::new();
    let mut rx = [0u8; 512];
    let t0 = std::time::Instant::now();
    loop {
        let n = line.read_available(&mut rx).map_err(io)?;
        for &b in &rx[..n] {
            if let Some(f) = parser.push(b) {
                // Another command's answer, or our own request echoed by a loopback line.
                if f.cmd != cmd || f.direction == Direction::Request {
                    continue;
                }
                return match f.direction {
                    Direction::Answer => Ok(f.payload.to_vec()),
                    _ => Err(BoardError::Refused { endpoint: endpoint.to_string(), request }),
                };
            }
        }
        let left = timeout.saturating_sub(t0.elapsed());
        if left.is_zero() {
            return Err(BoardError::Silent { endpoint: endpoint.to_string(), request, ms: timeout.as_millis() as u64 });
        }
        if n == 0 {
            line.wait_readable(left.min(Duration::from_millis(20))).map_err(io)?;
        }
    }
}

/// Asks the board what it is; refuses an armed board, too few motors, an empty range.
pub fn probe<S: ByteSink>(
    line: &mut S,
    version: MspVersion,
    timeout: Duration,
    endpoint: &str,
    rotors: usize,
    range: Option<[u16; 2]>,
) -> Result<BoardInfo, BoardError> {
    // Whatever the board sent before we asked (a boot banner, a half frame) is not an answer.
    let mut junk = [0u8; 512];
    while line.read_available(&mut junk).map_err(|cause| BoardError::Line { endpoint: endpoint.into(), cause })? > 0 {}
    let malformed = |request, len| BoardError::Malformed { endpoint: endpoint.to_string(), request, len };
    let p = ask(line, version, msp::MSP_API_VERSION, "MSP_API_VERSION", timeout, endpoint)?;
    let api = msp::parse_api_version(&p).ok_or_else(|| malformed("MSP_API_VERSION", p.len()))?;
    let p = ask(line, version, msp::MSP_FC_VARIANT, "MSP_FC_VARIANT", timeout, endpoint)?;
    let variant = msp::parse_fc_variant(&p).ok_or_else(|| malformed("MSP_FC_VARIANT", p.len()))?;
    let p = ask(line, version, msp::MSP_MOTOR_CONFIG, "MSP_MOTOR_CONFIG", timeout, endpoint)?;
    let mc = msp::parse_motor_config(&p).ok_or_else(|| malformed("MSP_MOTOR_CONFIG", p.len()))?;
    let p = ask(line, version, msp::MSP_STATUS, "MSP_STATUS", timeout, endpoint)?;
    let status = msp::parse_status(&p).ok_or_else(|| malformed("MSP_STATUS", p.len()))?;
    if status.armed {
        return Err(BoardError::Armed);
    }
    if let Some(have) = mc.motor_count {
        if (have as usize) < rotors {
            return Err(BoardError::TooFewMotors { have, need: rotors });
        }
    }
    let (range, range_from) = match range {
        Some(r) => (r, "esc.toml"),
        None if mc.min_command < mc.max_throttle => ([mc.min_command, mc.max_throttle], "board"),
        None => return Err(BoardError::BadRange { min_command: mc.min_command, max_throttle: mc.max_throttle }),
    };
    Ok(BoardInfo {
        variant: String::from_utf8_lossy(&variant).into_owned(),
        api_version: format!("{}.{}", api.major, api.minor),
        motor_count: mc.motor_count,
        min_command: mc.min_command,
        max_throttle: mc.max_throttle,
        dshot_telemetry: mc.dshot_telemetry,
        range,
        range_from: range_from.to_string(),
    })
}
