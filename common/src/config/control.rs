//! The controller's settings (`[controller]`): which law, its gains and their checks against
//! Theorem 2 and the LMI (51), the switching and P3x options, the Kalman observer.

use clap::ValueEnum;
use serde::{Deserialize, Serialize};

use super::check::{field, range};
use super::{ConfigError, NoiseConfig, PlantParams};
use crate::lyapunov::{check_gains, is_hurwitz, mat3, GainCheck, GainError};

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

/// The quad's yaw PID gains (k_pψ, k_iψ, k_dψ), `[controller.yaw]`: the form of (37)–(38) for the
/// fully actuated ψ, used by AIBC-6 and CPID-6 (the planar vehicle has no yaw).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct YawGains {
    /// k_pψ.
    pub kp: f64,
    /// k_iψ.
    pub ki: f64,
    /// k_dψ.
    pub kd: f64,
}

impl Default for YawGains {
    /// The altitude loop's gains of Section 4 (24, 18, 9.5): ψ is fully actuated, as z is.
    fn default() -> Self {
        Self { kp: 24.0, ki: 18.0, kd: 9.5 }
    }
}

impl YawGains {
    /// Each gain in (0, 1e6] and the loop Hurwitz, as the altitude loop's.
    pub fn validate(&self) -> Result<(), ConfigError> {
        pid3("controller.yaw", self.kp, self.ki, self.kd, ("kp", "ki", "kd"))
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
    /// Cut-off f_c of CPID-6's approximated differentiator (A4) (Hz), the quad's cascade. Not the
    /// paper's 10 Hz: under the paper's noise CPID-6 diverges with it (10 of 10 seeds, within
    /// about a second) and holds at 2 Hz (docs/aibc6.md).
    pub quad_apd_fc: f64,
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
    /// The quad's yaw loop (AIBC-6 and CPID-6).
    pub yaw: YawGains,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            kind: ControllerKind::Aibc,
            switching: Switching::Sign,
            boundary_layer: 0.5,
            apd_fc: 10.0,
            quad_apd_fc: 2.0,
            p3x: P3xSource::Printed,
            altitude: AltitudeGains::default(),
            cpid: CpidGains::default(),
            ibc: IbcGains::default(),
            aibc: AibcGains::default(),
            observer: ObserverKind::None,
            kalman: KalmanConfig::default(),
            yaw: YawGains::default(),
        }
    }
}

impl ControllerConfig {
    /// Checks Φ, f_c (below the Nyquist frequency of the tick period `h`) and every gain table,
    /// IBC and AIBC against Theorem 2 with the plant's m and F_max.
    pub fn validate(&self, h: f64, plant: &PlantParams) -> Result<GainChecks, ConfigError> {
        range("controller.boundary_layer", self.boundary_layer, 1e-6, 1e3)?;
        let nyquist = 0.5 / h;
        for (name, fc) in [("controller.apd_fc", self.apd_fc), ("controller.quad_apd_fc", self.quad_apd_fc)] {
            if !(fc > 0.0 && fc < nyquist) {
                return Err(field(
                    name,
                    format!(
                        "must be in (0, {}) Hz (below the Nyquist frequency 1/(2h) of sim.h = {h} s; a longer step lowers it), got {fc}",
                        super::check::bound(nyquist)
                    ),
                ));
            }
        }
        self.altitude.validate()?;
        self.yaw.validate()?;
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

/// Results of the gain checks, computed during validation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainChecks {
    /// IBC's Theorem 2 check.
    pub ibc: GainCheck,
    /// AIBC's check with its gains.
    pub aibc: GainCheck,
}

/// The companion computer's position loop above a flight stack (`[position_loop]`, read by
/// `quadstep betaflight`): per axis a = r̈ + k_p·e + k_d·ė + k_i·∫e, turned into attitude and
/// thrust set-points. Not the paper's: the paper's laws fly the rotors themselves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PositionLoopConfig {
    /// x and y: proportional (1/s²).
    pub kp_xy: f64,
    /// x and y: derivative (1/s).
    pub kd_xy: f64,
    /// x and y: integral (1/s³); 0 turns it off.
    pub ki_xy: f64,
    /// z: proportional (1/s²).
    pub kp_z: f64,
    /// z: derivative (1/s).
    pub kd_z: f64,
    /// z: integral (1/s³); 0 turns it off.
    pub ki_z: f64,
    /// ψ: proportional (1/s).
    pub kp_psi: f64,
    /// The largest integral of the position error per axis (m·s), its anti-windup bound.
    pub integral_limit: f64,
    /// The largest tilt the loop asks (degrees).
    pub max_tilt_deg: f64,
    /// Whether each update uses the mean of the position and velocity readings since the last
    /// one (the loop runs every 10th tick; the mean of 10 readings has a tenth of the noise's
    /// variance, 4.5 ms older), rather than the last reading alone.
    pub average_readings: bool,
}

impl Default for PositionLoopConfig {
    fn default() -> Self {
        Self {
            kp_xy: 10.0,
            kd_xy: 5.0,
            ki_xy: 3.0,
            kp_z: 10.0,
            kd_z: 5.0,
            ki_z: 3.0,
            kp_psi: 1.5,
            integral_limit: 2.0,
            max_tilt_deg: 30.0,
            average_readings: true,
        }
    }
}

impl PositionLoopConfig {
    /// Checks each gain's range and that each axis's loop s³ + k_d·s² + k_p·s + k_i is stable
    /// (Routh: k_p·k_d > k_i).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let p = "position_loop";
        for (n, v) in [("kp_xy", self.kp_xy), ("kd_xy", self.kd_xy), ("kp_z", self.kp_z), ("kd_z", self.kd_z)] {
            if !(v.is_finite() && v > 0.0 && v <= 1e3) {
                return Err(field(&format!("{p}.{n}"), format!("must be in (0, 1000], got {v}")));
            }
        }
        range(&format!("{p}.ki_xy"), self.ki_xy, 0.0, 1e3)?;
        range(&format!("{p}.ki_z"), self.ki_z, 0.0, 1e3)?;
        range(&format!("{p}.kp_psi"), self.kp_psi, 0.0, 100.0)?;
        range(&format!("{p}.integral_limit"), self.integral_limit, 0.0, 100.0)?;
        range(&format!("{p}.max_tilt_deg"), self.max_tilt_deg, 1.0, 60.0)?;
        for (axis, kp, kd, ki) in [("xy", self.kp_xy, self.kd_xy, self.ki_xy), ("z", self.kp_z, self.kd_z, self.ki_z)] {
            // Rounded for the message only (3·2.8 prints as 8.399999999999999 otherwise).
            let pd = (kp * kd * 1e9).round() / 1e9;
            if ki >= kp * kd {
                return Err(field(
                    &format!("{p}.ki_{axis}"),
                    format!(
                        "the loop s³ + kd_{axis}·s² + kp_{axis}·s + ki_{axis} is not stable: \
                         needs kp_{axis}·kd_{axis} > ki_{axis} (here {kp}·{kd} = {pd} ≤ {ki}); allowed: 0 ≤ ki_{axis} < {pd}"
                    ),
                ));
            }
        }
        Ok(())
    }
}
