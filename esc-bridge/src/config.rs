//! The bridge's own TOML file, `esc.toml` (given with `--esc-config`): one `[esc]`
//! table, every field optional, unknown fields refused, every bad value an error
//! naming the field and its allowed range. It is separate from the main
//! `common::Config`, which refuses unknown fields and stays the contract of
//! plant and controller.
//!
//! ```toml
//! [esc]
//! protocol = "dshot600"      # dshot150 | dshot300 | dshot600 | msp | pwm | oneshot125
//! bidirectional = false      # DShot only: inverted CRC
//! arm_ms = 500               # motor-stop frames before the first throttle
//! max_step = 0.05            # largest throttle change per tick (fraction of the range)
//! stop_frames = 50           # motor-stop frames sent on disarm and at exit
//!
//! [esc.calibration]          # rotor speed (rad/s) → throttle fraction, strictly increasing
//! points = [[400.0, 0.0], [3629.6, 1.0]]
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
}

impl Default for EscConfig {
    fn default() -> Self {
        Self {
            protocol: Protocol::Dshot600,
            bidirectional: false,
            arm_ms: 500,
            max_step: 0.05,
            stop_frames: 50,
            calibration: CalibrationConfig::default(),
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
        Ok(())
    }

    /// The calibration table: the configured one, or linear from Ω_idle to Ω_max of `plant`.
    pub fn calibration(&self, plant: &common::config::PlantParams) -> Result<Calibration, CalibrationError> {
        match &self.calibration.points {
            Some(p) => Calibration::new(p),
            None => Ok(Calibration::linear(plant)),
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
