//! The 6-DoF quadrotor as both sides know it: its physical parameters with their checks, and its
//! rotors: where each sits, which way it spins, and the map between the rotors' squared speeds
//! and the wrench (F, Mx, My, Mz) with its inverse, the mixer. The plant (`vehicles::quad`)
//! integrates the body with them; a controller allocates its wrench with the same mixer.
//!
//! Frames: the world is z up, the body x forward, y left, z up (FLU). Rotor i at (x_i, y_i)
//! pushes T_i = C_T·Ω_i² along body z and twists the body by −s_i·C_Q·Ω_i² about body z,
//! s_i = +1 for a rotor spinning counter-clockwise seen from above: so
//! (F, Mx, My, Mz) = Σ_i (1, y_i, −x_i, −s_i·C_Q/C_T)·C_T·Ω_i².

use serde::{Deserialize, Serialize};

use crate::ConfigError;

/// The arrangement of the four rotors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// X: the arms 45° off the nose (the default). Rotors in Betaflight's Quad X order:
    /// 1 rear right (CW), 2 front right (CCW), 3 rear left (CCW), 4 front left (CW), props in.
    #[default]
    X,
    /// +: an arm on the nose. Rotors 1 rear (CW), 2 right (CCW), 3 left (CCW), 4 front (CW):
    /// opposite rotors spin alike, as on any quad.
    Plus,
}

impl Layout {
    /// The layout whose rotors (in motor order, arm length `l`) these are, to a relative 1e-9;
    /// `None` for any other arrangement. How a controller reads the layout off the wire.
    pub fn of_rotors(pos: &[[f64; 2]], spin: &[f64], l: f64) -> Option<Self> {
        [Layout::X, Layout::Plus].into_iter().find(|&layout| {
            let p = QuadParams { l, layout, ..QuadParams::default() };
            let Ok(g) = Geometry::new(&p) else { return false };
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * l.abs().max(1.0);
            g.rotors.iter().enumerate().all(|(i, r)| {
                pos.get(i).is_some_and(|q| close(q[0], r.pos[0]) && close(q[1], r.pos[1]))
                    && spin.get(i).is_some_and(|&s| s == r.spin)
            }) && pos.get(4..).is_none_or(|rest| rest.iter().all(|q| q == &[0.0, 0.0]))
        })
    }

    /// Its name in a config.
    pub fn name(self) -> &'static str {
        match self {
            Layout::X => "x",
            Layout::Plus => "plus",
        }
    }
}

/// The quadrotor's physical parameters (`[quad]` in a config; a field named in an error as
/// there, e.g. `quad.j[0]` for Jx). Defaults: a 450 mm class quad, from Luukkonen,
/// "Modelling and control of quadcopter" (Aalto University, 2011), Table 1 (after Bresciani
/// 2008): m, l, C_T (k), C_Q (b), Jx, Jy, Jz, C_d (A); C_rot is the paper's Table 2 C_dθ on
/// each axis; Ω_max is ours, √2.1 × the hover speed (thrust-to-weight 2.1, a common margin).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QuadParams {
    /// Mass (kg).
    pub m: f64,
    /// Gravity (m/s²).
    pub g: f64,
    /// Arm length: rotor hub to centre (m).
    pub l: f64,
    /// Inertia about body x, y, z (kg·m²).
    pub j: [f64; 3],
    /// Thrust coefficient C_T: T = C_T·Ω² (N/(rad/s)²).
    pub c_t: f64,
    /// Drag-torque coefficient C_Q: |τ_z| = C_Q·Ω² (N·m/(rad/s)²).
    pub c_q: f64,
    /// Linear drag per world axis (N/(m/s)).
    pub c_d: [f64; 3],
    /// Rotational drag per body axis (N·m/(rad/s)).
    pub c_rot: [f64; 3],
    /// Lowest rotor speed (rad/s).
    pub omega_min: f64,
    /// Highest rotor speed (rad/s).
    pub omega_max: f64,
    /// Motor time constant (s); 0: a rotor takes its commanded speed at once.
    pub tau_motor: f64,
    /// Rotor arrangement.
    pub layout: Layout,
    /// A ground at z = 0 (the plant's world, not the airframe): the body cannot go below it and
    /// rests on it, level and still, while its thrust does not lift it. Off: the paper's flights,
    /// which start and stay in the air.
    pub ground: bool,
}

impl Default for QuadParams {
    fn default() -> Self {
        Self {
            m: 0.468,
            g: 9.81,
            l: 0.225,
            j: [4.856e-3, 4.856e-3, 8.801e-3],
            c_t: 2.980e-6,
            c_q: 1.140e-7,
            c_d: [0.25, 0.25, 0.25],
            c_rot: [1.2e-4, 1.2e-4, 1.2e-4],
            omega_min: 0.0,
            omega_max: 900.0,
            tau_motor: 0.0,
            layout: Layout::X,
            ground: false,
        }
    }
}

fn field(name: &str, message: String) -> ConfigError {
    ConfigError::Field { field: format!("quad.{name}"), message }
}

fn within(name: &str, v: f64, lo: f64, hi: f64, lo_open: bool) -> Result<(), ConfigError> {
    let ok = v.is_finite() && (if lo_open { v > lo } else { v >= lo }) && v <= hi;
    if ok {
        Ok(())
    } else {
        let open = if lo_open { "(" } else { "[" };
        Err(field(name, format!("must be a finite number in {open}{lo}, {hi}], got {v}")))
    }
}

impl QuadParams {
    /// The total thrust the rotors can give, [4·C_T·Ω_min², 4·C_T·Ω_max²] (N): (16) for four rotors.
    pub fn thrust_range(&self) -> (f64, f64) {
        let k = 4.0 * self.c_t;
        (k * self.omega_min * self.omega_min, k * self.omega_max * self.omega_max)
    }

    /// The rotor speed at which the four rotors together carry the weight (rad/s).
    pub fn hover_speed(&self) -> f64 {
        (self.m * self.g / (4.0 * self.c_t)).sqrt()
    }

    /// Checks every value against its allowed range and the body against physics: the inertia
    /// of a rigid body obeys the triangle inequality, the rotors must make yaw torque (C_Q > 0)
    /// and hover must be within Ω_max.
    pub fn validate(&self) -> Result<(), ConfigError> {
        within("m", self.m, 0.0, 100.0, true)?;
        within("g", self.g, 0.0, 100.0, false)?;
        within("l", self.l, 0.0, 10.0, true)?;
        for (i, n) in ["j[0]", "j[1]", "j[2]"].iter().enumerate() {
            within(n, self.j[i], 0.0, 100.0, true)?;
        }
        let [a, b, c] = self.j;
        for (n, v, others) in [("j[0]", a, b + c), ("j[1]", b, a + c), ("j[2]", c, a + b)] {
            if v > others * (1.0 + 1e-12) {
                return Err(field(
                    n,
                    format!("{v} exceeds the sum of the other two ({others}): no rigid body has that inertia"),
                ));
            }
        }
        within("c_t", self.c_t, 0.0, 1.0, true)?;
        within("c_q", self.c_q, 0.0, 1.0, false)?;
        if self.c_q == 0.0 {
            return Err(field(
                "c_q",
                "must be > 0: with no drag torque the rotors make no yaw, and (F, Mx, My, Mz) cannot be allocated"
                    .into(),
            ));
        }
        for (i, n) in ["c_d[0]", "c_d[1]", "c_d[2]"].iter().enumerate() {
            within(n, self.c_d[i], 0.0, 100.0, false)?;
        }
        for (i, n) in ["c_rot[0]", "c_rot[1]", "c_rot[2]"].iter().enumerate() {
            within(n, self.c_rot[i], 0.0, 1.0, false)?;
        }
        within("omega_max", self.omega_max, 0.0, 1e5, true)?;
        within("omega_min", self.omega_min, 0.0, self.omega_max, false)?;
        if self.omega_min >= self.omega_max {
            return Err(field(
                "omega_min",
                format!("must be below omega_max ({}), got {}", self.omega_max, self.omega_min),
            ));
        }
        within("tau_motor", self.tau_motor, 0.0, 1.0, false)?;
        let hover = self.hover_speed();
        if hover >= self.omega_max {
            return Err(field(
                "omega_max",
                format!("{} rad/s cannot hover: the weight needs {hover:.1} rad/s on each rotor", self.omega_max),
            ));
        }
        Geometry::new(self).map(|_| ())
    }
}

/// One rotor: where it sits in the body's plane and which way it spins.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rotor {
    /// Hub position (x forward, y left) in the body frame (m).
    pub pos: [f64; 2],
    /// +1 counter-clockwise seen from above, −1 clockwise.
    pub spin: f64,
}

/// The rotors and the map between their squared speeds and the wrench (F, Mx, My, Mz).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    /// The four rotors in motor order (1–4).
    pub rotors: [Rotor; 4],
    /// (F, Mx, My, Mz) = `b`·Ω², row by row.
    pub b: [[f64; 4]; 4],
    /// Ω² = `mix`·(F, Mx, My, Mz): the inverse of `b`.
    pub mix: [[f64; 4]; 4],
}

impl Geometry {
    /// The rotors of `p.layout` at arm length `p.l`; refuses a geometry whose wrench map
    /// cannot be inverted (it could not produce some axis, e.g. yaw).
    pub fn new(p: &QuadParams) -> Result<Self, ConfigError> {
        let (l, d) = (p.l, p.l * std::f64::consts::FRAC_1_SQRT_2);
        let r = |x: f64, y: f64, spin: f64| Rotor { pos: [x, y], spin };
        let rotors = match p.layout {
            Layout::X => [r(-d, -d, -1.0), r(d, -d, 1.0), r(-d, d, 1.0), r(d, d, -1.0)],
            Layout::Plus => [r(-l, 0.0, -1.0), r(0.0, -l, 1.0), r(0.0, l, 1.0), r(l, 0.0, -1.0)],
        };
        let mut b = [[0.0; 4]; 4];
        for (i, ro) in rotors.iter().enumerate() {
            b[0][i] = p.c_t;
            b[1][i] = p.c_t * ro.pos[1];
            b[2][i] = -p.c_t * ro.pos[0];
            b[3][i] = -ro.spin * p.c_q;
        }
        let mix = invert4(&b).ok_or_else(|| {
            field(
                "layout",
                format!(
                    "the rotors of layout {} with l = {} cannot produce every axis of (F, Mx, My, Mz)",
                    p.layout.name(),
                    p.l
                ),
            )
        })?;
        Ok(Self { rotors, b, mix })
    }

    /// The wrench (F, Mx, My, Mz) of rotor speeds `omega`.
    #[inline]
    pub fn wrench(&self, omega: &[f64; 4]) -> [f64; 4] {
        let w2 = omega.map(|w| w * w);
        self.b.map(|row| row[0] * w2[0] + row[1] * w2[1] + row[2] * w2[2] + row[3] * w2[3])
    }

    /// The wrench when rotor i gives only `share[i]` of its thrust and drag torque.
    #[inline]
    pub fn wrench_shared(&self, omega: &[f64; 4], share: &[f64; 4]) -> [f64; 4] {
        let w2 = [0, 1, 2, 3].map(|i| share[i] * omega[i] * omega[i]);
        self.b.map(|row| row[0] * w2[0] + row[1] * w2[1] + row[2] * w2[2] + row[3] * w2[3])
    }
}

/// The inverse of a 4×4 matrix by Gauss–Jordan elimination with partial pivoting; `None` when a
/// pivot is negligible against the matrix's scale (singular).
fn invert4(a: &[[f64; 4]; 4]) -> Option<[[f64; 4]; 4]> {
    let scale = a.iter().flatten().fold(0.0f64, |s, v| s.max(v.abs()));
    let mut m = *a;
    let mut inv = [[0.0; 4]; 4];
    for (i, row) in inv.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for c in 0..4 {
        let p = (c..4).max_by(|&i, &j| m[i][c].abs().total_cmp(&m[j][c].abs()))?;
        // Each row of `b` is scaled by its own unit (N, N·m): judge a pivot against its row.
        let row_scale = m[p].iter().fold(0.0f64, |s, v| s.max(v.abs()));
        let negligible = m[p][c].abs() <= 1e-9 * row_scale.max(f64::MIN_POSITIVE) || m[p][c].is_nan();
        if negligible || scale == 0.0 {
            return None;
        }
        m.swap(c, p);
        inv.swap(c, p);
        let d = m[c][c];
        for k in 0..4 {
            m[c][k] /= d;
            inv[c][k] /= d;
        }
        for r in 0..4 {
            if r != c {
                let f = m[r][c];
                for k in 0..4 {
                    m[r][k] -= f * m[c][k];
                    inv[r][k] -= f * inv[c][k];
                }
            }
        }
    }
    Some(inv)
}

/// A reference for the quad in 3-D, each axis with its derivatives to the 4th in closed form.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum QuadTrajectory {
    /// The paper's reference (Section 4) on each axis: a step from `from` to `to` through the
    /// 5th-order pre-filter ω_n⁵/(s + ω_n)⁵ (`crate::prefilter`), at a constant heading ψ.
    Step {
        /// Where it starts (m).
        from: [f64; 3],
        /// The step of each axis, `to − from` (m).
        delta: [f64; 3],
        /// The pre-filtered unit step: every axis is its `delta` times this (the filter is linear).
        unit: crate::prefilter::StepPrefilter,
        /// Heading (rad).
        psi: f64,
    },
    /// Hold a point and a heading.
    Hover {
        /// Position (m).
        p: [f64; 3],
        /// Heading ψ (rad).
        psi: f64,
    },
    /// A helix from `start`: x = x₀ + r·(1 − cos ωt), y = y₀ + r·sin ωt, z = z₀ + v_z·t, at a
    /// constant heading ψ.
    Helix {
        /// Where it starts (m).
        start: [f64; 3],
        /// Radius (m).
        radius: f64,
        /// Angular rate (rad/s).
        omega: f64,
        /// Climb rate (m/s).
        climb: f64,
        /// Heading (rad).
        psi: f64,
    },
    /// A mission from the ground and back: take off from `start` (on the ground) at t = 0, then
    /// at t = `hold` and t = 2·`hold` the next leg; each leg is the pre-filtered step of
    /// [`QuadTrajectory::Step`] by its `legs` row, so the reference is `start` plus the sum of the
    /// legs begun, each with its derivatives (the filter is linear), at a constant heading ψ.
    Mission {
        /// Where it starts, on the ground (m).
        start: [f64; 3],
        /// Each leg's step (m): take-off, the step, the landing.
        legs: [[f64; 3]; 3],
        /// Seconds from one leg's start to the next's.
        hold: f64,
        /// The pre-filtered unit step.
        unit: crate::prefilter::StepPrefilter,
        /// Heading (rad).
        psi: f64,
    },
    /// A figure-8 (Gerono's lemniscate) through `centre`: x = x₀ + a·sin ωt,
    /// y = y₀ + (a/2)·sin 2ωt, z = z₀, at a constant heading ψ.
    Figure8 {
        /// Its centre (m), where it starts.
        centre: [f64; 3],
        /// Half its length (m).
        a: f64,
        /// Angular rate (rad/s).
        omega: f64,
        /// Heading (rad).
        psi: f64,
    },
}

/// The shape of the quad's trajectory (`quad_trajectory.kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum QuadShape {
    /// Hold `at` and ψ.
    Hover,
    /// A climbing helix from `at`.
    #[default]
    Helix,
    /// A figure-8 through `at`.
    Figure8,
    /// The paper's pre-filtered step on each axis, from `at` to `to`, at `omega_n`.
    Step,
    /// Take off from the ground below `at` to `at`, step to `to`, land below `to`: three
    /// pre-filtered steps at `omega_n`, `hold` seconds apart (needs `quad.ground = true`).
    Mission,
}

impl QuadShape {
    /// Its name in a config.
    pub fn name(self) -> &'static str {
        match self {
            Self::Hover => "hover",
            Self::Helix => "helix",
            Self::Figure8 => "figure8",
            Self::Step => "step",
            Self::Mission => "mission",
        }
    }
}

/// What the quad flies (`[quad_trajectory]` in a config): a shape and its sizes; each shape reads
/// the fields it names and ignores the others. Defaults: the README table's helix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QuadTrajectoryConfig {
    /// `hover`, `helix`, `figure8`, `step` or `mission`.
    pub kind: QuadShape,
    /// Hover: the point; helix and step: where it starts; figure-8: its centre; mission: the
    /// point it takes off to, from the ground below it (m).
    pub at: [f64; 3],
    /// Step: where it ends; mission: where its step goes, before it lands below it (m).
    pub to: [f64; 3],
    /// Step and mission: the pre-filter's natural frequency ω_n (rad/s), as `trajectory.omega_n`.
    pub omega_n: f64,
    /// Mission: seconds from one leg's start to the next's (take-off at 0, the step at `hold`,
    /// the landing at 2·`hold`).
    pub hold: f64,
    /// Helix: its radius (m).
    pub radius: f64,
    /// Figure-8: half its length a (m).
    pub a: f64,
    /// Helix and figure-8: the angular rate ω (rad/s).
    pub omega: f64,
    /// Helix: the climb rate (m/s).
    pub climb: f64,
    /// The heading ψ (rad).
    pub psi: f64,
}

impl Default for QuadTrajectoryConfig {
    fn default() -> Self {
        Self {
            kind: QuadShape::Helix,
            at: [0.0, 0.0, 1.0],
            to: [1.0, 1.0, 2.0],
            omega_n: 2.0,
            hold: 8.0,
            radius: 1.0,
            a: 1.5,
            omega: 0.5,
            climb: 0.1,
            psi: 0.3,
        }
    }
}

fn traj_within(name: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(ConfigError::Field {
            field: format!("quad_trajectory.{name}"),
            message: format!("must be a finite number in [{lo}, {hi}], got {v}"),
        })
    }
}

impl QuadTrajectoryConfig {
    /// Checks every value against its range (positions within ±1 km, rates within ±100 rad/s).
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (i, v) in self.at.iter().enumerate() {
            traj_within(&format!("at[{i}]"), *v, -1000.0, 1000.0)?;
        }
        for (i, v) in self.to.iter().enumerate() {
            traj_within(&format!("to[{i}]"), *v, -1000.0, 1000.0)?;
        }
        traj_within("omega_n", self.omega_n, 1e-3, 100.0)?;
        traj_within("hold", self.hold, 0.1, 3600.0)?;
        if self.kind == QuadShape::Mission {
            for (i, v) in [self.at[2], self.to[2]].into_iter().enumerate() {
                if v <= 0.0 {
                    let name = if i == 0 { "at[2]" } else { "to[2]" };
                    return Err(ConfigError::Field {
                        field: format!("quad_trajectory.{name}"),
                        message: format!("a mission flies above the ground: must be above 0 m, got {v}"),
                    });
                }
            }
        }
        traj_within("radius", self.radius, 0.0, 1000.0)?;
        traj_within("a", self.a, 0.0, 1000.0)?;
        traj_within("omega", self.omega, -100.0, 100.0)?;
        traj_within("climb", self.climb, -100.0, 100.0)?;
        traj_within("psi", self.psi, -10.0, 10.0)
    }

    /// The trajectory it describes.
    pub fn trajectory(&self) -> QuadTrajectory {
        let c = *self;
        match c.kind {
            QuadShape::Hover => QuadTrajectory::Hover { p: c.at, psi: c.psi },
            QuadShape::Helix => {
                QuadTrajectory::Helix { start: c.at, radius: c.radius, omega: c.omega, climb: c.climb, psi: c.psi }
            }
            QuadShape::Figure8 => QuadTrajectory::Figure8 { centre: c.at, a: c.a, omega: c.omega, psi: c.psi },
            QuadShape::Step => QuadTrajectory::step(c.at, c.to, c.omega_n, c.psi),
            QuadShape::Mission => QuadTrajectory::mission(c.at, c.to, c.omega_n, c.hold, c.psi),
        }
    }
}

/// k·sin(w·t + φ) and its four derivatives.
fn sine(k: f64, w: f64, phase: f64, t: f64) -> [f64; 5] {
    let (s, c) = (w * t + phase).sin_cos();
    [k * s, k * w * c, -k * w * w * s, -k * w.powi(3) * c, k * w.powi(4) * s]
}

impl QuadTrajectory {
    /// The paper's pre-filtered step on each axis from `from` to `to` at `omega_n`, heading `psi`.
    pub fn step(from: [f64; 3], to: [f64; 3], omega_n: f64, psi: f64) -> Self {
        let delta = [0, 1, 2].map(|a| to[a] - from[a]);
        QuadTrajectory::Step { from, delta, unit: crate::prefilter::StepPrefilter::new(1.0, omega_n), psi }
    }

    /// The mission: take off from the ground below `at` to `at`, at `hold` s step to `to`, at
    /// 2·`hold` s land on the ground below `to`; each leg pre-filtered at `omega_n`, heading `psi`.
    pub fn mission(at: [f64; 3], to: [f64; 3], omega_n: f64, hold: f64, psi: f64) -> Self {
        let start = [at[0], at[1], 0.0];
        let legs = [[0.0, 0.0, at[2]], [to[0] - at[0], to[1] - at[1], to[2] - at[2]], [0.0, 0.0, -to[2]]];
        let unit = crate::prefilter::StepPrefilter::new(1.0, omega_n);
        QuadTrajectory::Mission { start, legs, hold, unit, psi }
    }

    /// Whether it starts on the ground (z = 0): the mission.
    pub fn starts_on_ground(&self) -> bool {
        matches!(self, QuadTrajectory::Mission { .. })
    }

    /// Refuses a trajectory that asks the rotors for more thrust than they have (or less than
    /// their least) at some instant of a flight of `duration` s: the thrust it needs is
    /// |m·a_d + m·g·ẑ + C_d∘v_d| (the body's drag on the reference velocity), checked every
    /// 10 ms (at most 10⁵ instants: a longer flight is checked at a coarser step) against
    /// [4·C_T·Ω_min², 4·C_T·Ω_max²].
    pub fn check_feasible(&self, q: &QuadParams, duration: f64) -> Result<(), ConfigError> {
        let (f_min, f_max) = q.thrust_range();
        let step = (duration / 1e5).max(0.01);
        let n = (duration / step).ceil().max(1.0) as u64;
        for i in 0..=n {
            let t = (i as f64 * step).min(duration);
            let r = self.at(t);
            let need = [0, 1, 2].map(|a| {
                let g = if a == 2 { q.g } else { 0.0 };
                q.m * (r.p[a].d2 + g) + q.c_d[a] * r.p[a].d1
            });
            let f = (need[0] * need[0] + need[1] * need[1] + need[2] * need[2]).sqrt();
            if f > f_max || f < f_min {
                let (bound, limit) = if f > f_max { ("most", f_max) } else { ("least", f_min) };
                return Err(ConfigError::Field {
                    field: "quad_trajectory".into(),
                    message: format!(
                        "asks for {f:.2} N of thrust at t = {t:.2} s, but the rotors give at {bound} {limit:.2} N \
                         (4·C_T·Ω² of quad.omega_min/omega_max): slow it down or shrink it"
                    ),
                });
            }
        }
        Ok(())
    }

    /// The reference at time t (s).
    pub fn at(&self, t: f64) -> crate::wire::QuadReference {
        use crate::wire::{QuadReference, Reference1};
        let r = |d: [f64; 5]| Reference1 { p: d[0], d1: d[1], d2: d[2], d3: d[3], d4: d[4] };
        let hold = |v: f64| r([v, 0.0, 0.0, 0.0, 0.0]);
        match *self {
            QuadTrajectory::Step { from, delta, unit, psi } => {
                let u = unit.at(t);
                let axis = |a: usize| {
                    let k = delta[a];
                    Reference1 { p: from[a] + k * u.p, d1: k * u.d1, d2: k * u.d2, d3: k * u.d3, d4: k * u.d4 }
                };
                QuadReference { p: [axis(0), axis(1), axis(2)], psi: hold(psi) }
            }
            QuadTrajectory::Mission { start, legs, hold: every, unit, psi } => {
                let u = [0, 1, 2].map(|k| unit.at(t - k as f64 * every));
                let axis = |a: usize| {
                    let mut r = Reference1 { p: start[a], ..Reference1::default() };
                    for (leg, u) in legs.iter().zip(&u) {
                        let k = leg[a];
                        r.p += k * u.p;
                        r.d1 += k * u.d1;
                        r.d2 += k * u.d2;
                        r.d3 += k * u.d3;
                        r.d4 += k * u.d4;
                    }
                    r
                };
                QuadReference { p: [axis(0), axis(1), axis(2)], psi: hold(psi) }
            }
            QuadTrajectory::Hover { p, psi } => QuadReference { p: p.map(hold), psi: hold(psi) },
            QuadTrajectory::Helix { start, radius, omega, climb, psi } => {
                // 1 − cos ωt = 1 + sin(ωt − π/2)
                let mut x = sine(radius, omega, -std::f64::consts::FRAC_PI_2, t);
                x[0] += start[0] + radius;
                let mut y = sine(radius, omega, 0.0, t);
                y[0] += start[1];
                let z = [start[2] + climb * t, climb, 0.0, 0.0, 0.0];
                QuadReference { p: [r(x), r(y), r(z)], psi: hold(psi) }
            }
            QuadTrajectory::Figure8 { centre, a, omega, psi } => {
                let mut x = sine(a, omega, 0.0, t);
                x[0] += centre[0];
                let mut y = sine(0.5 * a, 2.0 * omega, 0.0, t);
                y[0] += centre[1];
                QuadReference { p: [r(x), r(y), hold(centre[2])], psi: hold(psi) }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each derivative the trajectories give against a central difference of the one below.
    #[test]
    fn the_trajectories_derivatives_are_their_rates() {
        let trajectories = [
            QuadTrajectory::Helix { start: [0.1, -0.2, 1.0], radius: 1.0, omega: 0.8, climb: 0.1, psi: 0.3 },
            QuadTrajectory::Figure8 { centre: [0.0, 0.0, 1.0], a: 1.5, omega: 0.6, psi: 0.0 },
            QuadTrajectory::step([0.0, 0.5, 1.0], [1.0, -0.5, 2.0], 2.0, 0.0),
            QuadTrajectory::mission([0.5, 0.0, 1.0], [1.5, -0.5, 1.2], 3.0, 4.0, 0.2),
        ];
        let d = 1e-5;
        for tr in trajectories {
            // The step starts at t = 0, where its 5th derivative jumps (from 0 to ω_n⁵·Δ): a
            // central difference across it is off by O(d); it is checked after the start.
            let times: &[f64] = match tr {
                QuadTrajectory::Step { .. } => &[0.01, 0.7, 3.1],
                // Each leg, its start excepted (t = 0, 4, 8), while another is still moving.
                QuadTrajectory::Mission { .. } => &[0.01, 0.7, 3.1, 4.6, 5.2, 8.3, 9.9],
                _ => &[0.0, 0.7, 3.1],
            };
            for &t in times {
                let (lo, mid, hi) = (tr.at(t - d), tr.at(t), tr.at(t + d));
                for a in 0..3 {
                    let f = |x: &crate::wire::QuadReference| {
                        let p = x.p[a];
                        [p.p, p.d1, p.d2, p.d3, p.d4]
                    };
                    let (l, m, h) = (f(&lo), f(&mid), f(&hi));
                    for k in 0..4 {
                        let num = (h[k] - l[k]) / (2.0 * d);
                        assert!(
                            (num - m[k + 1]).abs() < 1e-6 * (1.0 + m[k + 1].abs()),
                            "{tr:?} t {t} axis {a} d{}",
                            k + 1
                        );
                    }
                }
            }
        }
        // All start where they say, the helix at rest in x.
        let h = trajectories[0].at(0.0);
        assert!((h.p[0].p - 0.1).abs() < 1e-15 && h.p[0].d1.abs() < 1e-15 && (h.p[1].p + 0.2).abs() < 1e-15);
        // The step is the planar pre-filter's on each axis, from `from`, and ends at `to`.
        let s = trajectories[2];
        assert_eq!(s.at(0.0).p.map(|a| a.p), [0.0, 0.5, 1.0]);
        let plane = crate::prefilter::StepPrefilter::new(1.0, 2.0).at(1.3);
        assert_eq!(s.at(1.3).p[0], plane);
        assert_eq!(s.at(1.3).p[1].d2, -plane.d2);
        let end = s.at(60.0).p.map(|a| a.p);
        assert!((end[0] - 1.0).abs() < 1e-12 && (end[1] + 0.5).abs() < 1e-12 && (end[2] - 2.0).abs() < 1e-12);
        // The mission: on the ground below `at` at t = 0, at `at` before the step (t → 4 s), at
        // `to` before the landing (t → 8 s), on the ground below `to` at the end.
        let m = trajectories[3];
        let p = |t: f64| m.at(t).p.map(|a| a.p);
        assert_eq!(p(0.0), [0.5, 0.0, 0.0]);
        let close = |a: [f64; 3], b: [f64; 3], tol: f64| (0..3).all(|i| (a[i] - b[i]).abs() < tol);
        // (ω_n = 3 rad/s over 4 s leaves 0.8 % of a leg: 1 − e^{−12}·Σ_{k<5} 12ᵏ/k!.)
        assert!(close(p(3.999), [0.5, 0.0, 1.0], 1e-2), "{:?}", p(3.999));
        assert!(close(p(7.999), [1.5, -0.5, 1.2], 1e-2), "{:?}", p(7.999));
        assert!(close(p(60.0), [1.5, -0.5, 0.0], 1e-12), "{:?}", p(60.0));
        assert!(m.starts_on_ground() && !s.starts_on_ground());
        // Each leg is the step's pre-filter shifted to its start.
        let unit = crate::prefilter::StepPrefilter::new(1.0, 3.0).at(1.3);
        assert!((m.at(1.3).p[2].p - unit.p).abs() < 1e-15);
    }

    #[test]
    fn a_mission_is_refused_below_the_ground_by_field() {
        let c = QuadTrajectoryConfig { kind: QuadShape::Mission, at: [0.0, 0.0, 0.0], ..Default::default() };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("quad_trajectory.at[2]") && e.contains("above 0"), "{e}");
        let c = QuadTrajectoryConfig { kind: QuadShape::Mission, to: [1.0, 0.0, -1.0], ..Default::default() };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("quad_trajectory.to[2]"), "{e}");
        let c = QuadTrajectoryConfig { hold: 0.0, ..Default::default() };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("quad_trajectory.hold") && e.contains("[0.1, 3600]"), "{e}");
    }
}

/// A finite number in [lo, hi], or the error naming `name` in full.
fn in_range(name: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(ConfigError::Field {
            field: name.to_string(),
            message: format!("must be a finite number in [{lo}, {hi}], got {v}"),
        })
    }
}

/// The quad's time-varying disturbances in the form of (8), `[quad_disturbance]`: on each axis a
/// sum of two sinusoids a·sin(w·t + p). Forces in the world frame (N), torques about the body
/// axes (N·m). `disturbance.enabled` and `disturbance.drag` switch them and the drag, as for
/// the planar vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QuadDisturbanceConfig {
    /// f_x(t) (N).
    pub fx: [crate::config::Sinusoid; 2],
    /// f_y(t) (N).
    pub fy: [crate::config::Sinusoid; 2],
    /// f_z(t) (N).
    pub fz: [crate::config::Sinusoid; 2],
    /// Roll torque (N·m).
    pub mx: [crate::config::Sinusoid; 2],
    /// Pitch torque (N·m).
    pub my: [crate::config::Sinusoid; 2],
    /// Yaw torque (N·m).
    pub mz: [crate::config::Sinusoid; 2],
}

impl Default for QuadDisturbanceConfig {
    /// The planar defaults of (8) carried over axis by axis: f_x on x and on y (phases shifted by
    /// 1 rad), f_z on z, f_θ on roll and pitch (shifted by 1 rad), a quarter of f_θ on yaw
    /// (shifted by 2 rad).
    fn default() -> Self {
        let d = crate::config::DisturbanceConfig::default();
        let shift = |s: [crate::config::Sinusoid; 2], dp: f64, k: f64| {
            s.map(|x| crate::config::Sinusoid { a: k * x.a, w: x.w, p: x.p + dp })
        };
        Self {
            fx: d.fx,
            fy: shift(d.fx, 1.0, 1.0),
            fz: d.fz,
            mx: d.ftheta,
            my: shift(d.ftheta, 1.0, 1.0),
            mz: shift(d.ftheta, 2.0, 0.25),
        }
    }
}

impl QuadDisturbanceConfig {
    /// The six axes in the order force x, y, z, torque x, y, z.
    pub fn axes(&self) -> [[crate::config::Sinusoid; 2]; 6] {
        [self.fx, self.fy, self.fz, self.mx, self.my, self.mz]
    }

    /// Checks amplitude (±100 N or N·m), frequency ([0, 1e4] rad/s) and phase of each sinusoid.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (name, pair) in ["fx", "fy", "fz", "mx", "my", "mz"].iter().zip(self.axes()) {
            for (i, s) in pair.iter().enumerate() {
                in_range(&format!("quad_disturbance.{name}[{i}].a"), s.a, -100.0, 100.0)?;
                in_range(&format!("quad_disturbance.{name}[{i}].w"), s.w, 0.0, 1e4)?;
                in_range(&format!("quad_disturbance.{name}[{i}].p"), s.p, -1e3, 1e3)?;
            }
        }
        Ok(())
    }
}

/// The quad's sensor noise per component, `[quad_sensor]`: each absent entry is `[noise]`'s
/// variance (`var_translation` for position and velocity, `var_attitude` for the attitude and the
/// body rates), and `noise.enabled` switches them all.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QuadSensorConfig {
    /// Variance of x, y, z (m²).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub var_position: Option<[f64; 3]>,
    /// Variance of ẋ, ẏ, ż ((m/s)²).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub var_velocity: Option<[f64; 3]>,
    /// Variance of each component of the attitude error's rotation vector, body x, y, z (rad²).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub var_attitude: Option<[f64; 3]>,
    /// Variance of the body rates p, q, r ((rad/s)²).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub var_rates: Option<[f64; 3]>,
}

impl QuadSensorConfig {
    /// Checks every variance given, in [0, 1].
    pub fn validate(&self) -> Result<(), ConfigError> {
        let groups = [
            ("var_position", self.var_position),
            ("var_velocity", self.var_velocity),
            ("var_attitude", self.var_attitude),
            ("var_rates", self.var_rates),
        ];
        for (name, v) in groups {
            for (i, x) in v.iter().flatten().enumerate() {
                in_range(&format!("quad_sensor.{name}[{i}]"), *x, 0.0, 1.0)?;
            }
        }
        Ok(())
    }

    /// The twelve variances in draw order (position, velocity, attitude, rates), each group its
    /// own or `[noise]`'s; all 0 with the noise off.
    pub fn variances(&self, n: &crate::config::NoiseConfig) -> [f64; 12] {
        if !n.enabled {
            return [0.0; 12];
        }
        let (t, a) = ([n.var_translation; 3], [n.var_attitude; 3]);
        let g = [
            self.var_position.unwrap_or(t),
            self.var_velocity.unwrap_or(t),
            self.var_attitude.unwrap_or(a),
            self.var_rates.unwrap_or(a),
        ];
        std::array::from_fn(|i| g[i / 3][i % 3])
    }
}
