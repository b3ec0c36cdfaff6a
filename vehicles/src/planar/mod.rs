//! The simulated planar quadrotor of the paper, as a plain library, so that the in-process
//! simulation, the benchmarks, the plant process and the ESC bridge's simulated source all run
//! the very same code:
//! - [`dynamics`]: the 3-DoF model (9)–(11) with the disturbances (8), and one RK4 step with the
//!   control held over the step (zero-order hold, as the ESCs hold a speed until the next
//!   command) and f(t) evaluated at the RK4 sub-steps;
//! - [`noise`]: the Gaussian sensor noise from a seeded portable RNG (ChaCha8 + the ziggurat
//!   normal of `rand_distr`), so one seed gives the same noise on every machine.
//!
//! [`Plant`] ties them together: `sample` (truth + noise) then `step`.

pub mod dynamics;
pub mod noise;

use common::config::{Config, DisturbanceConfig, PlantParams};
use common::{Actuator, State, Wrench};

/// The simulated quadrotor: truth state, disturbances and its sensor.
#[derive(Debug, Clone)]
pub struct Plant {
    params: PlantParams,
    disturbance: DisturbanceConfig,
    actuator: Actuator,
    state: State,
    sensor: noise::SensorNoise,
    /// f(t) of (8) for steps of `sim.h` (one `sin_cos` per sinusoid a step).
    forcing: dynamics::Forcing,
}

impl Plant {
    /// A plant at rest at the origin, with the config's parameters and noise seed.
    pub fn new(cfg: &Config) -> Self {
        Self {
            params: cfg.plant.clone(),
            disturbance: cfg.disturbance.clone(),
            actuator: Actuator::new(&cfg.plant),
            state: State::default(),
            sensor: noise::SensorNoise::new(&cfg.noise, cfg.sim.seed),
            forcing: dynamics::Forcing::new(&cfg.disturbance, cfg.sim.h),
        }
    }

    /// The true state.
    pub fn state(&self) -> &State {
        &self.state
    }

    /// The actuator model (allocation and limits).
    pub fn actuator(&self) -> &Actuator {
        &self.actuator
    }

    /// One measurement of the current state: truth plus a fresh noise draw.
    pub fn sample(&mut self) -> State {
        self.sensor.measure(&self.state)
    }

    /// Integrates one RK4 step of `h` from time `t` with `wrench` held over the step.
    pub fn step(&mut self, t: f64, h: f64, wrench: Wrench) {
        self.state = if h == self.forcing.h() {
            self.forcing.rk4_step(&self.params, t, &self.state, wrench)
        } else {
            dynamics::rk4_step(&self.params, &self.disturbance, t, h, &self.state, wrench)
        };
    }

    /// [`Plant::step`] with an extra constant [f_x, f_z, f_θ] over the step added to the
    /// disturbances (8) (a scenario's gust).
    pub fn step_with_gust(&mut self, t: f64, h: f64, wrench: Wrench, gust: [f64; 3]) {
        self.state = if h == self.forcing.h() {
            self.forcing.rk4_step_with_extra(&self.params, t, &self.state, wrench, gust)
        } else {
            dynamics::rk4_step_with_extra(&self.params, &self.disturbance, t, h, &self.state, wrench, gust)
        };
    }

    /// Integrates one step with the rotor speeds held, returning the applied wrench (2).
    pub fn step_rotors(&mut self, t: f64, h: f64, omega1: f64, omega2: f64) -> Wrench {
        let w = self.actuator.wrench(omega1, omega2);
        self.step(t, h, w);
        w
    }

    /// Replaces the true state (tests and fault scenarios).
    pub fn set_state(&mut self, s: State) {
        self.state = s;
    }
}
