//! The quadrotor's equations of motion (see the module above) and one RK4 step.

use super::{Geometry, QuadDisturbance, QuadParams, QuadState};

/// The state and the rotor speeds as one vector for RK4: p, v, q, ω, Ω.
#[derive(Debug, Clone, Copy, PartialEq)]
struct X {
    s: QuadState,
    omega: [f64; 4],
}

/// f(t) of the disturbances at time t: world forces x, y, z then body torques x, y, z.
#[inline]
pub fn forcing(d: &QuadDisturbance, t: f64) -> [f64; 6] {
    if d.enabled {
        d.f.map(|pair| pair[0].at(t) + pair[1].at(t))
    } else {
        [0.0; 6]
    }
}

/// The body's z axis in the world: the third column of R(q).
#[inline]
pub fn body_z(q: &[f64; 4]) -> [f64; 3] {
    let [w, x, y, z] = *q;
    [2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)]
}

/// q̇ = ½·q ⊗ (0, ω), ω in the body frame.
#[inline]
pub fn quat_rate(q: &[f64; 4], w: &[f64; 3]) -> [f64; 4] {
    let [qw, qx, qy, qz] = *q;
    let [p, r_, s] = *w;
    [
        -0.5 * (qx * p + qy * r_ + qz * s),
        0.5 * (qw * p + qy * s - qz * r_),
        0.5 * (qw * r_ + qz * p - qx * s),
        0.5 * (qw * s + qx * r_ - qy * p),
    ]
}

/// The time derivative of the body's state with rotor speeds `omega`, f(t) = `f`, the drag when
/// `drag`, and each rotor giving only `share[i]` of its thrust and of its drag torque (a damaged
/// or stopped rotor: a scenario's `rotor_loss`, `rotor_stop`; `None`: every rotor whole); returns
/// ṡ (ṗ, v̇, q̇, ω̇).
#[inline]
pub fn derivative(
    p: &QuadParams,
    g: &Geometry,
    drag: bool,
    f: &[f64; 6],
    s: &QuadState,
    omega: &[f64; 4],
    share: Option<&[f64; 4]>,
) -> QuadState {
    let [ft, mx, my, mz] = match share {
        None => g.wrench(omega),
        Some(k) => g.wrench_shared(omega, k),
    };
    let b3 = body_z(&s.q);
    let cd = if drag { p.c_d } else { [0.0; 3] };
    let cr = if drag { p.c_rot } else { [0.0; 3] };
    let mut dv = [0.0; 3];
    for i in 0..3 {
        dv[i] = (ft * b3[i] - cd[i] * s.v[i] + f[i]) / p.m;
    }
    dv[2] -= p.g;
    let [jx, jy, jz] = p.j;
    let [wx, wy, wz] = s.w;
    // J·ω̇ = τ − ω × (J·ω) − C_rot ⊙ ω + τ_f
    let gyro = [(jz - jy) * wy * wz, (jx - jz) * wz * wx, (jy - jx) * wx * wy];
    let dw = [
        (mx - gyro[0] - cr[0] * wx + f[3]) / jx,
        (my - gyro[1] - cr[1] * wy + f[4]) / jy,
        (mz - gyro[2] - cr[2] * wz + f[5]) / jz,
    ];
    QuadState { p: s.v, v: dv, q: quat_rate(&s.q, &s.w), w: dw }
}

/// What a scenario adds to a step: each rotor's share of its thrust, and a world force (N).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Effects {
    /// Share of each rotor's thrust and drag torque (1: all).
    pub share: [f64; 4],
    /// Extra world force (N), held over the step.
    pub gust: [f64; 3],
}

#[inline]
fn rates(p: &QuadParams, g: &Geometry, drag: bool, f: &[f64; 6], x: &X, cmd: &[f64; 4], e: Option<&Effects>) -> X {
    let s = match e {
        None => derivative(p, g, drag, f, &x.s, &x.omega, None),
        Some(e) => {
            let mut f = *f;
            for (fi, g) in f.iter_mut().zip(e.gust) {
                *fi += g;
            }
            derivative(p, g, drag, &f, &x.s, &x.omega, Some(&e.share))
        }
    };
    let omega = if p.tau_motor > 0.0 { [0, 1, 2, 3].map(|i| (cmd[i] - x.omega[i]) / p.tau_motor) } else { [0.0; 4] };
    X { s, omega }
}

#[inline]
fn axpy(x: &X, k: &X, a: f64) -> X {
    let v3 = |u: [f64; 3], d: [f64; 3]| [u[0] + a * d[0], u[1] + a * d[1], u[2] + a * d[2]];
    let v4 = |u: [f64; 4], d: [f64; 4]| [u[0] + a * d[0], u[1] + a * d[1], u[2] + a * d[2], u[3] + a * d[3]];
    X {
        s: QuadState { p: v3(x.s.p, k.s.p), v: v3(x.s.v, k.s.v), q: v4(x.s.q, k.s.q), w: v3(x.s.w, k.s.w) },
        omega: v4(x.omega, k.omega),
    }
}

/// One classical RK4 step of `h` from (t, s) with the rotors at `omega` and commanded to `cmd`
/// (held, or followed through the motor lag), f(t) at t, t + h/2, t + h, and a scenario's
/// [`Effects`] over the step (`None`: none); the quaternion is renormalised after the step.
/// Returns the state and the rotor speeds at t + h.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn rk4_step(
    p: &QuadParams,
    g: &Geometry,
    d: &QuadDisturbance,
    t: f64,
    h: f64,
    s: &QuadState,
    omega: &[f64; 4],
    cmd: &[f64; 4],
    e: Option<&Effects>,
) -> (QuadState, [f64; 4]) {
    let (f0, fm, f1) = (forcing(d, t), forcing(d, t + 0.5 * h), forcing(d, t + h));
    let x = X { s: *s, omega: *omega };
    let k1 = rates(p, g, d.drag, &f0, &x, cmd, e);
    let k2 = rates(p, g, d.drag, &fm, &axpy(&x, &k1, 0.5 * h), cmd, e);
    let k3 = rates(p, g, d.drag, &fm, &axpy(&x, &k2, 0.5 * h), cmd, e);
    let k4 = rates(p, g, d.drag, &f1, &axpy(&x, &k3, h), cmd, e);
    let mut out = axpy(&x, &k1, h / 6.0);
    out = axpy(&out, &k2, h / 3.0);
    out = axpy(&out, &k3, h / 3.0);
    out = axpy(&out, &k4, h / 6.0);
    let q = out.s.q;
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    out.s.q = q.map(|c| c / n);
    (out.s, out.omega)
}
