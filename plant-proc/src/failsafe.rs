//! The plant's fallback when commands stop: what a flight controller does on
//! its own when the companion computer goes quiet.

use common::config::{FailsafeConfig, FailsafePolicy, PlantParams};
use common::{Actuator, State};

/// Levelling gain of the `descend` law: θ̈ = −K_P θ − K_D θ̇ (poles −20, −20: critically damped,
/// stiff enough that the worst f_θ of Section 4 tilts it by at most ~2°).
const K_P: f64 = 400.0;
/// Damping gain of the levelling law.
const K_D: f64 = 40.0;
/// Vertical-speed gain of the descent law (1/s).
const K_V: f64 = 4.0;

/// Failsafe state: whether the descent has touched down (then the rotors stay idle).
#[derive(Debug, Clone, PartialEq)]
pub struct Failsafe {
    cfg: FailsafeConfig,
    landed: bool,
}

impl Failsafe {
    /// From the config.
    pub fn new(cfg: &FailsafeConfig) -> Self {
        Self { cfg: cfg.clone(), landed: false }
    }

    /// Called when failsafe is entered: a new episode starts airborne.
    pub fn enter(&mut self) {
        self.landed = false;
    }

    /// Rotor speeds under the policy, from the plant's own measurement `y` and the last valid command.
    #[inline]
    pub fn rotors(&mut self, y: &State, held: (f64, f64), p: &PlantParams, act: &Actuator) -> (f64, f64) {
        match self.cfg.policy {
            FailsafePolicy::Hold => held,
            FailsafePolicy::Idle => (act.omega_min, act.omega_min),
            FailsafePolicy::Descend => {
                if self.landed || y.z <= 0.0 {
                    self.landed = true;
                    return (act.omega_min, act.omega_min);
                }
                let c = y.theta.cos().max(0.5);
                let f = p.m * (p.g + K_V * (-self.cfg.descent_rate - y.zdot)) / c;
                let m = p.j * (-K_P * y.theta - K_D * y.thetadot);
                let a = act.allocate(f, m);
                (a.omega1, a.omega2)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Plant;
    use common::Config;

    #[test]
    fn descend_levels_descends_and_idles_on_touchdown() {
        let mut cfg = Config::default();
        cfg.noise.enabled = false;
        let mut plant = Plant::new(&cfg);
        plant.set_state(State { x: 1.0, z: 1.0, theta: 0.3, xdot: 0.5, zdot: 0.2, thetadot: 1.0 });
        let act = *plant.actuator();
        let mut fs = Failsafe::new(&cfg.failsafe);
        fs.enter();
        let mut touched = None;
        for k in 0..6000 {
            let y = plant.sample();
            let (w1, w2) = fs.rotors(&y, (0.0, 0.0), &cfg.plant, &act);
            assert!(act.speed_in_range(w1) && act.speed_in_range(w2));
            if k == 1000 {
                let s = plant.state();
                assert!(s.theta.abs() < 0.06, "levelled: {s:?}");
                assert!((s.zdot + 0.5).abs() < 0.15, "descending at the set rate: {s:?}");
            }
            if touched.is_none() && fs.landed {
                touched = Some(k);
                assert_eq!((w1, w2), (act.omega_min, act.omega_min));
            }
            plant.step_rotors(k as f64 * 1e-3, 1e-3, w1, w2);
            assert!(plant.state().is_finite());
        }
        assert!(touched.is_some_and(|k| k > 1500 && k < 4000), "touchdown at {touched:?}");
    }
}
