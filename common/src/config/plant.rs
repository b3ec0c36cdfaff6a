//! The simulated plant's settings: duration and step (`[sim]`), Table 2's parameters and rotor
//! limits (`[plant]`), the reference (`[trajectory]`), sensor noise (`[noise]`), disturbances (8)
//! (`[disturbance]`) and how (F, M) becomes rotor speeds (`[actuator]`).

use clap::ValueEnum;
use serde::{Deserialize, Serialize};

use super::check::{field, range};
use super::ConfigError;

/// Duration, integration step and seed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Flight duration (s); samples at t = 0, h, …, duration.
    pub duration: f64,
    /// RK4 step and tick period h (s).
    pub h: f64,
    /// Seed of the sensor-noise RNG.
    pub seed: u64,
    /// Which vehicle the plant flies: `planar` (the paper's) or `quad` (the 6-DoF quad of
    /// `[quad]` on `[quad_trajectory]`).
    pub vehicle: VehicleKind,
}

pub use crate::kind::VehicleKind;

impl Default for SimConfig {
    fn default() -> Self {
        Self { duration: 10.0, h: 0.001, seed: 1, vehicle: VehicleKind::Planar }
    }
}

impl SimConfig {
    /// Number of ticks (samples) of the flight: duration/h + 1, so t = 0 … duration.
    pub fn ticks(&self) -> u64 {
        (self.duration / self.h).round() as u64 + 1
    }

    /// Checks duration, h and the seed, and that the flight is at most 1e9 ticks.
    pub fn validate(&self) -> Result<(), ConfigError> {
        range("sim.h", self.h, 1e-5, 0.1)?;
        check_seeds(self.seed, 1)?;
        // A flight of no step flies nothing and would report all-zero metrics as a pass.
        if !(self.duration.is_finite() && self.duration >= self.h && self.duration <= 86_400.0) {
            return Err(field(
                "sim.duration",
                format!(
                    "must be a finite number in [{h}, 86400] s (at least one step h = {h} s), got {d}",
                    h = self.h,
                    d = self.duration
                ),
            ));
        }
        if self.duration / self.h > 1e9 {
            return Err(field("sim.duration", "duration/h must be at most 1e9 ticks"));
        }
        Ok(())
    }
}

/// Table 2 parameters and the rotor-speed limits (12).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantParams {
    /// Mass m (kg).
    pub m: f64,
    /// Arm length L (m).
    pub l: f64,
    /// Moment of inertia J (kg·m²).
    pub j: f64,
    /// Thrust coefficient C_T (N/(rad/s)²).
    pub c_t: f64,
    /// Gravity g (m/s²).
    pub g: f64,
    /// Viscous drag C_dx (N/(m/s)).
    pub c_dx: f64,
    /// Viscous drag C_dz (N/(m/s)).
    pub c_dz: f64,
    /// Viscous drag C_dθ (N·m/(rad/s)).
    pub c_dtheta: f64,
    /// Idle speed Ω_idle = Ω_min (rad/s).
    pub omega_idle: f64,
    /// Maximum rotor speed (rad/s); default sqrt(F_max/C_T) with F_max = 3mg.
    pub omega_max: Option<f64>,
}

impl Default for PlantParams {
    fn default() -> Self {
        Self {
            m: 0.6,
            l: 0.25,
            j: 3.544e-3,
            c_t: 1.339e-6,
            g: 9.8,
            c_dx: 1e-3,
            c_dz: 1e-3,
            c_dtheta: 1.2e-4,
            omega_idle: 400.0,
            omega_max: None,
        }
    }
}

impl PlantParams {
    /// Ω_max: the configured value, or sqrt(3mg/C_T).
    pub fn omega_max(&self) -> f64 {
        self.omega_max.unwrap_or_else(|| (3.0 * self.m * self.g / self.c_t).sqrt())
    }

    /// F_max = 3mg (12), the largest total thrust.
    pub(super) fn f_max(&self) -> f64 {
        3.0 * self.m * self.g
    }

    /// Checks every parameter against its range, then the rotor limits against each other.
    pub fn validate(&self) -> Result<(), ConfigError> {
        range("plant.m", self.m, 1e-3, 1e3)?;
        range("plant.l", self.l, 1e-3, 10.0)?;
        range("plant.j", self.j, 1e-7, 1e3)?;
        range("plant.c_t", self.c_t, 1e-12, 1.0)?;
        range("plant.g", self.g, 0.1, 100.0)?;
        range("plant.c_dx", self.c_dx, 0.0, 10.0)?;
        range("plant.c_dz", self.c_dz, 0.0, 10.0)?;
        range("plant.c_dtheta", self.c_dtheta, 0.0, 10.0)?;
        range("plant.omega_idle", self.omega_idle, 0.0, 1e6)?;
        if let Some(w) = self.omega_max {
            range("plant.omega_max", w, 1.0, 1e6)?;
        }
        self.validate_rotor_limits()
    }

    /// Ω_idle leaves torque at F_min (13), lies below Ω_max, and both rotors at Ω_max reach F_max (16).
    fn validate_rotor_limits(&self) -> Result<(), ConfigError> {
        let w_max = self.omega_max();
        let f_min = 0.5 * self.m * self.g;
        if 2.0 * self.c_t * self.omega_idle * self.omega_idle >= f_min {
            return Err(field(
                "plant.omega_idle",
                format!(
                    "must satisfy 2·C_T·Ω_idle² < F_min = mg/2 = {f_min:.4} N so that (13) leaves torque; \
                     allowed: 0 ≤ omega_idle < {:.1}",
                    (f_min / (2.0 * self.c_t)).sqrt()
                ),
            ));
        }
        if self.omega_idle >= w_max {
            return Err(field("plant.omega_idle", format!("must be below Ω_max = {w_max:.1} rad/s")));
        }
        if self.c_t * w_max * w_max * 2.0 <= self.f_max() {
            // Both rotors at Ω_max must reach F_max = 3mg (12), or (16) cannot be met.
            return Err(field(
                "plant.omega_max",
                format!("2·C_T·Ω_max² must exceed F_max = 3mg = {:.3} N", self.f_max()),
            ));
        }
        Ok(())
    }
}

/// The desired trajectory: pre-filtered steps from (0, 0).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrajectoryConfig {
    /// Target x (m).
    pub x_final: f64,
    /// Target z (m).
    pub z_final: f64,
    /// Pre-filter natural frequency ωn (rad/s).
    pub omega_n: f64,
}

impl crate::prefilter::Trajectory {
    /// The trajectory of a config (here, beside `[trajectory]`, so the pre-filter, a leaf the
    /// quad's step uses too, imports nothing of the config).
    pub fn from_config(c: &TrajectoryConfig) -> Self {
        Self::new(c.x_final, c.z_final, c.omega_n)
    }
}

impl Default for TrajectoryConfig {
    fn default() -> Self {
        Self { x_final: 1.0, z_final: 1.0, omega_n: 2.0 }
    }
}

impl TrajectoryConfig {
    /// Checks the targets and ωn.
    pub fn validate(&self) -> Result<(), ConfigError> {
        range("trajectory.x_final", self.x_final, -1e3, 1e3)?;
        range("trajectory.z_final", self.z_final, -1e3, 1e3)?;
        range("trajectory.omega_n", self.omega_n, 1e-3, 100.0)
    }
}

/// Zero-mean Gaussian sensor noise, a fresh draw every tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    /// Noise on or off.
    pub enabled: bool,
    /// Variance on x, ẋ, z, ż (m², (m/s)²).
    pub var_translation: f64,
    /// Variance on θ, θ̇ (rad², (rad/s)²).
    pub var_attitude: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self { enabled: true, var_translation: 1e-3, var_attitude: 1e-5 }
    }
}

impl NoiseConfig {
    /// Checks both variances.
    pub fn validate(&self) -> Result<(), ConfigError> {
        range("noise.var_translation", self.var_translation, 0.0, 1.0)?;
        range("noise.var_attitude", self.var_attitude, 0.0, 1.0)
    }
}

/// The largest seed a config holds: TOML's integers are i64 (config.toml of every run keeps it).
pub const SEED_MAX: u64 = i64::MAX as u64;

/// Checks that `n` seeds from `first` on (`--seeds N` over a config's `sim.seed`) are all at most
/// [`SEED_MAX`].
pub fn check_seeds(first: u64, n: u64) -> Result<(), ConfigError> {
    let last = first.checked_add(n.saturating_sub(1));
    match last {
        Some(last) if last <= SEED_MAX => Ok(()),
        _ if n <= 1 => Err(field("sim.seed", format!("allowed range is 0 to {SEED_MAX}, got {first}"))),
        _ => Err(field(
            "sim.seed",
            format!(
                "{n} seeds from {first} on pass {SEED_MAX}, the largest seed a config holds (allowed: 0 to {SEED_MAX})"
            ),
        )),
    }
}

/// One sinusoid a·sin(w·t + p).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sinusoid {
    /// Amplitude (N or N·m).
    pub a: f64,
    /// Angular frequency (rad/s).
    pub w: f64,
    /// Phase (rad).
    pub p: f64,
}

impl Sinusoid {
    /// Value at t.
    pub fn at(&self, t: f64) -> f64 {
        self.a * (self.w * t + self.p).sin()
    }
}

/// Disturbances (8): time-varying f(t) per axis plus viscous drag.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DisturbanceConfig {
    /// The time-varying f(t) on or off.
    pub enabled: bool,
    /// The viscous drag −C_d·(velocity) on or off.
    pub drag: bool,
    /// f_x(t) as a sum of two sinusoids (N).
    pub fx: [Sinusoid; 2],
    /// f_z(t) (N).
    pub fz: [Sinusoid; 2],
    /// f_θ(t) (N·m).
    pub ftheta: [Sinusoid; 2],
}

impl Default for DisturbanceConfig {
    fn default() -> Self {
        let s = |a, w, p| Sinusoid { a, w, p };
        Self {
            enabled: true,
            drag: true,
            fx: [s(0.155957395, 0.916438237, 0.3), s(0.077978697, 2.474383239, 1.1)],
            fz: [s(0.186572335, 0.855121666, 1.0), s(0.074628934, 2.650877165, -0.5)],
            ftheta: [s(0.041313245, 0.666101700, -0.6), s(0.018590960, 1.532033909, 0.8)],
        }
    }
}

impl DisturbanceConfig {
    /// Checks amplitude, frequency and phase of every sinusoid.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (name, pair) in [("fx", &self.fx), ("fz", &self.fz), ("ftheta", &self.ftheta)] {
            for (i, sn) in pair.iter().enumerate() {
                range(&format!("disturbance.{name}[{i}].a"), sn.a, -100.0, 100.0)?;
                range(&format!("disturbance.{name}[{i}].w"), sn.w, 0.0, 1e4)?;
                range(&format!("disturbance.{name}[{i}].p"), sn.p, -1e3, 1e3)?;
            }
        }
        Ok(())
    }
}

/// How a computed (F, M) becomes rotor speeds when a rotor would leave [Ω_min, Ω_max].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum AllocationPolicy {
    /// Clamp F (16), invert by (5), clamp each Ω² (17): the paper's Section 4 narrative.
    #[default]
    PerRotor,
    /// Clamp F (16), then M to what the rotors give at that F, (13)–(14), and hold the
    /// integrators that would wind up (beyond the paper).
    AntiWindup,
}

impl AllocationPolicy {
    /// Name as in the config.
    pub fn name(self) -> &'static str {
        match self {
            Self::PerRotor => "per_rotor",
            Self::AntiWindup => "anti_windup",
        }
    }
}

/// The controller's actuator allocation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ActuatorConfig {
    /// per_rotor (the paper) or anti_windup.
    pub allocation: AllocationPolicy,
}
