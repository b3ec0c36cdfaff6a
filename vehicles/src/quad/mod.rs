//! The 6-DoF quadrotor: a rigid body with four rotors, the vehicle of the paper's Remark 2.
//!
//! The paper models only the planar (3-DoF) case, (9)–(11); this is the standard rigid-body
//! model it points to, written out here (docs/VEHICLES.md has the derivation):
//! - frames: the world is z up (as the planar model), the body is x forward, y left, z up
//!   (FLU); the attitude is the unit quaternion q = (w, x, y, z) taking body to world vectors,
//!   renormalised after every step;
//! - rotor i at (x_i, y_i) in the body's plane pushes T_i = C_T·Ω_i² along body z and twists
//!   the body by −s_i·C_Q·Ω_i² about body z, s_i = +1 for a rotor spinning counter-clockwise
//!   seen from above, −1 clockwise (the air's drag on a rotor turns the body the other way);
//! - translation: m·v̇ = R(q)·(0, 0, ΣT) − m·g·e_z − C_d ⊙ v + f(t), the drag and f(t) of (8)
//!   per world axis;
//! - rotation: J·ω̇ = τ − ω × (J·ω) − C_rot ⊙ ω + τ_f(t), body rates ω, J = diag(Jx, Jy, Jz),
//!   τ = (Σ T_i·y_i, −Σ T_i·x_i, −Σ s_i·C_Q·Ω_i²);
//! - q̇ = ½·q ⊗ (0, ω);
//! - rotors: Ω_i held over the step as commanded (τ_motor = 0), or a first-order lag
//!   Ω̇_i = (Ω_cmd,i − Ω_i)/τ_motor integrated with the body; commands outside
//!   [Ω_min, Ω_max] are limited there, as a motor is, and reported as saturated.
//!
//! Named deviations from a full model: the rotors' own gyroscopic torque (J_r·Ω) and blade
//! flapping are left out (J_r ≈ 3e-5 kg·m² against Jx ≈ 5e-3 for the defaults); thrust does not
//! change with the inflow.
//!
//! - the ground (`quad.ground`, off by default): a plane at z = 0 the body cannot pass. A step
//!   that ends below it puts the body on it at rest: z = 0, the horizontal position it had before
//!   the step (its feet hold), v = ω = 0, level with its heading kept. It leaves the ground by
//!   itself when its thrust lifts it, since the next step then ends above z = 0. A named
//!   simplification: no bounce, no tipping over, no friction model; the speed at which it came
//!   down is kept ([`Quad::touchdowns`]), so a crash is seen as one.
//!
//! [`Quad`] ties it together: `sample` (truth + noise) then `step_rotors`.

pub mod dynamics;
pub mod noise;

use common::config::{NoiseConfig, Sinusoid};
use common::ConfigError;

pub use common::quad::{Geometry, Layout, QuadParams, Rotor};
pub use common::wire::QuadState;

/// Disturbances in the form of (8), per axis: f(t) as a sum of two sinusoids on the world forces
/// (x, y, z) and the body torques (x, y, z), plus the drag of [`QuadParams`] when `drag` is on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadDisturbance {
    /// The time-varying f(t) on or off.
    pub enabled: bool,
    /// The drag −C_d·v and −C_rot·ω on or off.
    pub drag: bool,
    /// f(t) on force x, y, z (N) and torque x, y, z (N·m).
    pub f: [[Sinusoid; 2]; 6],
}

impl Default for QuadDisturbance {
    /// The defaults of `[quad_disturbance]` (the planar (8) carried over axis by axis), on.
    fn default() -> Self {
        Self { enabled: true, drag: true, f: common::quad::QuadDisturbanceConfig::default().axes() }
    }
}

impl QuadDisturbance {
    /// The config's: `[quad_disturbance]`, switched by `disturbance.enabled` and `disturbance.drag`.
    pub fn of_config(cfg: &common::Config) -> Self {
        Self { enabled: cfg.disturbance.enabled, drag: cfg.disturbance.drag, f: cfg.quad_disturbance.axes() }
    }
}

/// What the rotors did over one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Applied {
    /// The speeds the rotors were commanded, limited to [Ω_min, Ω_max] (rad/s).
    pub omega_cmd: [f64; 4],
    /// The rotors' own speeds at the start of the step, which give `wrench` (the commanded ones
    /// without a motor lag).
    pub omega: [f64; 4],
    /// The wrench (F, Mx, My, Mz) at the start of the step.
    pub wrench: [f64; 4],
    /// Whether any command was outside [Ω_min, Ω_max].
    pub saturated: bool,
}

/// The simulated quadrotor: truth state, rotor speeds, disturbances and its sensor.
#[derive(Debug, Clone)]
pub struct Quad {
    params: QuadParams,
    geometry: Geometry,
    disturbance: QuadDisturbance,
    state: QuadState,
    omega: [f64; 4],
    sensor: noise::QuadNoise,
    touchdowns: Touchdowns,
}

/// What the ground saw: how often the body came down on it from the air, and how fast.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Touchdowns {
    /// Times it came down from the air (the start on the ground is none).
    pub count: u64,
    /// The fastest of them: its downward speed just before it (m/s).
    pub fastest: f64,
    /// The last one's downward speed (m/s).
    pub last: f64,
    /// Whether it rests on the ground now.
    pub on_ground: bool,
}

impl Quad {
    /// A quad at rest at the origin, rotors stopped; refuses parameters out of range.
    pub fn new(
        params: QuadParams,
        disturbance: QuadDisturbance,
        noise: &NoiseConfig,
        seed: u64,
    ) -> Result<Self, ConfigError> {
        Self::with_sensor(params, disturbance, noise, &common::quad::QuadSensorConfig::default(), seed)
    }

    /// [`Quad::new`] with `[quad_sensor]`'s variance per component (absent: `[noise]`'s).
    pub fn with_sensor(
        params: QuadParams,
        disturbance: QuadDisturbance,
        noise: &NoiseConfig,
        sensor: &common::quad::QuadSensorConfig,
        seed: u64,
    ) -> Result<Self, ConfigError> {
        params.validate()?;
        let geometry = Geometry::new(&params)?;
        Ok(Self {
            params,
            geometry,
            disturbance,
            state: QuadState::default(),
            omega: [0.0; 4],
            sensor: noise::QuadNoise::per_component(noise, sensor, seed),
            touchdowns: Touchdowns::default(),
        })
    }

    /// The quad a config flies: its `[quad]`, `[quad_disturbance]` switched by
    /// `disturbance.enabled` and `disturbance.drag`, `[quad_sensor]` (with `[noise]`) and
    /// `sim.seed`; on `[quad_trajectory]`
    /// at t = 0 (its position and velocity), level, ψ = 0, rotors at hover. The start of
    /// `quadstep fly --vehicle quad` and of the ESC bridge's simulated quad.
    pub fn of_config(cfg: &common::Config) -> Result<Self, ConfigError> {
        let d = QuadDisturbance::of_config(cfg);
        let mut quad = Self::with_sensor(cfg.quad, d, &cfg.noise, &cfg.quad_sensor, cfg.sim.seed)?;
        let r0 = cfg.quad_trajectory.trajectory().at(0.0);
        let start = QuadState { p: r0.p.map(|a| a.p), v: r0.p.map(|a| a.d1), ..QuadState::default() };
        quad.set(start, [cfg.quad.hover_speed(); 4]);
        Ok(quad)
    }

    /// Its parameters.
    pub fn params(&self) -> &QuadParams {
        &self.params
    }

    /// Its rotors and wrench map.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// The true state.
    pub fn state(&self) -> &QuadState {
        &self.state
    }

    /// The rotors' speeds now (rad/s).
    pub fn rotor_speeds(&self) -> [f64; 4] {
        self.omega
    }

    /// Puts the body in `s` with the rotors at `omega` (a test's or a scenario's start).
    pub fn set(&mut self, s: QuadState, omega: [f64; 4]) {
        self.state = s;
        self.omega = omega;
        self.touchdowns.on_ground = self.params.ground && s.p[2] <= 0.0;
    }

    /// What the ground saw so far (all zero without `quad.ground`).
    pub fn touchdowns(&self) -> Touchdowns {
        self.touchdowns
    }

    /// One measurement of the current state: truth plus a fresh noise draw.
    pub fn sample(&mut self) -> QuadState {
        self.sensor.measure(&self.state)
    }

    /// Integrates one RK4 step of `h` from time `t` with the rotors commanded to `cmd`.
    pub fn step_rotors(&mut self, t: f64, h: f64, cmd: [f64; 4]) -> Applied {
        self.step(t, h, cmd, None)
    }

    /// [`Self::step_rotors`] with a scenario's faults over the step: rotor i gives only
    /// `share[i]` of its thrust and drag torque, and `gust` (N, world) pushes the body.
    pub fn step_rotors_with(&mut self, t: f64, h: f64, cmd: [f64; 4], share: [f64; 4], gust: [f64; 3]) -> Applied {
        self.step(t, h, cmd, Some(&dynamics::Effects { share, gust }))
    }

    #[inline]
    fn step(&mut self, t: f64, h: f64, cmd: [f64; 4], e: Option<&dynamics::Effects>) -> Applied {
        let (lo, hi) = (self.params.omega_min, self.params.omega_max);
        let saturated = cmd.iter().any(|&c| !(c >= lo && c <= hi));
        let omega_cmd = cmd.map(|c| if c.is_nan() { lo } else { c.clamp(lo, hi) });
        if self.params.tau_motor == 0.0 {
            self.omega = omega_cmd;
        }
        let omega_start = self.omega;
        let before = self.state;
        let wrench = match e {
            None => self.geometry.wrench(&self.omega),
            Some(e) => self.geometry.wrench_shared(&self.omega, &e.share),
        };
        let (s, w) = dynamics::rk4_step(
            &self.params,
            &self.geometry,
            &self.disturbance,
            t,
            h,
            &self.state,
            &self.omega,
            &omega_cmd,
            e,
        );
        self.state = s;
        self.omega = w;
        if self.params.ground {
            self.ground(before);
        }
        Applied { omega_cmd, omega: omega_start, wrench, saturated }
    }

    /// The ground's contact after a step from `before` (see the module's account).
    #[inline]
    fn ground(&mut self, before: QuadState) {
        let s = &mut self.state;
        if s.p[2] >= 0.0 {
            self.touchdowns.on_ground = false;
            return;
        }
        if !self.touchdowns.on_ground {
            let down = (-s.v[2]).max(0.0);
            let t = &mut self.touchdowns;
            (t.count, t.last, t.fastest, t.on_ground) = (t.count + 1, down, t.fastest.max(down), true);
        }
        let [w, x, y, z] = s.q;
        let psi = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        let (sh, ch) = (0.5 * psi).sin_cos();
        *s = QuadState { p: [before.p[0], before.p[1], 0.0], v: [0.0; 3], q: [ch, 0.0, 0.0, sh], w: [0.0; 3] };
    }
}

#[cfg(test)]
mod tests;
