//! Rotor speed ↔ throttle: a table of (Ω, throttle fraction) points with linear
//! interpolation, strictly increasing in both columns so that it inverts.
//!
//! The throttle is a fraction of the protocol's throttle range (DShot 48–2047,
//! MSP and PWM 1000–2000, OneShot125 125–250 µs), so one table serves every
//! encoding. Below the first point the first throttle is used, above the last
//! point the last (the controller's speeds lie in [Ω_idle, Ω_max] anyway: the
//! bridge refuses others). The default is linear from (Ω_idle, 0) to (Ω_max, 1).

use common::config::PlantParams;

/// Most points a table may have.
pub const MAX_POINTS: usize = 64;

/// A refused calibration table, naming the entry.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// Fewer than two points or more than [`MAX_POINTS`].
    #[error("esc.calibration.points: needs 2 to {MAX_POINTS} points [omega, throttle], got {0}")]
    Count(usize),
    /// A point's rotor speed or throttle is out of range.
    #[error("esc.calibration.points[{index}]: {message}")]
    Range {
        /// The entry.
        index: usize,
        /// What is wrong.
        message: String,
    },
    /// The table does not strictly increase at an entry.
    #[error(
        "esc.calibration.points[{index}] = [{omega}, {throttle}]: the table must be strictly monotonic \
         (increasing in omega and in throttle), but entry {prev} is [{prev_omega}, {prev_throttle}]"
    )]
    NotMonotonic {
        /// The entry that breaks it.
        index: usize,
        /// Its Ω.
        omega: f64,
        /// Its throttle.
        throttle: f64,
        /// The entry before it.
        prev: usize,
        /// Ω of the entry before.
        prev_omega: f64,
        /// Throttle of the entry before.
        prev_throttle: f64,
    },
}

/// A validated, strictly increasing calibration table.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    omega: Vec<f64>,
    throttle: Vec<f64>,
}

impl Calibration {
    /// The default: linear from (Ω_idle, 0) to (Ω_max, 1) of the plant parameters.
    pub fn linear(p: &PlantParams) -> Self {
        Self::linear_between(p.omega_idle, p.omega_max())
    }

    /// Linear from (`lo`, 0) to (`hi`, 1): the quad's default, over [Ω_min, Ω_max] of `[quad]`.
    pub fn linear_between(lo: f64, hi: f64) -> Self {
        Self { omega: vec![lo, hi], throttle: vec![0.0, 1.0] }
    }

    /// A table of `[omega (rad/s), throttle (0–1)]` points; refuses one that is not strictly monotonic.
    pub fn new(points: &[[f64; 2]]) -> Result<Self, CalibrationError> {
        if points.len() < 2 || points.len() > MAX_POINTS {
            return Err(CalibrationError::Count(points.len()));
        }
        for (i, &[w, t]) in points.iter().enumerate() {
            if !(w.is_finite() && (0.0..=1e6).contains(&w)) {
                return Err(CalibrationError::Range {
                    index: i,
                    message: format!("omega must be a finite number in [0, 1000000] rad/s, got {w}"),
                });
            }
            if !(t.is_finite() && (0.0..=1.0).contains(&t)) {
                return Err(CalibrationError::Range {
                    index: i,
                    message: format!("throttle must be a finite fraction in [0, 1], got {t}"),
                });
            }
            if i > 0 {
                let [pw, pt] = points[i - 1];
                if w <= pw || t <= pt {
                    return Err(CalibrationError::NotMonotonic {
                        index: i,
                        omega: w,
                        throttle: t,
                        prev: i - 1,
                        prev_omega: pw,
                        prev_throttle: pt,
                    });
                }
            }
        }
        Ok(Self { omega: points.iter().map(|p| p[0]).collect(), throttle: points.iter().map(|p| p[1]).collect() })
    }

    /// The points as `[omega, throttle]`.
    pub fn points(&self) -> Vec<[f64; 2]> {
        self.omega.iter().zip(&self.throttle).map(|(&w, &t)| [w, t]).collect()
    }

    /// Throttle fraction of a rotor speed (linear interpolation, clamped at the ends; NaN → first).
    #[inline]
    pub fn throttle(&self, omega: f64) -> f64 {
        interp(&self.omega, &self.throttle, omega)
    }

    /// Rotor speed of a throttle fraction (the inverse, for the simulated bench plant).
    #[inline]
    pub fn omega(&self, throttle: f64) -> f64 {
        interp(&self.throttle, &self.omega, throttle)
    }
}

/// Piecewise-linear y(x) through strictly increasing `xs`, clamped outside; allocation-free.
#[inline]
fn interp(xs: &[f64], ys: &[f64], x: f64) -> f64 {
    let n = xs.len();
    if x.is_nan() || x <= xs[0] {
        return ys[0];
    }
    if x >= xs[n - 1] {
        return ys[n - 1];
    }
    // Tables are short (≤ 64): a linear scan is as fast as a bisection here.
    let mut i = 1;
    while xs[i] < x {
        i += 1;
    }
    let (x0, x1, y0, y1) = (xs[i - 1], xs[i], ys[i - 1], ys[i]);
    y0 + (y1 - y0) * (x - x0) / (x1 - x0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_linear_between_idle_and_max() {
        let p = common::Config::default().plant;
        let c = Calibration::linear(&p);
        assert_eq!(c.throttle(p.omega_idle), 0.0);
        assert_eq!(c.throttle(p.omega_max()), 1.0);
        let mid = 0.5 * (p.omega_idle + p.omega_max());
        assert!((c.throttle(mid) - 0.5).abs() < 1e-12);
        assert_eq!(c.throttle(0.0), 0.0);
        assert_eq!(c.throttle(1e9), 1.0);
        assert_eq!(c.throttle(f64::NAN), 0.0);
    }

    #[test]
    fn table_interpolates_and_inverts() {
        let c = Calibration::new(&[[400.0, 0.05], [1500.0, 0.4], [3600.0, 1.0]]).unwrap();
        assert!((c.throttle(950.0) - (0.05 + 0.35 * 0.5)).abs() < 1e-12);
        assert!((c.throttle(2550.0) - 0.7).abs() < 1e-12);
        for k in 0..=1000 {
            let w = 400.0 + 3.2 * k as f64;
            assert!((c.omega(c.throttle(w)) - w).abs() < 1e-9, "{w}");
        }
    }

    #[test]
    fn a_table_that_is_not_strictly_monotonic_is_refused_naming_the_entry() {
        let e = Calibration::new(&[[400.0, 0.0], [1500.0, 0.4], [1500.0, 0.6]]).unwrap_err().to_string();
        assert!(e.contains("esc.calibration.points[2]") && e.contains("strictly monotonic"), "{e}");
        let e = Calibration::new(&[[400.0, 0.0], [1500.0, 0.4], [2000.0, 0.3]]).unwrap_err().to_string();
        assert!(e.contains("points[2]") && e.contains("entry 1"), "{e}");
        let e = Calibration::new(&[[400.0, 0.0]]).unwrap_err().to_string();
        assert!(e.contains("2 to 64"), "{e}");
        let e = Calibration::new(&[[400.0, 0.0], [1000.0, 1.5]]).unwrap_err().to_string();
        assert!(e.contains("points[1]") && e.contains("[0, 1]"), "{e}");
        let e = Calibration::new(&[[f64::NAN, 0.0], [1000.0, 1.0]]).unwrap_err().to_string();
        assert!(e.contains("points[0]") && e.contains("omega"), "{e}");
    }
}
