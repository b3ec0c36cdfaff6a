//! Per-flight metrics (the Table 3 analogue) and the per-tick trace row.
//!
//! Everything is accumulated online, allocation-free, from true (not measured)
//! states, so the same accumulator serves the in-process simulation and the
//! plant process.

use serde::{Deserialize, Serialize};

/// One tick of a flight: true state at t, reference, and what was applied over [t, t+h).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TraceRow {
    /// Tick index k.
    pub tick: u64,
    /// t = k·h (s).
    pub t: f64,
    /// True x (m).
    pub x: f64,
    /// True z (m).
    pub z: f64,
    /// True θ (rad); the quad: its tilt, the angle between body z and world z.
    pub theta: f64,
    /// x_d (m).
    pub x_d: f64,
    /// z_d (m).
    pub z_d: f64,
    /// The quad: true y (m); planar: 0.
    pub y: f64,
    /// The quad: y_d (m); planar: 0.
    pub y_d: f64,
    /// Applied (truly allowed) force F (N).
    pub f: f64,
    /// Applied (truly allowed) torque M (N·m).
    pub m: f64,
    /// Rotor speed Ω₁ held over [t, t+h) (rad/s), the rotor giving +M.
    pub omega1: f64,
    /// Rotor speed Ω₂ (rad/s).
    pub omega2: f64,
    /// Torque the controller computed (N·m), before saturation.
    pub m_computed: f64,
    /// A rotor was at a speed limit this tick.
    pub saturated: bool,
}

impl TraceRow {
    /// The row of tick `k` at `t`: true state, reference, applied wrench and rotor speeds,
    /// the computed torque and whether a rotor was at a limit.
    #[allow(clippy::too_many_arguments)]
    #[inline]
    pub fn of(
        k: u64,
        t: f64,
        truth: &crate::State,
        r: &crate::Reference,
        w: crate::Wrench,
        omega: (f64, f64),
        m_computed: f64,
        saturated: bool,
    ) -> Self {
        Self {
            tick: k,
            t,
            x: truth.x,
            z: truth.z,
            theta: truth.theta,
            x_d: r.x.p,
            z_d: r.z.p,
            f: w.f,
            m: w.m,
            omega1: omega.0,
            omega2: omega.1,
            m_computed,
            saturated,
            y: 0.0,
            y_d: 0.0,
        }
    }
}

/// The CSV header of `--trace` and `trace.csv`.
pub const TRACE_HEADER: &str = "t,x,z,theta,x_d,z_d,F,M,omega1,omega2";

impl TraceRow {
    /// Writes the row as one CSV line (shortest round-trip float formatting).
    pub fn write_csv(&self, out: &mut impl std::io::Write) -> std::io::Result<()> {
        writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{}",
            self.t, self.x, self.z, self.theta, self.x_d, self.z_d, self.f, self.m, self.omega1, self.omega2
        )
    }
}

/// Writes a whole trace as CSV with its header.
pub fn write_trace_csv(
    path: &std::path::Path,
    rows: impl IntoIterator<Item = impl std::borrow::Borrow<TraceRow>>,
) -> std::io::Result<()> {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(w, "{TRACE_HEADER}")?;
    for r in rows {
        r.borrow().write_csv(&mut w)?;
    }
    std::io::Write::flush(&mut w)
}

use std::io::Write as _;

/// Why a flight was stopped early.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Divergence {
    /// |z − z_d| exceeded 1 m.
    AltitudeError,
    /// A state became NaN or infinite.
    NonFinite,
    /// The quad's |x − x_d| or |y − y_d| exceeded 1 m.
    PositionError,
}

impl std::fmt::Display for Divergence {
    /// In words: "altitude error over 1 m", "a state became non-finite".
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Divergence::AltitudeError => "altitude error over 1 m",
            Divergence::NonFinite => "a state became non-finite",
            Divergence::PositionError => "horizontal position error over 1 m",
        })
    }
}

/// Online accumulator of one flight's metrics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricsAccumulator {
    h: f64,
    n: u64,
    sum_ex2: f64,
    sum_ez2: f64,
    /// The quad's y error, when tracked.
    sum_ey2: Option<f64>,
    saturated: u64,
    sum_dm2: f64,
    n_dm: u64,
    prev_m: Option<f64>,
    max_abs_theta: f64,
    diverged: Option<(u64, Divergence)>,
}

/// |z − z_d| (and the quad's |x − x_d|, |y − y_d|) beyond which a flight counts as diverged (m).
pub const DIVERGENCE_Z_ERROR: f64 = 1.0;

impl MetricsAccumulator {
    /// A fresh accumulator for tick period `h` (s).
    pub fn new(h: f64) -> Self {
        Self {
            h,
            n: 0,
            sum_ex2: 0.0,
            sum_ez2: 0.0,
            sum_ey2: None,
            saturated: 0,
            sum_dm2: 0.0,
            n_dm: 0,
            prev_m: None,
            max_abs_theta: 0.0,
            diverged: None,
        }
    }

    /// A fresh accumulator that also tracks y (the quad), for tick period `h` (s).
    pub fn with_y(h: f64) -> Self {
        Self { sum_ey2: Some(0.0), ..Self::new(h) }
    }

    /// Adds one tick; returns the divergence if this tick diverged (the caller stops the run).
    pub fn push(&mut self, r: &TraceRow) -> Option<Divergence> {
        let finite = [r.x, r.y, r.z, r.theta, r.f, r.m].iter().all(|v| v.is_finite());
        if !finite {
            self.diverged.get_or_insert((r.tick, Divergence::NonFinite));
            return Some(Divergence::NonFinite);
        }
        self.n += 1;
        self.sum_ex2 += (r.x - r.x_d).powi(2);
        self.sum_ez2 += (r.z - r.z_d).powi(2);
        if let Some(e) = self.sum_ey2.as_mut() {
            *e += (r.y - r.y_d).powi(2);
        }
        self.saturated += r.saturated as u64;
        if r.m_computed.is_finite() {
            if let Some(p) = self.prev_m {
                self.sum_dm2 += ((r.m_computed - p) / self.h).powi(2);
                self.n_dm += 1;
            }
            self.prev_m = Some(r.m_computed);
        } else {
            // A tick without a command (a miss): the next difference would span two ticks.
            self.prev_m = None;
        }
        self.max_abs_theta = self.max_abs_theta.max(r.theta.abs());
        // A flight that flies on past its divergence (in failsafe, or the ESC bridge's) keeps
        // the first one.
        if (r.z - r.z_d).abs() > DIVERGENCE_Z_ERROR {
            self.diverged.get_or_insert((r.tick, Divergence::AltitudeError));
            return Some(Divergence::AltitudeError);
        }
        // The quad (y tracked) is lost as well when it is 1 m off its path in x or y, as the
        // in-process table (`quadstep sim --vehicle quad`) judges it.
        let off = |e: f64| e.abs() > DIVERGENCE_Z_ERROR;
        if self.sum_ey2.is_some() && (off(r.x - r.x_d) || off(r.y - r.y_d)) {
            self.diverged.get_or_insert((r.tick, Divergence::PositionError));
            return Some(Divergence::PositionError);
        }
        None
    }

    /// The metrics so far.
    pub fn finish(&self) -> FlightMetrics {
        let n = self.n.max(1) as f64;
        FlightMetrics {
            ticks: self.n,
            rmse_x: (self.sum_ex2 / n).sqrt(),
            rmse_z: (self.sum_ez2 / n).sqrt(),
            rmse_y: self.sum_ey2.map(|e| (e / n).sqrt()),
            saturation_share: self.saturated as f64 / n,
            torque_roughness: if self.n_dm > 0 { (self.sum_dm2 / self.n_dm as f64).sqrt() } else { 0.0 },
            max_abs_theta_deg: self.max_abs_theta.to_degrees(),
            diverged: self.diverged.map(|(_, d)| d),
            diverged_at_tick: self.diverged.map(|(k, _)| k),
        }
    }
}

/// The Table 3 analogue of one flight.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FlightMetrics {
    /// Ticks accounted (finite samples).
    pub ticks: u64,
    /// RMSE of x − x_d over all samples (m), true states.
    pub rmse_x: f64,
    /// RMSE of z − z_d (m).
    pub rmse_z: f64,
    /// The quad: RMSE of y − y_d (m); absent for the planar vehicle.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rmse_y: Option<f64>,
    /// Share of ticks with a rotor at a speed limit.
    pub saturation_share: f64,
    /// RMS of the computed torque's tick-to-tick change over h (N·m/s).
    pub torque_roughness: f64,
    /// max |θ| (degrees); the quad: its largest tilt.
    pub max_abs_theta_deg: f64,
    /// Why the flight was stopped, if it was.
    pub diverged: Option<Divergence>,
    /// Tick at which it was stopped.
    pub diverged_at_tick: Option<u64>,
}

/// Mean, standard deviation, min and max of one metric over seeds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (0 for one value).
    pub std: f64,
    /// Minimum.
    pub min: f64,
    /// Maximum.
    pub max: f64,
}

impl Stats {
    /// Statistics of a non-empty slice.
    pub fn of(v: &[f64]) -> Self {
        let n = v.len().max(1) as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = if v.len() > 1 { v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
        Self {
            mean,
            std: var.sqrt(),
            min: v.iter().copied().fold(f64::INFINITY, f64::min),
            max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rmse_roughness_and_divergence() {
        let mut a = MetricsAccumulator::new(0.001);
        let mut r = TraceRow { x: 0.1, x_d: 0.0, z: 0.0, z_d: 0.2, ..Default::default() };
        assert_eq!(a.push(&r), None);
        r.m_computed = 0.001;
        r.saturated = true;
        assert_eq!(a.push(&r), None);
        let m = a.finish();
        assert!((m.rmse_x - 0.1).abs() < 1e-12 && (m.rmse_z - 0.2).abs() < 1e-12);
        assert!((m.torque_roughness - 1.0).abs() < 1e-9, "{}", m.torque_roughness);
        assert_eq!(m.saturation_share, 0.5);
        r.z = 5.0;
        assert_eq!(a.push(&r), Some(Divergence::AltitudeError));
        // Flown on past it (failsafe, the ESC bridge), the first divergence is the one kept.
        let first = a.finish().diverged_at_tick;
        r.tick += 7;
        assert_eq!(a.push(&r), Some(Divergence::AltitudeError));
        assert_eq!(a.finish().diverged_at_tick, first);
        // The quad is lost 1 m off its path in y too; the planar vehicle has no y to lose.
        let off_y = TraceRow { y: 1.5, ..Default::default() };
        assert_eq!(MetricsAccumulator::with_y(0.001).push(&off_y), Some(Divergence::PositionError));
        assert_eq!(MetricsAccumulator::new(0.001).push(&TraceRow { x: 1.5, ..Default::default() }), None);
        r.x = f64::NAN;
        let mut b = MetricsAccumulator::new(0.001);
        assert_eq!(b.push(&r), Some(Divergence::NonFinite));
        assert!(b.finish().rmse_x.is_finite());
        assert_eq!(b.finish().rmse_y, None, "the planar vehicle has no y");
        let mut q = MetricsAccumulator::with_y(0.001);
        q.push(&TraceRow { y: 0.3, y_d: 0.0, ..Default::default() });
        assert!((q.finish().rmse_y.unwrap() - 0.3).abs() < 1e-15);
    }

    #[test]
    fn stats_of_values() {
        let s = Stats::of(&[1.0, 2.0, 3.0]);
        assert_eq!((s.mean, s.min, s.max), (2.0, 1.0, 3.0));
        assert!((s.std - 1.0).abs() < 1e-12);
    }
}
