//! The 3-DoF model (9)–(11) with the disturbances (8), and RK4.

use common::config::{DisturbanceConfig, PlantParams};
use common::{State, Wrench};

/// Disturbances (d_x, d_z, d_θ) of (8) at time t and state s.
#[inline]
pub fn disturbance(p: &PlantParams, d: &DisturbanceConfig, t: f64, s: &State) -> (f64, f64, f64) {
    with_drag(p, d.drag, forcing(d, t), s)
}

/// f(t) plus the viscous drag −C_d·(velocity) of (8) when `drag` is on.
#[inline]
fn with_drag(p: &PlantParams, drag: bool, f: (f64, f64, f64), s: &State) -> (f64, f64, f64) {
    let (mut dx, mut dz, mut dth) = f;
    if drag {
        dx -= p.c_dx * s.xdot;
        dz -= p.c_dz * s.zdot;
        dth -= p.c_dtheta * s.thetadot;
    }
    (dx, dz, dth)
}

/// The time-varying part f(t) of (8) per axis (zero when disabled).
#[inline]
pub fn forcing(d: &DisturbanceConfig, t: f64) -> (f64, f64, f64) {
    if d.enabled {
        (d.fx[0].at(t) + d.fx[1].at(t), d.fz[0].at(t) + d.fz[1].at(t), d.ftheta[0].at(t) + d.ftheta[1].at(t))
    } else {
        (0.0, 0.0, 0.0)
    }
}

/// Time derivative of the state by (9)–(11) under the wrench (F, M).
#[inline]
pub fn derivative(p: &PlantParams, d: &DisturbanceConfig, t: f64, s: &State, w: Wrench) -> State {
    derivative_with(p, d.drag, forcing(d, t), s, w)
}

/// (9)–(11) with f(t) already evaluated: RK4's two mid-point stages share one f(t + h/2).
#[inline]
fn derivative_with(p: &PlantParams, drag: bool, f: (f64, f64, f64), s: &State, w: Wrench) -> State {
    let (dx, dz, dth) = with_drag(p, drag, f, s);
    let (sn, cs) = s.theta.sin_cos();
    State {
        x: s.xdot,
        z: s.zdot,
        theta: s.thetadot,
        xdot: (w.f * sn + dx) / p.m,             // (9)
        zdot: (w.f * cs - p.m * p.g + dz) / p.m, // (10)
        thetadot: (w.m + dth) / p.j,             // (11)
    }
}

#[inline]
fn axpy(s: &State, k: &State, a: f64) -> State {
    State {
        x: s.x + a * k.x,
        z: s.z + a * k.z,
        theta: s.theta + a * k.theta,
        xdot: s.xdot + a * k.xdot,
        zdot: s.zdot + a * k.zdot,
        thetadot: s.thetadot + a * k.thetadot,
    }
}

/// One classical RK4 step of `h` from (t, s), the wrench held, f evaluated at t, t+h/2, t+h.
#[inline]
pub fn rk4_step(p: &PlantParams, d: &DisturbanceConfig, t: f64, h: f64, s: &State, w: Wrench) -> State {
    let (f0, f_mid, f1) = (forcing(d, t), forcing(d, t + 0.5 * h), forcing(d, t + h));
    let k1 = derivative_with(p, d.drag, f0, s, w);
    let k2 = derivative_with(p, d.drag, f_mid, &axpy(s, &k1, 0.5 * h), w);
    let k3 = derivative_with(p, d.drag, f_mid, &axpy(s, &k2, 0.5 * h), w);
    let k4 = derivative_with(p, d.drag, f1, &axpy(s, &k3, h), w);
    let c = h / 6.0;
    State {
        x: s.x + c * (k1.x + 2.0 * k2.x + 2.0 * k3.x + k4.x),
        z: s.z + c * (k1.z + 2.0 * k2.z + 2.0 * k3.z + k4.z),
        theta: s.theta + c * (k1.theta + 2.0 * k2.theta + 2.0 * k3.theta + k4.theta),
        xdot: s.xdot + c * (k1.xdot + 2.0 * k2.xdot + 2.0 * k3.xdot + k4.xdot),
        zdot: s.zdot + c * (k1.zdot + 2.0 * k2.zdot + 2.0 * k3.zdot + k4.zdot),
        thetadot: s.thetadot + c * (k1.thetadot + 2.0 * k2.thetadot + 2.0 * k3.thetadot + k4.thetadot),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::Config;

    #[test]
    fn hover_thrust_holds_altitude() {
        let c = Config::default();
        let mut d = c.disturbance.clone();
        d.enabled = false;
        let w = Wrench { f: c.plant.m * c.plant.g, m: 0.0 };
        let mut s = State::default();
        for k in 0..1000 {
            s = rk4_step(&c.plant, &d, k as f64 * 1e-3, 1e-3, &s, w);
        }
        assert!(s.z.abs() < 1e-12 && s.x.abs() < 1e-12, "{s:?}");
    }

    #[test]
    fn rk4_is_fourth_order_against_a_closed_form() {
        // Constant torque, no disturbance: θ(t) = M t²/(2J) exactly; x, z follow.
        let c = Config::default();
        let mut d = c.disturbance.clone();
        d.enabled = false;
        d.drag = false;
        let w = Wrench { f: 0.0, m: 1e-4 };
        let mut s = State::default();
        let h = 1e-3;
        for k in 0..500 {
            s = rk4_step(&c.plant, &d, k as f64 * h, h, &s, w);
        }
        let t = 0.5;
        let exact = 1e-4 * t * t / (2.0 * c.plant.j);
        assert!((s.theta - exact).abs() < 1e-12, "{} vs {exact}", s.theta);
        // Free fall in z under F = 0: z = −g t²/2.
        assert!((s.z + c.plant.g * t * t / 2.0).abs() < 1e-12);
    }

    #[test]
    fn disturbance_peaks_match_section_4() {
        // The default f(t) hits the paper's max|f| over 10 s (Figure 3a).
        let c = Config::default();
        let mut d = c.disturbance.clone();
        d.drag = false;
        let s = State::default();
        let (mut mx, mut mz, mut mt) = (0.0f64, 0.0f64, 0.0f64);
        for k in 0..=100_000 {
            let (a, b, e) = disturbance(&c.plant, &d, k as f64 * 1e-4, &s);
            mx = mx.max(a.abs());
            mz = mz.max(b.abs());
            mt = mt.max(e.abs());
        }
        assert!(
            (mx - 0.2243).abs() < 1e-3 && (mz - 0.2612).abs() < 1e-3 && (mt - 0.049).abs() < 1e-3,
            "{mx} {mz} {mt}"
        );
    }
}
