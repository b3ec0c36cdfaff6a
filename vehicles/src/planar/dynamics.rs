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

/// One classical RK4 step of `h` from (t, s), the wrench held, f evaluated at t, t+h/2, t+h
/// (18 `sin`: the reference for [`Forcing`], which the plant steps with).
#[inline]
pub fn rk4_step(p: &PlantParams, d: &DisturbanceConfig, t: f64, h: f64, s: &State, w: Wrench) -> State {
    rk4_step_with(p, d.drag, [forcing(d, t), forcing(d, t + 0.5 * h), forcing(d, t + h)], h, s, w)
}

/// Adds a constant `g` = [f_x, f_z, f_θ] (a gust) to f at the three instants of a step.
#[inline]
fn plus(f: [(f64, f64, f64); 3], g: [f64; 3]) -> [(f64, f64, f64); 3] {
    f.map(|(x, z, th)| (x + g[0], z + g[1], th + g[2]))
}

/// [`rk4_step`] with a constant extra force and torque `gust` over the step, added to f(t) of (8).
#[inline]
pub fn rk4_step_with_extra(
    p: &PlantParams,
    d: &DisturbanceConfig,
    t: f64,
    h: f64,
    s: &State,
    w: Wrench,
    gust: [f64; 3],
) -> State {
    let f = [forcing(d, t), forcing(d, t + 0.5 * h), forcing(d, t + h)];
    rk4_step_with(p, d.drag, plus(f, gust), h, s, w)
}

/// One sinusoid a·sin(w·t + p) of f(t) with the rotations by w·h/2 and w·h of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Term {
    a: f64,
    w: f64,
    p: f64,
    /// sin, cos of w·h/2.
    half: (f64, f64),
    /// sin, cos of w·h.
    full: (f64, f64),
}

impl Term {
    /// a·sin at t, t+h/2, t+h from one `sin_cos` at t and angle addition:
    /// sin(θ + δ) = sin θ cos δ + cos θ sin δ.
    #[inline]
    fn at3(&self, t: f64) -> [f64; 3] {
        let (s, c) = (self.w * t + self.p).sin_cos();
        let rot = |(sd, cd): (f64, f64)| self.a * (s * cd + c * sd);
        [self.a * s, rot(self.half), rot(self.full)]
    }
}

/// f(t) of (8) at the three instants one RK4 step of `h` needs (t, t+h/2, t+h), with one
/// `sin_cos` per sinusoid instead of three `sin` (the sinusoids were 59 % of a tick); within
/// 1e-12 of [`forcing`] for t up to 1000 s (tested).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Forcing {
    enabled: bool,
    drag: bool,
    h: f64,
    /// x, z, θ: two sinusoids each.
    terms: [[Term; 2]; 3],
}

impl Forcing {
    /// The forcing of `d` for steps of `h`.
    pub fn new(d: &DisturbanceConfig, h: f64) -> Self {
        let term = |s: &common::config::Sinusoid| Term {
            a: s.a,
            w: s.w,
            p: s.p,
            half: (0.5 * s.w * h).sin_cos(),
            full: (s.w * h).sin_cos(),
        };
        let axis = |a: &[common::config::Sinusoid; 2]| [term(&a[0]), term(&a[1])];
        Self { enabled: d.enabled, drag: d.drag, h, terms: [axis(&d.fx), axis(&d.fz), axis(&d.ftheta)] }
    }

    /// The step length these rotations are for.
    pub fn h(&self) -> f64 {
        self.h
    }

    /// f at t, t+h/2, t+h, per axis.
    #[inline]
    pub fn step_values(&self, t: f64) -> [(f64, f64, f64); 3] {
        if !self.enabled {
            return [(0.0, 0.0, 0.0); 3];
        }
        let sum = |ax: &[Term; 2]| {
            let (a, b) = (ax[0].at3(t), ax[1].at3(t));
            [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
        };
        let (x, z, th) = (sum(&self.terms[0]), sum(&self.terms[1]), sum(&self.terms[2]));
        [(x[0], z[0], th[0]), (x[1], z[1], th[1]), (x[2], z[2], th[2])]
    }

    /// One RK4 step of [`Forcing::h`] from (t, s), the wrench held.
    #[inline]
    pub fn rk4_step(&self, p: &PlantParams, t: f64, s: &State, w: Wrench) -> State {
        rk4_step_with(p, self.drag, self.step_values(t), self.h, s, w)
    }

    /// [`Forcing::rk4_step`] with a constant extra force and torque `gust` added to f(t).
    #[inline]
    pub fn rk4_step_with_extra(&self, p: &PlantParams, t: f64, s: &State, w: Wrench, gust: [f64; 3]) -> State {
        rk4_step_with(p, self.drag, plus(self.step_values(t), gust), self.h, s, w)
    }
}

/// One RK4 step with f already evaluated at t, t+h/2, t+h.
#[inline]
fn rk4_step_with(p: &PlantParams, drag: bool, f: [(f64, f64, f64); 3], h: f64, s: &State, w: Wrench) -> State {
    let [f0, f_mid, f1] = f;
    let k1 = derivative_with(p, drag, f0, s, w);
    let k2 = derivative_with(p, drag, f_mid, &axpy(s, &k1, 0.5 * h), w);
    let k3 = derivative_with(p, drag, f_mid, &axpy(s, &k2, 0.5 * h), w);
    let k4 = derivative_with(p, drag, f1, &axpy(s, &k3, h), w);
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
    fn forcing_by_angle_addition_is_within_1e12_of_the_sines_for_1000_s() {
        let c = Config::default();
        let h = 1e-3;
        let f = Forcing::new(&c.disturbance, h);
        let mut worst = 0.0f64;
        for k in (0..1_000_000u64).step_by(997) {
            let t = k as f64 * h;
            let got = f.step_values(t);
            for (i, at) in [t, t + 0.5 * h, t + h].into_iter().enumerate() {
                let want = forcing(&c.disturbance, at);
                let e = [(got[i].0 - want.0).abs(), (got[i].1 - want.1).abs(), (got[i].2 - want.2).abs()];
                worst = worst.max(e[0]).max(e[1]).max(e[2]);
            }
        }
        assert!(worst < 1e-12, "{worst:e}");
        assert!(worst > 0.0 || c.disturbance.fx[0].a == 0.0, "the comparison compared something");
        // And the step: 10 s of hover thrust with the disturbances, both ways.
        let w = Wrench { f: c.plant.m * c.plant.g, m: 0.0 };
        let (mut a, mut b) = (State::default(), State::default());
        for k in 0..10_000 {
            let t = k as f64 * h;
            a = rk4_step(&c.plant, &c.disturbance, t, h, &a, w);
            b = f.rk4_step(&c.plant, t, &b, w);
        }
        for (x, y) in
            [(a.x, b.x), (a.z, b.z), (a.theta, b.theta), (a.xdot, b.xdot), (a.zdot, b.zdot), (a.thetadot, b.thetadot)]
        {
            assert!((x - y).abs() < 1e-12, "{x} vs {y}");
        }
        let off = Forcing::new(&DisturbanceConfig { enabled: false, ..c.disturbance.clone() }, h);
        assert_eq!(off.step_values(1.0), [(0.0, 0.0, 0.0); 3]);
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
