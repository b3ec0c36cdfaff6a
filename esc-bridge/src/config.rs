//! The bridge's own TOML file, `esc.toml` (given with `--esc-config`): one `[esc]`
//! table, every field optional, unknown fields refused, every bad value an error
//! naming the field and its allowed range. It is separate from the main
//! `common::Config`, which refuses unknown fields and stays the contract of
//! plant and controller.
//!
//! ```toml
//! [esc]
//! protocol = "msp"           # msp | dshot150 | dshot300 | dshot600 | pwm | oneshot125
//! bidirectional = false      # DShot only: inverted CRC
//! arm_ms = 500               # motor-stop frames before the first throttle
//! max_step = 0.05            # largest throttle change per tick (fraction of the range)
//! stop_frames = 50           # motor-stop frames sent on disarm and at exit
//!
//! [esc.calibration]          # rotor speed (rad/s) → throttle fraction, strictly increasing
//! points = [[400.0, 0.0], [3629.6, 1.0]]
//!
//! [esc.msp]                  # MSP only: request and answer with the flight controller
//! version = 1                # 1 | 2 (framing)
//! window = 1                 # requests outstanding at most, [1, 8]
//! timeout_ms = 500           # no answer this long: disarm, [10, 60000]
//! retry_ms = 200             # a request unanswered this long is given up, [1, timeout_ms]
//! readback_every = 10        # an MSP_MOTOR read every this many acknowledgements, [0, 10000] (0: never)
//! send_every = 1             # offer the controller's speeds every this many ticks, [1, 1000]
//! # range = [1000, 2000]     # throttle range; default: the board's MSP_MOTOR_CONFIG
//! ```

use serde::{Deserialize, Serialize};

use crate::calibration::{Calibration, CalibrationError};
use crate::encoding::Protocol;

/// A bad `esc.toml`.
#[derive(Debug, thiserror::Error)]
pub enum EscConfigError {
    /// The file could not be read.
    #[error("cannot read esc config {path}")]
    Io {
        /// The path.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Not TOML.
    #[error("esc config is not valid TOML")]
    Syntax(#[source] toml::de::Error),
    /// A field is unknown, mistyped or out of range.
    #[error("esc config field `{field}`: {message}")]
    Field {
        /// Dotted path, e.g. `esc.arm_ms`.
        field: String,
        /// What is wrong and what is allowed.
        message: String,
    },
    /// The calibration table is refused.
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
}

/// The whole `esc.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct EscFile {
    /// The `[esc]` table.
    pub esc: EscConfig,
}

/// The `[esc]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EscConfig {
    /// Output protocol.
    pub protocol: Protocol,
    /// Bidirectional DShot (inverted CRC); refused with other protocols.
    pub bidirectional: bool,
    /// Time of motor-stop frames before the first throttle (ms).
    pub arm_ms: u64,
    /// Largest throttle change per tick, as a fraction of the throttle range.
    pub max_step: f64,
    /// Motor-stop frames sent on disarm and at exit.
    pub stop_frames: u32,
    /// Rotor speed → throttle table.
    pub calibration: CalibrationConfig,
    /// MSP request and answer (`[esc.msp]`).
    pub msp: MspConfig,
}

/// The `[esc.msp]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MspConfig {
    /// Framing: 1 (`$M`) or 2 (`$X`, CRC8 DVB-S2).
    pub version: u8,
    /// Requests outstanding at most.
    pub window: usize,
    /// No answer for this long while a request is outstanding: the flight controller is silent (ms).
    pub timeout_ms: u64,
    /// A request unanswered this long is given up and counted (ms).
    pub retry_ms: u64,
    /// An `MSP_MOTOR` read every this many acknowledgements (0: never).
    pub readback_every: u32,
    /// Offer the controller's speeds every this many ticks (the sending rate is 1/(h·send_every)).
    pub send_every: u32,
    /// Throttle range `[motor stop = 0 %, 100 %]` in MSP units; default: the board's
    /// `MSP_MOTOR_CONFIG` (mincommand, maxthrottle).
    pub range: Option<[u16; 2]>,
}

impl Default for MspConfig {
    fn default() -> Self {
        Self { version: 1, window: 1, timeout_ms: 500, retry_ms: 200, readback_every: 10, send_every: 1, range: None }
    }
}

impl MspConfig {
    /// The settings of the line.
    pub fn settings(&self) -> crate::flight_controller::MspSettings {
        crate::flight_controller::MspSettings {
            version: if self.version == 2 { crate::msp::MspVersion::V2 } else { crate::msp::MspVersion::V1 },
            window: self.window,
            timeout_ns: self.timeout_ms * 1_000_000,
            retry_ns: self.retry_ms * 1_000_000,
            readback_every: self.readback_every,
            telemetry: false,
        }
    }

    fn validate(&self) -> Result<(), EscConfigError> {
        if !matches!(self.version, 1 | 2) {
            return Err(field("esc.msp.version", format!("must be 1 or 2, got {}", self.version)));
        }
        let w = crate::flight_controller::MAX_WINDOW;
        if !(1..=w).contains(&self.window) {
            return Err(field("esc.msp.window", format!("must be in [1, {w}], got {}", self.window)));
        }
        if !(10..=60_000).contains(&self.timeout_ms) {
            return Err(field("esc.msp.timeout_ms", format!("must be in [10, 60000] ms, got {}", self.timeout_ms)));
        }
        if !(1..=self.timeout_ms).contains(&self.retry_ms) {
            return Err(field(
                "esc.msp.retry_ms",
                format!("must be in [1, esc.msp.timeout_ms = {}] ms, got {}", self.timeout_ms, self.retry_ms),
            ));
        }
        if self.readback_every > 10_000 {
            return Err(field("esc.msp.readback_every", format!("must be in [0, 10000], got {}", self.readback_every)));
        }
        if !(1..=1000).contains(&self.send_every) {
            return Err(field("esc.msp.send_every", format!("must be in [1, 1000] ticks, got {}", self.send_every)));
        }
        if let Some([lo, hi]) = self.range {
            if !(lo < hi && hi <= 2500) {
                return Err(field(
                    "esc.msp.range",
                    format!("must be [low, high] with low < high <= 2500 (MSP motor units), got [{lo}, {hi}]"),
                ));
            }
        }
        Ok(())
    }
}

impl Default for EscConfig {
    fn default() -> Self {
        Self {
            protocol: Protocol::Msp,
            bidirectional: false,
            arm_ms: 500,
            max_step: 0.05,
            stop_frames: 50,
            calibration: CalibrationConfig::default(),
            msp: MspConfig::default(),
        }
    }
}

/// The `[esc.calibration]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// `[omega (rad/s), throttle (0–1)]` points; default linear from (Ω_idle, 0) to (Ω_max, 1).
    pub points: Option<Vec<[f64; 2]>>,
}

fn field(f: &str, m: impl Into<String>) -> EscConfigError {
    EscConfigError::Field { field: f.to_string(), message: m.into() }
}

impl EscFile {
    /// Parses and validates `esc.toml` text (the calibration is checked by [`EscConfig::calibration`]).
    pub fn from_toml_str(text: &str) -> Result<Self, EscConfigError> {
        let table: toml::Table = text.parse().map_err(EscConfigError::Syntax)?;
        let f: EscFile = serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
            let path = e.path().to_string();
            let inner = e.into_inner().to_string();
            field(if path == "." { "(top level)" } else { &path }, inner)
        })?;
        f.esc.validate()?;
        Ok(f)
    }

    /// Reads an optional file (none: every default).
    pub fn load(path: Option<&std::path::Path>) -> Result<Self, EscConfigError> {
        match path {
            Some(p) => {
                let t = std::fs::read_to_string(p)
                    .map_err(|source| EscConfigError::Io { path: p.display().to_string(), source })?;
                Self::from_toml_str(&t)
            }
            None => Ok(Self::default()),
        }
    }
}

impl EscConfig {
    /// Checks every value against its range.
    pub fn validate(&self) -> Result<(), EscConfigError> {
        if self.arm_ms > 60_000 {
            return Err(field("esc.arm_ms", format!("must be in [0, 60000] ms, got {}", self.arm_ms)));
        }
        if !(self.max_step.is_finite() && self.max_step > 0.0 && self.max_step <= 1.0) {
            return Err(field(
                "esc.max_step",
                format!("must be in (0, 1] (throttle fraction per tick), got {}", self.max_step),
            ));
        }
        if !(1..=100_000).contains(&self.stop_frames) {
            return Err(field("esc.stop_frames", format!("must be in [1, 100000], got {}", self.stop_frames)));
        }
        let dshot = matches!(self.protocol, Protocol::Dshot150 | Protocol::Dshot300 | Protocol::Dshot600);
        if self.bidirectional && !dshot {
            return Err(field(
                "esc.bidirectional",
                format!("applies to DShot only; protocol is {}", self.protocol.name()),
            ));
        }
        if let Some(p) = &self.calibration.points {
            Calibration::new(p)?;
        }
        self.msp.validate()
    }

    /// The calibration table: the configured one, or linear from Ω_idle to Ω_max of `plant`.
    pub fn calibration(&self, cfg: &common::Config) -> Result<Calibration, CalibrationError> {
        match (&self.calibration.points, cfg.sim.vehicle) {
            (Some(p), _) => Calibration::new(p),
            (None, common::vehicle::Kind::Planar) => Ok(Calibration::linear(&cfg.plant)),
            (None, common::vehicle::Kind::Quad) => {
                Ok(Calibration::linear_between(cfg.quad.omega_min, cfg.quad.omega_max))
            }
        }
    }

    /// Arming frames at tick period `h` (s): ⌈arm_ms / h⌉.
    pub fn arm_frames(&self, h: f64) -> u64 {
        ((self.arm_ms as f64 * 1e-3) / h - 1e-9).ceil().max(0.0) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(t: &str) -> String {
        EscFile::from_toml_str(t).unwrap_err().to_string()
    }

    #[test]
    fn empty_file_gives_the_defaults() {
        let f = EscFile::from_toml_str("").unwrap();
        assert_eq!(f, EscFile::default());
        assert_eq!(f.esc.protocol, Protocol::Msp, "MSP, the one protocol a real device answers, is the default");
        assert_eq!(f.esc.arm_frames(1e-3), 500);
        let f = EscFile::from_toml_str("[esc]\nprotocol = \"msp\"\narm_ms = 200\n").unwrap();
        assert_eq!(f.esc.protocol, Protocol::Msp);
        assert_eq!(f.esc.arm_frames(1e-3), 200);
    }

    #[test]
    fn unknown_and_bad_fields_are_named_with_their_range() {
        let e = err("[esc]\narm = 5\n");
        assert!(e.contains("esc") && e.contains("arm"), "{e}");
        let e = err("[esc]\nprotocol = \"dshot1200\"\n");
        assert!(e.contains("esc.protocol") && e.contains("dshot1200"), "{e}");
        let e = err("[esc]\nmax_step = 0\n");
        assert!(e.contains("esc.max_step") && e.contains("(0, 1]"), "{e}");
        let e = err("[esc]\narm_ms = 100000\n");
        assert!(e.contains("esc.arm_ms") && e.contains("[0, 60000]"), "{e}");
        let e = err("[esc]\nstop_frames = 0\n");
        assert!(e.contains("esc.stop_frames"), "{e}");
        let e = err("[esc]\nprotocol = \"pwm\"\nbidirectional = true\n");
        assert!(e.contains("esc.bidirectional"), "{e}");
        let e = err("[esc.calibration]\npoints = [[400.0, 0.0], [300.0, 0.5]]\n");
        assert!(e.contains("esc.calibration.points[1]") && e.contains("monotonic"), "{e}");
        let e = err("[esc.calibration]\nomega = [1.0]\n");
        assert!(e.contains("esc.calibration") && e.contains("omega"), "{e}");
        let e = err("[esc\n");
        assert!(!e.is_empty());
        for (body, name, range) in [
            ("version = 3", "esc.msp.version", "1 or 2"),
            ("window = 0", "esc.msp.window", "[1, 8]"),
            ("window = 9", "esc.msp.window", "[1, 8]"),
            ("timeout_ms = 5", "esc.msp.timeout_ms", "[10, 60000]"),
            ("retry_ms = 600", "esc.msp.retry_ms", "[1, esc.msp.timeout_ms = 500]"),
            ("readback_every = 20000", "esc.msp.readback_every", "[0, 10000]"),
            ("send_every = 0", "esc.msp.send_every", "[1, 1000]"),
            ("range = [2000, 1000]", "esc.msp.range", "low < high"),
        ] {
            let e = err(&format!("[esc.msp]\n{body}\n"));
            assert!(e.contains(name) && e.contains(range), "{body}: {e}");
        }
        let e = err("[esc.msp]\nwindows = 2\n");
        assert!(e.contains("esc.msp") && e.contains("windows"), "{e}");
        let f = EscFile::from_toml_str("[esc.msp]\nversion = 2\nwindow = 2\nrange = [1100, 1900]\n").unwrap();
        assert_eq!((f.esc.msp.version, f.esc.msp.window, f.esc.msp.range), (2, 2, Some([1100, 1900])));
    }

    #[test]
    fn syntax_and_io_errors_keep_their_cause_as_source() {
        use std::error::Error;
        let e = EscFile::from_toml_str("[esc\n").unwrap_err();
        assert!(matches!(e, EscConfigError::Syntax(_)), "{e:?}");
        assert!(!e.source().unwrap().to_string().is_empty());
        let e = EscFile::load(Some(std::path::Path::new("/nonexistent/esc.toml"))).unwrap_err();
        assert_eq!(e.to_string(), "cannot read esc config /nonexistent/esc.toml");
        assert!(e.source().unwrap().downcast_ref::<std::io::Error>().is_some());
    }
}
