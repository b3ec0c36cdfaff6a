//! The planar quadrotor's state vector, used for both the truth and a measurement.

use serde::{Deserialize, Serialize};

/// Position, attitude and their rates of the 3-DoF model (9)–(11).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct State {
    /// x (m).
    pub x: f64,
    /// z (m), up.
    pub z: f64,
    /// θ (rad).
    pub theta: f64,
    /// ẋ (m/s).
    pub xdot: f64,
    /// ż (m/s).
    pub zdot: f64,
    /// θ̇ (rad/s).
    pub thetadot: f64,
}

impl State {
    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        [self.x, self.z, self.theta, self.xdot, self.zdot, self.thetadot].iter().all(|v| v.is_finite())
    }

    /// This reading with each NaN component (a sensor dropout: no reading) taken from `last`, the
    /// last reading that had it (0 before the first); `last` is updated with the rest.
    #[inline]
    pub fn or_last(self, last: &mut State) -> State {
        let keep = |v: f64, l: &mut f64| {
            if v.is_nan() {
                *l
            } else {
                *l = v;
                v
            }
        };
        State {
            x: keep(self.x, &mut last.x),
            z: keep(self.z, &mut last.z),
            theta: keep(self.theta, &mut last.theta),
            xdot: keep(self.xdot, &mut last.xdot),
            zdot: keep(self.zdot, &mut last.zdot),
            thetadot: keep(self.thetadot, &mut last.thetadot),
        }
    }
}
