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

/// The quad's failsafe: the same policies; `descend` levels the body (a PD on roll and pitch,
/// yaw rate to 0) and sinks at `failsafe.descent_rate`, then idles on touchdown (z ≤ 0).
#[derive(Debug, Clone, PartialEq)]
pub struct QuadFailsafe {
    cfg: FailsafeConfig,
    landed: bool,
}

impl QuadFailsafe {
    /// A failsafe with the config's policy.
    pub fn new(cfg: &FailsafeConfig) -> Self {
        Self { cfg: cfg.clone(), landed: false }
    }

    /// The failsafe starts.
    pub fn enter(&mut self) {
        self.landed = false;
    }

    /// The rotor speeds for reading `y`, given the speeds held from the last valid command.
    #[inline]
    pub fn rotors(
        &mut self,
        y: &common::wire::QuadState,
        held: [f64; 4],
        p: &common::quad::QuadParams,
        g: &common::quad::Geometry,
    ) -> [f64; 4] {
        let idle = [p.omega_min; 4];
        match self.cfg.policy {
            FailsafePolicy::Hold => held,
            FailsafePolicy::Idle => idle,
            FailsafePolicy::Descend => {
                if self.landed || y.p[2] <= 0.0 {
                    self.landed = true;
                    return idle;
                }
                let [roll, pitch, _] = y.euler();
                let tilt = (roll.cos() * pitch.cos()).max(0.5);
                let f = p.m * (p.g + K_V * (-self.cfg.descent_rate - y.v[2])) / tilt;
                let wrench = [
                    f,
                    p.j[0] * (-K_P * roll - K_D * y.w[0]),
                    p.j[1] * (-K_P * pitch - K_D * y.w[1]),
                    p.j[2] * (-K_D * y.w[2]),
                ];
                let (lo, hi) = (p.omega_min * p.omega_min, p.omega_max * p.omega_max);
                g.mix.map(|row| {
                    let w2 = row[0] * wrench[0] + row[1] * wrench[1] + row[2] * wrench[2] + row[3] * wrench[3];
                    if w2.is_nan() {
                        p.omega_min
                    } else {
                        w2.clamp(lo, hi).sqrt()
                    }
                })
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

    #[test]
    fn the_quads_descend_levels_sinks_and_idles_on_touchdown() {
        use common::quad::{Geometry, QuadParams};
        use vehicles::quad::{Quad, QuadDisturbance, QuadState};
        let cfg = Config::default();
        let p = QuadParams::default();
        let g = Geometry::new(&p).unwrap();
        let noise = common::config::NoiseConfig { enabled: false, ..Default::default() };
        let mut quad = Quad::new(p, QuadDisturbance { enabled: false, ..Default::default() }, &noise, 1).unwrap();
        // Tilted 0.3 rad in roll, spinning, climbing at 1 m from the ground.
        let (s, c) = (0.15f64.sin(), 0.15f64.cos());
        quad.set(
            QuadState { p: [0.0, 0.0, 1.0], v: [0.0, 0.0, 0.3], q: [c, s, 0.0, 0.0], w: [1.0, -0.5, 0.4] },
            [0.0; 4],
        );
        let mut fs = QuadFailsafe::new(&cfg.failsafe);
        fs.enter();
        let mut touched = None;
        for k in 0..8000 {
            let y = quad.sample();
            let w = fs.rotors(&y, [0.0; 4], &p, &g);
            assert!(w.iter().all(|&w| w >= p.omega_min && w <= p.omega_max), "{w:?}");
            quad.step_rotors(k as f64 * 1e-3, 1e-3, w);
            if k == 1500 {
                let st = quad.state();
                let [roll, pitch, _] = st.euler();
                assert!(roll.abs() < 0.05 && pitch.abs() < 0.05, "levelled: {st:?}");
                assert!((st.v[2] + 0.5).abs() < 0.15, "sinking at the set rate: {st:?}");
            }
            if touched.is_none() && fs.landed {
                touched = Some(k);
            }
        }
        let k = touched.expect("touched down");
        assert!((1500..4500).contains(&k), "touchdown at tick {k}");
    }
}
