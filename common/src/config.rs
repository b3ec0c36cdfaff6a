//! The TOML configuration: every field optional, defaults = the paper's Section 4
//! plus the documented defaults where the paper is silent; unknown fields are
//! rejected; every bad value is an error naming the field and its allowed range.
//!
//! `--set KEY=VALUE` overrides are applied to the TOML tree before it is typed,
//! so an override is checked exactly like a value in a file.
//!
//! Every section checks its own values (`SimConfig::validate`, `PlantParams::validate`,
//! …); [`Config::validate`] calls them in turn. The choices (controller kind, pace, wait
//! strategy, …) are enums that serde reads from TOML and clap reads from a command line
//! (`clap::ValueEnum`), with the same lower-case spellings in both.

use clap::ValueEnum;
use serde::{Deserialize, Serialize};

use crate::lyapunov::{check_gains, is_hurwitz, mat3, GainCheck, GainError};

pub use crate::error::ConfigError;

fn field(field: &str, message: impl Into<String>) -> ConfigError {
    ConfigError::Field { field: field.to_string(), message: message.into() }
}

/// The whole configuration of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Duration, step and seed.
    pub sim: SimConfig,
    /// Table 2 parameters and rotor limits.
    pub plant: PlantParams,
    /// The pre-filtered step (Section 4).
    pub trajectory: TrajectoryConfig,
    /// Sensor noise (Section 4).
    pub noise: NoiseConfig,
    /// Disturbances (8).
    pub disturbance: DisturbanceConfig,
    /// Which controller and its gains.
    pub controller: ControllerConfig,
    /// How the controller maps its (F, M) to rotor speeds when a rotor saturates.
    pub actuator: ActuatorConfig,
    /// The two-process loop: pace, wait strategy, budget.
    pub lockstep: LockstepConfig,
    /// Real-time set-up of both processes.
    pub realtime: RealtimeConfig,
    /// What the plant does when commands stop coming.
    pub failsafe: FailsafeConfig,
    /// Timed faults the clock master injects (`[[faults]]`, see `common::faults`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<crate::faults::FaultConfig>,
}

/// The plant's fallback when commands stop arriving in time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, ValueEnum)]
#[serde(rename_all = "lowercase")]
#[value(rename_all = "lowercase")]
pub enum FailsafePolicy {
    /// Keep applying the last valid command.
    Hold,
    /// All rotors at Ω_idle.
    Idle,
    /// Level the attitude and descend at a bounded rate, idle on touchdown (z ≤ 0).
    #[default]
    Descend,
}

/// Failsafe settings of the plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FailsafeConfig {
    /// Consecutive deadline misses after which the plant enters failsafe.
    pub after_misses: u64,
    /// hold, idle or descend.
    pub policy: FailsafePolicy,
    /// Descent rate of the `descend` policy (m/s).
    pub descent_rate: f64,
}

impl Default for FailsafeConfig {
    fn default() -> Self {
        Self { after_misses: 20, policy: FailsafePolicy::Descend, descent_rate: 0.5 }
    }
}

impl FailsafeConfig {
    /// Checks the miss count and the descent rate.
    pub fn validate(&self) -> Result<(), ConfigError> {
        urange("failsafe.after_misses", self.after_misses, 1, 1_000_000)?;
        range("failsafe.descent_rate", self.descent_rate, 0.01, 5.0)
    }
}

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
}

impl Default for SimConfig {
    fn default() -> Self {
        Self { duration: 10.0, h: 0.001, seed: 1 }
    }
}

impl SimConfig {
    /// Number of ticks (samples) of the flight: duration/h + 1, so t = 0 … duration.
    pub fn ticks(&self) -> u64 {
        (self.duration / self.h).round() as u64 + 1
    }

    /// Checks duration and h, and that the flight is at most 1e9 ticks.
    pub fn validate(&self) -> Result<(), ConfigError> {
        range("sim.h", self.h, 1e-5, 0.1)?;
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
    fn f_max(&self) -> f64 {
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

/// Which position/attitude controller runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, Hash, ValueEnum)]
#[serde(rename_all = "lowercase")]
#[value(rename_all = "lowercase")]
pub enum ControllerKind {
    /// Cascade PID (Appendix A).
    Cpid,
    /// Integral backstepping with APD derivatives (Theorem 2).
    Ibc,
    /// Analytic integral backstepping (Theorem 3).
    #[default]
    Aibc,
}

impl ControllerKind {
    /// All three, in the paper's Table 3 order.
    pub const ALL: [ControllerKind; 3] = [Self::Cpid, Self::Ibc, Self::Aibc];

    /// Lower-case name as in the config and CLI.
    pub fn name(self) -> &'static str {
        match self {
            Self::Cpid => "cpid",
            Self::Ibc => "ibc",
            Self::Aibc => "aibc",
        }
    }

    /// Index in Table 3 (CPID, IBC, AIBC).
    pub fn table3_index(self) -> usize {
        self as usize
    }
}

/// The switching term of (54)/(94).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, ValueEnum)]
#[serde(rename_all = "lowercase")]
#[value(rename_all = "lowercase")]
pub enum Switching {
    /// w·sign(z₂), as printed; sign(0) = 0.
    #[default]
    Sign,
    /// w·sat(z₂/Φ), the boundary layer the paper suggests in Appendix B.
    Sat,
}

impl Switching {
    /// Lower-case name as in the config.
    pub fn name(self) -> &'static str {
        match self {
            Switching::Sign => "sign",
            Switching::Sat => "sat",
        }
    }
}

/// Which P_3x the backstepping controllers use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, ValueEnum)]
#[serde(rename_all = "lowercase")]
#[value(rename_all = "lowercase")]
pub enum P3xSource {
    /// The printed (138)/(140).
    #[default]
    Printed,
    /// Solved from the gains and Q_x by the Lyapunov solver.
    Computed,
}

/// Altitude PID gains (37)–(38), shared by all three controllers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AltitudeGains {
    /// k_pz.
    pub kp: f64,
    /// k_iz.
    pub ki: f64,
    /// k_dz.
    pub kd: f64,
}

impl Default for AltitudeGains {
    fn default() -> Self {
        Self { kp: 24.0, ki: 18.0, kd: 9.5 }
    }
}

impl AltitudeGains {
    /// Each gain in (0, 1e6] and the loop (52) Hurwitz.
    pub fn validate(&self) -> Result<(), ConfigError> {
        pid3("controller.altitude", self.kp, self.ki, self.kd, ("kp", "ki", "kd"))
    }
}

/// CPID gains (Appendix A, Section 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CpidGains {
    /// k_px.
    pub kpx: f64,
    /// k_ix.
    pub kix: f64,
    /// k_dx.
    pub kdx: f64,
    /// k_pθ.
    pub kp_theta: f64,
    /// k_iθ.
    pub ki_theta: f64,
    /// k_dθ.
    pub kd_theta: f64,
    /// θ⁺ of (109) used to clamp θ_d (A3), degrees.
    pub theta_max_deg: f64,
}

impl Default for CpidGains {
    fn default() -> Self {
        Self { kpx: 24.0, kix: 18.0, kdx: 9.5, kp_theta: 36.0, ki_theta: 42.0, kd_theta: 10.5, theta_max_deg: 45.0 }
    }
}

impl CpidGains {
    /// Both loops' gains in (0, 1e6] and Hurwitz, and θ⁺ in [0.1, 89.9]°.
    pub fn validate(&self) -> Result<(), ConfigError> {
        pid3("controller.cpid", self.kpx, self.kix, self.kdx, ("kpx", "kix", "kdx"))?;
        pid3("controller.cpid", self.kp_theta, self.ki_theta, self.kd_theta, ("kp_theta", "ki_theta", "kd_theta"))?;
        range("controller.cpid.theta_max_deg", self.theta_max_deg, 0.1, 89.9)
    }
}

/// Gains of a backstepping controller (IBC or AIBC), as the control laws use them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BacksteppingGains {
    /// k_px.
    pub kpx: f64,
    /// k_ix.
    pub kix: f64,
    /// k_dx.
    pub kdx: f64,
    /// k_z1.
    pub kz1: f64,
    /// k_z2.
    pub kz2: f64,
    /// Switching gain w (60)/(106), rad/s².
    pub w: f64,
    /// Q_x used for the LMI check (50)–(51) and for `p3x = "computed"`.
    pub q_x: [[f64; 3]; 3],
}

/// One TOML table of backstepping gains with its own defaults (IBC and AIBC differ).
macro_rules! backstepping_table {
    ($(#[$doc:meta])* $name:ident at $prefix:literal { $kpx:expr, $kix:expr, $kdx:expr, $w:expr, $q:expr }) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
        #[serde(deny_unknown_fields, default)]
        pub struct $name {
            /// k_px.
            pub kpx: f64,
            /// k_ix.
            pub kix: f64,
            /// k_dx.
            pub kdx: f64,
            /// k_z1.
            pub kz1: f64,
            /// k_z2.
            pub kz2: f64,
            /// Switching gain w (60)/(106), rad/s².
            pub w: f64,
            /// M⁺ of (106)/(130), the assumed bound of the non-compensable terms (AIBC);
            /// documentation only: the check is that w exceeds it.
            pub m_plus: f64,
            /// Q_x for the LMI check (50)–(51) and for `p3x = "computed"`.
            pub q_x: [[f64; 3]; 3],
        }

        impl Default for $name {
            fn default() -> Self {
                Self { kpx: $kpx, kix: $kix, kdx: $kdx, kz1: 10.0, kz2: 5.0, w: $w, m_plus: 2.5, q_x: $q }
            }
        }

        impl $name {
            /// The gains as the control law uses them.
            pub fn gains(&self) -> BacksteppingGains {
                BacksteppingGains {
                    kpx: self.kpx,
                    kix: self.kix,
                    kdx: self.kdx,
                    kz1: self.kz1,
                    kz2: self.kz2,
                    w: self.w,
                    q_x: self.q_x,
                }
            }

            /// Checks the gains (each in range, Q_x positive definite) against Theorem 2 with
            /// the plant's m and F_max; M⁺ is checked by [`ControllerConfig::validate`].
            pub fn validate(&self, plant: &PlantParams) -> Result<GainCheck, ConfigError> {
                backstepping($prefix, &self.gains(), plant.m, plant.f_max())
            }
        }
    };
}

backstepping_table!(
    /// IBC gains (Section 4): k_px = 24, k_ix = 18, k_dx = 9.5, w = 18, Q_x (137).
    IbcGains at "controller.ibc" { 24.0, 18.0, 9.5, 18.0, crate::paper::Q_X_137 }
);
backstepping_table!(
    /// AIBC gains (Section 4): k_px = 242, k_ix = 720, k_dx = 27, w = 20, Q_x (139), M⁺ = 2.5.
    AibcGains at "controller.aibc" { 242.0, 720.0, 27.0, 20.0, crate::paper::Q_X_139 }
);

/// The controller: kind, switching, differentiator and gains.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// Which controller runs.
    pub kind: ControllerKind,
    /// sign or sat switching in IBC/AIBC.
    pub switching: Switching,
    /// Boundary layer Φ of sat(z₂/Φ) (rad/s).
    pub boundary_layer: f64,
    /// Cut-off f_c of the approximated differentiator (A4) (Hz).
    pub apd_fc: f64,
    /// Printed or computed P_3x.
    pub p3x: P3xSource,
    /// Altitude PID gains.
    pub altitude: AltitudeGains,
    /// CPID gains.
    pub cpid: CpidGains,
    /// IBC gains.
    pub ibc: IbcGains,
    /// AIBC gains.
    pub aibc: AibcGains,
    /// State estimate the law flies on: the raw sample (the paper) or a Kalman filter's.
    pub observer: ObserverKind,
    /// Tuning of the Kalman observer (used when `observer = "kalman"`).
    pub kalman: KalmanConfig,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            kind: ControllerKind::Aibc,
            switching: Switching::Sign,
            boundary_layer: 0.5,
            apd_fc: 10.0,
            p3x: P3xSource::Printed,
            altitude: AltitudeGains::default(),
            cpid: CpidGains::default(),
            ibc: IbcGains::default(),
            aibc: AibcGains::default(),
            observer: ObserverKind::None,
            kalman: KalmanConfig::default(),
        }
    }
}

impl ControllerConfig {
    /// Checks Φ, f_c (below the Nyquist frequency of the tick period `h`) and every gain table,
    /// IBC and AIBC against Theorem 2 with the plant's m and F_max.
    pub fn validate(&self, h: f64, plant: &PlantParams) -> Result<GainChecks, ConfigError> {
        range("controller.boundary_layer", self.boundary_layer, 1e-6, 1e3)?;
        let nyquist = 0.5 / h;
        if !(self.apd_fc > 0.0 && self.apd_fc < nyquist) {
            return Err(field(
                "controller.apd_fc",
                format!("must be in (0, {nyquist}) Hz (below the Nyquist frequency 1/(2h)), got {}", self.apd_fc),
            ));
        }
        self.altitude.validate()?;
        self.cpid.validate()?;
        let ibc = self.ibc.validate(plant)?;
        let aibc = self.aibc.validate(plant)?;
        range("controller.ibc.m_plus", self.ibc.m_plus, 0.0, 1e6)?;
        range("controller.aibc.m_plus", self.aibc.m_plus, 0.0, 1e6)?;
        Ok(GainChecks { ibc, aibc })
    }
}

/// Which state estimate the control law flies on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, ValueEnum)]
#[serde(rename_all = "lowercase")]
#[value(rename_all = "lowercase")]
pub enum ObserverKind {
    /// The raw measured sample, as in the paper.
    #[default]
    None,
    /// A discrete Kalman filter on the 3-DoF model driven by the commanded F and M (beyond the paper).
    Kalman,
}

impl ObserverKind {
    /// Lower-case name as in the config.
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Kalman => "kalman",
        }
    }
}

/// Tuning of the Kalman observer beyond the measurement variances, which it takes from `noise`.
///
/// Each axis (x, z, θ) carries an unknown input d (the disturbance (8) over m or J) modelled as a
/// random walk; its intensity follows from how large the disturbance may be and how fast it may
/// change (see `ctrl_proc::observer`). The defaults are the bounds the paper states in Section 4
/// (max|f_x| = 0.2243 N, max|ḟ_x| = 0.3321 N/s, …), the figures it uses to choose w.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KalmanConfig {
    /// Bound on |f| of (8) per axis [x (N), z (N), θ (N·m)].
    pub f_max: [f64; 3],
    /// Bound on |ḟ| per axis [x (N/s), z (N/s), θ (N·m/s)].
    pub f_rate_max: [f64; 3],
    /// Also subtract the estimated disturbances from u_x (57), u_z (38) and M (a disturbance-observer
    /// feedforward, beyond a state estimate); false: the laws fly on the estimated state only.
    pub compensate: bool,
}

impl Default for KalmanConfig {
    fn default() -> Self {
        Self { f_max: [0.2243, 0.2612, 0.049], f_rate_max: [0.3321, 0.2938, 0.056], compensate: false }
    }
}

impl KalmanConfig {
    /// Checks the bounds; with `observer = "kalman"` the measurement variances must be positive.
    pub fn validate_with(&self, observer: ObserverKind, noise: &NoiseConfig) -> Result<(), ConfigError> {
        for i in 0..3 {
            range(&format!("controller.kalman.f_max[{i}]"), self.f_max[i], 1e-9, 1e3)?;
            range(&format!("controller.kalman.f_rate_max[{i}]"), self.f_rate_max[i], 1e-9, 1e4)?;
        }
        if observer == ObserverKind::Kalman {
            for (name, v) in
                [("noise.var_translation", noise.var_translation), ("noise.var_attitude", noise.var_attitude)]
            {
                if v <= 0.0 || !v.is_finite() {
                    return Err(field(
                        name,
                        format!(
                            "must be in (0, 1] with controller.observer = \"kalman\" (the filter weighs each \
                             measurement by its variance), got {v}"
                        ),
                    ));
                }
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

/// How the plant paces ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, ValueEnum)]
#[serde(rename_all = "lowercase")]
#[value(rename_all = "lowercase")]
pub enum Pace {
    /// As fast as both processes allow; never times out; deterministic.
    Free,
    /// One tick per h on CLOCK_MONOTONIC absolute deadlines (the HIL default).
    #[default]
    Realtime,
}

impl Pace {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Free => "free",
            Self::Realtime => "realtime",
        }
    }
}

/// How a process waits for its peer's message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, ValueEnum)]
#[serde(rename_all = "lowercase")]
#[value(rename_all = "lowercase")]
pub enum WaitStrategy {
    /// Busy-poll the subscriber.
    #[default]
    Spin,
    /// Sleep on the link's event (iceoryx2: the listener) with a timeout.
    Block,
    /// Deadline-aware: sleep until the message is due − an adaptive margin, spin a bounded
    /// window (`lockstep.spin_us`), then sleep on the event (real-time pace; at free pace the
    /// bounded spin and the event).
    Deadline,
}

impl WaitStrategy {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Spin => "spin",
            Self::Block => "block",
            Self::Deadline => "deadline",
        }
    }
}

/// The lockstep loop between the two processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LockstepConfig {
    /// Free or real-time pace.
    pub pace: Pace,
    /// Wait strategy of the plant.
    pub plant_wait: WaitStrategy,
    /// Wait strategy of the controller.
    pub ctrl_wait: WaitStrategy,
    /// Real-time pace: how long after t_k the plant waits for command k (µs).
    pub budget_us: u64,
    /// How long each side waits for its peer at start-up (ms).
    pub startup_timeout_ms: u64,
    /// The controller declares the plant dead after this long without a sample (ms).
    pub peer_timeout_ms: u64,
    /// Per-tick records (trace.csv, trace.mcap, replay) cover at most this many ticks.
    pub record_ticks: u64,
    /// `deadline` wait: the least margin before a due time at which a sleep ends (µs).
    pub margin_min_us: u64,
    /// `deadline` wait: the most margin; the margin adapts to the wake-up lateness between them (µs).
    pub margin_max_us: u64,
    /// `deadline` wait: how long past the due time a side spins before it sleeps on the event (µs).
    pub spin_us: u64,
    /// Real-time pace: the plant never runs more than this many ticks behind wall time; past it,
    /// the lost interval is integrated with the held command and its ticks counted as skipped.
    pub max_lag_ticks: u64,
    /// Real-time pace: a sample published later than this after t_k is a plant overrun (µs).
    pub publish_slack_us: u64,
    /// Real-time pace: wall-clock speed factor; the loop runs `speed` times faster than simulated
    /// time (0.5: half speed), every deadline and time-out divided by it. The flight is the same.
    pub speed: f64,
}

impl Default for LockstepConfig {
    fn default() -> Self {
        Self {
            pace: Pace::Realtime,
            // Both sides sleep until their message is due − a margin, spin a bounded window, then
            // sleep on the event: a whole-run busy poll at SCHED_FIFO is throttled by the kernel
            // (sched_rt_runtime_us: 50 ms of every second; measured 485 of 10 001 ticks missed),
            // and a blocked side pays a cross-core wake-up (~25 µs here) on every message.
            plant_wait: WaitStrategy::Deadline,
            ctrl_wait: WaitStrategy::Deadline,
            budget_us: 500,
            startup_timeout_ms: 10_000,
            peer_timeout_ms: 100,
            record_ticks: 1_000_000,
            margin_min_us: 30,
            margin_max_us: 300,
            spin_us: 100,
            max_lag_ticks: 5,
            publish_slack_us: 100,
            speed: 1.0,
        }
    }
}

impl LockstepConfig {
    /// Checks the budget against one tick period `h` (s) and the time-outs and record length.
    pub fn validate(&self, h: f64) -> Result<(), ConfigError> {
        let period_us = (h * 1e6).round() as u64;
        if self.budget_us == 0 || self.budget_us > period_us {
            return Err(field(
                "lockstep.budget_us",
                format!("must be in [1, {period_us}] µs (one tick period h), got {}", self.budget_us),
            ));
        }
        urange("lockstep.startup_timeout_ms", self.startup_timeout_ms, 1, 600_000)?;
        urange("lockstep.peer_timeout_ms", self.peer_timeout_ms, 1, 600_000)?;
        urange("lockstep.record_ticks", self.record_ticks, 1, 10_000_000)?;
        // Absolute bounds, not the period's: the defaults hold for every allowed h (a margin longer
        // than a period only means the wait never sleeps).
        urange("lockstep.margin_min_us", self.margin_min_us, 0, 1_000_000)?;
        urange("lockstep.margin_max_us", self.margin_max_us, self.margin_min_us, 1_000_000)?;
        urange("lockstep.spin_us", self.spin_us, 0, 1_000_000)?;
        urange("lockstep.max_lag_ticks", self.max_lag_ticks, 1, 1_000_000)?;
        urange("lockstep.publish_slack_us", self.publish_slack_us, 1, 1_000_000)?;
        range("lockstep.speed", self.speed, 0.05, 20.0)?;
        if self.pace == Pace::Free && self.speed != 1.0 {
            return Err(field(
                "lockstep.speed",
                format!(
                    "a speed factor needs lockstep.pace = realtime (free pace has no clock to speed up), got {}",
                    self.speed
                ),
            ));
        }
        Ok(())
    }

    /// A simulated interval (ns) as wall-clock time at this `speed` (ns).
    pub fn wall_ns(&self, sim_ns: u64) -> u64 {
        (sim_ns as f64 / self.speed).round() as u64
    }

    /// The wall-clock tick period (ns) of steps of `h` (s) at this `speed`.
    pub fn period_ns(&self, h: f64) -> u64 {
        (h * 1e9 / self.speed).round() as u64
    }
}

/// Real-time set-up; each step is tried and reported, fatal only when `required`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// Pin each process to its core.
    pub pin: bool,
    /// Core of the plant.
    pub plant_core: usize,
    /// Core of the controller.
    pub ctrl_core: usize,
    /// Ask for SCHED_FIFO.
    pub sched_fifo: bool,
    /// SCHED_FIFO priority (1–99).
    pub priority: i32,
    /// Lock all memory (mlockall).
    pub mlockall: bool,
    /// Fail the start-up when a requested step is refused.
    pub required: bool,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self { pin: true, plant_core: 0, ctrl_core: 1, sched_fifo: true, priority: 80, mlockall: true, required: false }
    }
}

impl RealtimeConfig {
    /// Checks the SCHED_FIFO priority and both cores.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(1..=99).contains(&self.priority) {
            return Err(field("realtime.priority", format!("must be in [1, 99], got {}", self.priority)));
        }
        urange("realtime.plant_core", self.plant_core as u64, 0, 4095)?;
        urange("realtime.ctrl_core", self.ctrl_core as u64, 0, 4095)
    }
}

/// Results of the gain checks, computed during validation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainChecks {
    /// IBC's Theorem 2 check.
    pub ibc: GainCheck,
    /// AIBC's check with its gains.
    pub aibc: GainCheck,
}

impl Config {
    /// Parses TOML text, applies `--set` overrides and validates.
    pub fn from_toml_str_with(text: &str, overrides: &[String]) -> Result<Self, ConfigError> {
        let mut table: toml::Table = text.parse().map_err(ConfigError::Syntax)?;
        for arg in overrides {
            apply_override(&mut table, arg)?;
        }
        let cfg: Config = serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| {
            let path = e.path().to_string();
            let inner = plain_message(&e.into_inner().to_string());
            field(if path == "." { "(top level)" } else { &path }, inner)
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Parses TOML text and validates.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        Self::from_toml_str_with(text, &[])
    }

    /// Reads an optional file, applies overrides and validates.
    pub fn load(path: Option<&std::path::Path>, overrides: &[String]) -> Result<Self, ConfigError> {
        let text = match path {
            Some(p) => std::fs::read_to_string(p)
                .map_err(|source| ConfigError::Io { path: p.display().to_string(), source })?,
            None => String::new(),
        };
        Self::from_toml_str_with(&text, overrides)
    }

    /// The config as TOML with every default written out.
    pub fn to_toml(&self) -> String {
        // Invariant: every field is a TOML-representable value (no maps with non-string keys).
        toml::to_string(self).expect("config serialises to TOML")
    }

    /// Checks every value against its allowed range, and the gains against Theorem 2: each
    /// section in turn (a section whose ranges depend on another's values is given them).
    pub fn validate(&self) -> Result<GainChecks, ConfigError> {
        self.sim.validate()?;
        self.plant.validate()?;
        self.trajectory.validate()?;
        self.noise.validate()?;
        self.disturbance.validate()?;
        let checks = self.controller.validate(self.sim.h, &self.plant)?;
        self.controller.kalman.validate_with(self.controller.observer, &self.noise)?;
        self.lockstep.validate(self.sim.h)?;
        self.realtime.validate()?;
        self.failsafe.validate()?;
        crate::faults::validate_all(&self.faults, self.sim.h, self.sim.ticks())?;
        Ok(checks)
    }
}

/// A deserializer's message as a person reads it: without the TOML library's trailing
/// "in `section`" line and Rust type names, with "did you mean" for a misspelt key or choice.
fn plain_message(msg: &str) -> String {
    let first = msg.lines().map(str::trim).find(|l| !l.is_empty()).unwrap_or("").trim_end_matches(',');
    let mut out = first.to_string();
    // "invalid type: boolean `false`, expected struct NoiseConfig"
    if let Some(i) = out.find("expected struct ") {
        out.truncate(i);
        out.push_str("expected a table of settings (`[section]` in a file, or `--set section.field=value`)");
    }
    // "unknown field `enabeld`, expected one of `enabled`, …" and "unknown variant `fast`, expected …"
    for lead in ["unknown field `", "unknown variant `"] {
        if let Some(rest) = out.strip_prefix(lead) {
            let Some((given, tail)) = rest.split_once('`') else { continue };
            let allowed: Vec<&str> = tail.split('`').skip(1).step_by(2).collect();
            if let Some(best) = closest(given, &allowed) {
                out.push_str(&format!("; did you mean `{best}`?"));
            }
        }
    }
    out
}

/// The allowed word nearest to `given` by edit distance, when it is near enough to be a typo.
pub fn closest<'a>(given: &str, allowed: &[&'a str]) -> Option<&'a str> {
    let d = |a: &str, b: &str| {
        let b: Vec<char> = b.chars().collect();
        let mut row: Vec<usize> = (0..=b.len()).collect();
        for (i, ca) in a.chars().enumerate() {
            let mut prev = row[0];
            row[0] = i + 1;
            for (j, &cb) in b.iter().enumerate() {
                let cur = row[j + 1];
                row[j + 1] = (prev + usize::from(ca != cb)).min(row[j] + 1).min(cur + 1);
                prev = cur;
            }
        }
        row[b.len()]
    };
    let (best, dist) = allowed.iter().map(|a| (*a, d(given, a))).min_by_key(|x| x.1)?;
    (dist <= (given.chars().count() / 3).max(1) + 1 && dist < given.chars().count()).then_some(best)
}

fn range(name: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(field(name, format!("must be a finite number in [{lo}, {hi}], got {v}")))
    }
}

fn urange(name: &str, v: u64, lo: u64, hi: u64) -> Result<(), ConfigError> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(field(name, format!("must be in [{lo}, {hi}], got {v}")))
    }
}

/// PID gains of a loop with closed-loop matrix (52): each in (0, 1e6] and Hurwitz.
fn pid3(prefix: &str, kp: f64, ki: f64, kd: f64, names: (&str, &str, &str)) -> Result<(), ConfigError> {
    for (n, v) in [(names.0, kp), (names.1, ki), (names.2, kd)] {
        if !(v.is_finite() && v > 0.0 && v <= 1e6) {
            return Err(field(&format!("{prefix}.{n}"), format!("must be in (0, 1e6], got {v}")));
        }
    }
    if !is_hurwitz(kp, ki, kd) {
        return Err(field(
            &format!("{prefix}.{}", names.1),
            format!(
                "the closed loop (52) is not Hurwitz: needs {}·{} > {} (here {kp}·{kd} = {} ≤ {ki}); \
                 allowed: 0 < {} < {}",
                names.0,
                names.2,
                names.1,
                kp * kd,
                names.1,
                kp * kd
            ),
        ));
    }
    Ok(())
}

fn backstepping(prefix: &str, g: &BacksteppingGains, m: f64, f_max: f64) -> Result<GainCheck, ConfigError> {
    pid3(prefix, g.kpx, g.kix, g.kdx, ("kpx", "kix", "kdx"))?;
    for (n, v) in [("kz1", g.kz1), ("kz2", g.kz2)] {
        if !(v.is_finite() && v > 0.0 && v <= 1e6) {
            return Err(field(&format!("{prefix}.{n}"), format!("must be in (0, 1e6], got {v}")));
        }
    }
    range(&format!("{prefix}.w"), g.w, 0.0, 1e6)?;
    let q = mat3(&g.q_x);
    let sym = (0..3).all(|r| (0..3).all(|c| g.q_x[r][c].is_finite() && g.q_x[r][c] == g.q_x[c][r]));
    if !sym || crate::lyapunov::min_eigenvalue(&q).partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return Err(field(&format!("{prefix}.q_x"), "must be a symmetric positive definite 3×3 matrix"));
    }
    check_gains(g.kpx, g.kix, g.kdx, g.kz1, &q, m, f_max).map_err(|e| match e {
        GainError::NotHurwitz => field(&format!("{prefix}.kix"), e.to_string()),
        GainError::NoPositiveP(_) => field(&format!("{prefix}.q_x"), e.to_string()),
        GainError::Lmi51(_) => field(&format!("{prefix}.kz1"), format!("{e}; raise kz1 or change kpx/kix/kdx or q_x")),
    })
}

/// Applies one `KEY=VALUE` to the TOML tree; VALUE is TOML (a bare word is taken as a string).
fn apply_override(table: &mut toml::Table, arg: &str) -> Result<(), ConfigError> {
    let bad = |m: &str| ConfigError::Override { arg: arg.to_string(), message: m.to_string() };
    let (key, value) = arg.split_once('=').ok_or_else(|| bad("expected KEY=VALUE"))?;
    let key = key.trim();
    if key.is_empty() || key.split('.').any(|k| k.is_empty()) {
        return Err(bad("KEY must be a dotted path like plant.m"));
    }
    let value = value.trim();
    let parsed: toml::Value = match format!("v = {value}").parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").ok_or_else(|| bad("empty VALUE"))?,
        Err(_) => toml::Value::String(value.to_string()),
    };
    let parts: Vec<&str> = key.split('.').collect();
    let mut cur = table;
    for (i, part) in parts.iter().enumerate() {
        if i + 1 == parts.len() {
            cur.insert(part.to_string(), parsed);
            return Ok(());
        }
        let entry = cur.entry(part.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = entry.as_table_mut().ok_or_else(|| bad(&format!("`{}` is not a table", parts[..=i].join("."))))?;
    }
    Ok(())
}

/// The config flags of every command that loads a config (`quadstep`'s commands, `plant-proc`,
/// `ctrl-proc`, `quadstep-esc`), declared once and flattened into each CLI.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ConfigArgs {
    /// TOML config file (every field optional; defaults are the paper's).
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// Override one config field, e.g. --set lockstep.pace=realtime (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
}

impl ConfigArgs {
    /// Loads the file and applies the overrides ([`Config::load`]).
    pub fn load(&self) -> Result<Config, ConfigError> {
        Config::load(self.config.as_deref(), &self.sets)
    }

    /// Whether `--set` names `key` (a field such as `lockstep.pace`, or its table `lockstep`).
    pub fn sets_key(&self, key: &str) -> bool {
        let table = key.split_once('.').map_or(key, |(t, _)| t);
        self.sets.iter().any(|s| s.split_once('=').is_some_and(|(k, _)| k.trim() == key || k.trim() == table))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> String {
        Config::from_toml_str(text).unwrap_err().to_string()
    }

    #[test]
    fn empty_text_gives_the_paper_defaults() {
        let c = Config::from_toml_str("").unwrap();
        assert_eq!(c, Config::default());
        assert_eq!(c.sim.ticks(), 10_001);
        assert_eq!(c.controller.aibc.kix, 720.0);
        // Round trip through the written-out form.
        let again = Config::from_toml_str(&c.to_toml()).unwrap();
        assert_eq!(again, c);
    }

    #[test]
    fn unknown_key_is_named() {
        let e = err("[plant]\nmas = 1.0\n");
        assert!(e.contains("plant") && e.contains("mas"), "{e}");
        let e = err("bogus = 1\n");
        assert!(e.contains("bogus"), "{e}");
    }

    #[test]
    fn wrong_type_is_named() {
        let e = err("[plant]\nm = \"heavy\"\n");
        assert!(e.contains("plant.m"), "{e}");
        let e = err("[controller]\nkind = \"lqr\"\n");
        assert!(e.contains("controller.kind") && e.contains("lqr"), "{e}");
    }

    #[test]
    fn negative_mass_names_field_and_range() {
        let e = err("[plant]\nm = -0.6\n");
        assert!(e.contains("`plant.m`") && e.contains("[0.001, 1000]"), "{e}");
    }

    #[test]
    fn non_hurwitz_gains_name_the_field() {
        // kpx·kdx = 24 < kix = 100: one root in the right half-plane.
        let e = err("[controller.aibc]\nkpx = 2.0\nkix = 100.0\nkdx = 12.0\n");
        assert!(e.contains("controller.aibc.kix") && e.contains("Hurwitz"), "{e}");
        let e = err("[controller.cpid]\nkp_theta = 1.0\nki_theta = 42.0\n");
        assert!(e.contains("controller.cpid.ki_theta"), "{e}");
    }

    #[test]
    fn lmi51_failure_names_kz1() {
        let e = err("[controller.ibc]\nkz1 = 0.5\n");
        assert!(e.contains("controller.ibc.kz1") && e.contains("(51)"), "{e}");
    }

    #[test]
    fn overrides_are_typed_and_checked_like_the_file() {
        let sets = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let c = Config::from_toml_str_with(
            "",
            &sets(&["noise.enabled=false", "controller.switching=sat", "plant.m=0.7", "controller.kind=ibc"]),
        )
        .unwrap();
        assert!(!c.noise.enabled);
        assert_eq!(c.controller.switching, Switching::Sat);
        assert_eq!(c.plant.m, 0.7);
        assert_eq!(c.controller.kind, ControllerKind::Ibc);
        let e = Config::from_toml_str_with("", &sets(&["plant.m=-1"])).unwrap_err().to_string();
        assert!(e.contains("plant.m"), "{e}");
        let e = Config::from_toml_str_with("", &sets(&["plant.m"])).unwrap_err().to_string();
        assert!(e.contains("KEY=VALUE"), "{e}");
        let e = Config::from_toml_str_with("", &sets(&["sim.h.x=1"])).unwrap_err().to_string();
        assert!(e.contains("sim.h"), "{e}");
    }

    #[test]
    fn typos_and_wrong_shapes_read_plainly_with_a_suggestion() {
        let e = Config::from_toml_str_with("", &["noise.enabeld=false".into()]).unwrap_err().to_string();
        assert!(e.contains("unknown field `enabeld`") && e.ends_with("did you mean `enabled`?"), "{e}");
        assert!(!e.contains('\n'), "one line: {e}");
        let e = Config::from_toml_str_with("", &["noise=false".into()]).unwrap_err().to_string();
        assert!(e.contains("expected a table of settings") && !e.contains("NoiseConfig"), "{e}");
        let e = Config::from_toml_str_with("", &["lockstep.pace=realtim".into()]).unwrap_err().to_string();
        assert!(e.ends_with("did you mean `realtime`?"), "{e}");
        let e = Config::from_toml_str_with("", &["plant.mass=1".into()]).unwrap_err().to_string();
        assert!(!e.contains("did you mean"), "nothing is near `mass`: {e}");
        let e = Config::from_toml_str_with("", &["sim.duration=0".into()]).unwrap_err().to_string();
        assert!(e.contains("sim.duration") && e.contains("at least one step"), "{e}");
    }

    #[test]
    fn budget_must_fit_in_the_period() {
        let e = err("[lockstep]\nbudget_us = 5000\n");
        assert!(e.contains("lockstep.budget_us") && e.contains("[1, 1000]"), "{e}");
    }

    /// Each choice is spelled the same in TOML, on the command line and by `name()`.
    fn spellings<T: ValueEnum + Serialize + std::fmt::Debug>(names: &[&str], name: impl Fn(&T) -> Option<&str>) {
        let got: Vec<String> =
            T::value_variants().iter().map(|v| v.to_possible_value().unwrap().get_name().to_string()).collect();
        assert_eq!(got, names);
        for v in T::value_variants() {
            let cli = v.to_possible_value().unwrap().get_name().to_string();
            let toml = toml::Value::try_from(v).unwrap();
            assert_eq!(toml.as_str(), Some(cli.as_str()), "{v:?}");
            assert_eq!(T::from_str(&cli, false).ok().map(|x| format!("{x:?}")), Some(format!("{v:?}")));
            if let Some(n) = name(v) {
                assert_eq!(n, cli, "{v:?}");
            }
        }
    }

    #[test]
    fn choices_are_spelled_alike_in_toml_cli_and_name() {
        spellings::<ControllerKind>(&["cpid", "ibc", "aibc"], |k| Some(k.name()));
        assert_eq!(ControllerKind::value_variants(), &ControllerKind::ALL);
        spellings::<Pace>(&["free", "realtime"], |p| Some(p.name()));
        spellings::<WaitStrategy>(&["spin", "block", "deadline"], |w| Some(w.name()));
        spellings::<Switching>(&["sign", "sat"], |_| None);
        spellings::<P3xSource>(&["printed", "computed"], |_| None);
        spellings::<FailsafePolicy>(&["hold", "idle", "descend"], |_| None);
        spellings::<ObserverKind>(&["none", "kalman"], |o| Some(o.name()));
        spellings::<AllocationPolicy>(&["per_rotor", "anti_windup"], |a| Some(a.name()));
        let e = err("[lockstep]\npace = \"fast\"\n");
        assert!(e.contains("lockstep.pace") && e.contains("free") && e.contains("realtime"), "{e}");
    }

    #[test]
    fn syntax_and_io_errors_keep_their_cause_as_source() {
        use std::error::Error;
        let e = Config::from_toml_str("[plant\n").unwrap_err();
        assert!(matches!(e, ConfigError::Syntax(_)), "{e:?}");
        assert_eq!(e.to_string(), "config is not valid TOML");
        assert!(!e.source().unwrap().to_string().is_empty());
        let e = Config::load(Some(std::path::Path::new("/nonexistent/quadstep.toml")), &[]).unwrap_err();
        assert_eq!(e.to_string(), "cannot read config file /nonexistent/quadstep.toml");
        assert!(e.source().unwrap().downcast_ref::<std::io::Error>().is_some());
    }

    #[test]
    fn each_section_checks_its_own_fields() {
        let c = Config::default();
        assert!(c.sim.validate().is_ok() && c.plant.validate().is_ok() && c.failsafe.validate().is_ok());
        let sim = SimConfig { h: 0.5, ..SimConfig::default() };
        assert!(sim.validate().unwrap_err().to_string().contains("`sim.h`"));
        let l = LockstepConfig { budget_us: 900, ..LockstepConfig::default() };
        assert!(l.validate(0.001).is_ok());
        assert!(l.validate(0.0005).unwrap_err().to_string().contains("[1, 500]"));
        let r = RealtimeConfig { priority: 0, ..RealtimeConfig::default() };
        assert!(r.validate().unwrap_err().to_string().contains("realtime.priority"));
        let f = FailsafeConfig { descent_rate: 9.0, ..FailsafeConfig::default() };
        assert!(f.validate().unwrap_err().to_string().contains("[0.01, 5]"));
        let checks = c.controller.validate(c.sim.h, &c.plant).unwrap();
        assert_eq!(checks, c.validate().unwrap());
        let e = c.controller.validate(0.1, &c.plant).unwrap_err().to_string();
        assert!(e.contains("controller.apd_fc") && e.contains("(0, 5)"), "{e}");
    }

    #[test]
    fn observer_and_allocation_are_checked_like_every_field() {
        let c =
            Config::from_toml_str("[controller]\nobserver = \"kalman\"\n[actuator]\nallocation = \"anti_windup\"\n")
                .unwrap();
        assert_eq!(
            (c.controller.observer, c.actuator.allocation),
            (ObserverKind::Kalman, AllocationPolicy::AntiWindup)
        );
        assert_eq!(Config::default().controller.observer, ObserverKind::None);
        assert_eq!(Config::default().actuator.allocation, AllocationPolicy::PerRotor);
        let e = err("[actuator]\nallocation = \"greedy\"\n");
        assert!(e.contains("actuator.allocation") && e.contains("per_rotor") && e.contains("anti_windup"), "{e}");
        let e = err("[controller]\nobserver = \"luenberger\"\n");
        assert!(e.contains("controller.observer") && e.contains("kalman"), "{e}");
        // The filter weighs samples by their variance: a zero variance is refused, naming it …
        let e = err("[controller]\nobserver = \"kalman\"\n[noise]\nvar_attitude = 0.0\n");
        assert!(e.contains("`noise.var_attitude`") && e.contains("(0, 1]"), "{e}");
        // … but only with the filter on.
        assert!(Config::from_toml_str("[noise]\nvar_attitude = 0.0\n").is_ok());
        let e = err("[controller.kalman]\nf_rate_max = [0.3, -1.0, 0.05]\n");
        assert!(e.contains("controller.kalman.f_rate_max[1]") && e.contains("[0.000000001, 10000]"), "{e}");
    }

    #[test]
    fn non_finite_values_are_refused() {
        let e = err("[sim]\nh = nan\n");
        assert!(e.contains("sim.h"), "{e}");
        let e = err("[plant]\nj = inf\n");
        assert!(e.contains("plant.j"), "{e}");
    }
}
