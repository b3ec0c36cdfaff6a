//! Proof that the quad is physics, not a plausible animation: equilibria, free fall, the
//! conservation laws of a torque-free rigid body, the Dzhanibekov tumble, the torque of one rotor
//! from the geometry, the planar model (9)–(11) as its x–z slice, a unit quaternion throughout.

use super::dynamics::{derivative, forcing};
use super::*;

const H: f64 = 1e-3;

fn quiet() -> QuadDisturbance {
    QuadDisturbance { enabled: false, drag: false, ..QuadDisturbance::default() }
}

fn quad(p: QuadParams, d: QuadDisturbance) -> Quad {
    Quad::new(p, d, &NoiseConfig { enabled: false, ..NoiseConfig::default() }, 1).unwrap()
}

/// R(q) as a matrix, from the quaternion (the test's own, written from the definition).
fn rot(q: &[f64; 4]) -> [[f64; 3]; 3] {
    let [w, x, y, z] = *q;
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

/// Angular momentum in the world, R·J·ω, and the rotational energy ½·ωᵀJω.
fn momentum_energy(p: &QuadParams, s: &QuadState) -> ([f64; 3], f64) {
    let jw = [p.j[0] * s.w[0], p.j[1] * s.w[1], p.j[2] * s.w[2]];
    let r = rot(&s.q);
    let l = [0, 1, 2].map(|i| r[i][0] * jw[0] + r[i][1] * jw[1] + r[i][2] * jw[2]);
    (l, 0.5 * (s.w[0] * jw[0] + s.w[1] * jw[1] + s.w[2] * jw[2]))
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

#[test]
fn hover_is_an_equilibrium_for_both_layouts() {
    for layout in [Layout::X, Layout::Plus] {
        let p = QuadParams { layout, ..QuadParams::default() };
        // Drag on: at rest it is zero, so hover must hold with it.
        let mut q = quad(p, QuadDisturbance { enabled: false, ..QuadDisturbance::default() });
        let h = p.hover_speed();
        for k in 0..10_000 {
            q.step_rotors(k as f64 * H, H, [h; 4]);
        }
        let s = q.state();
        // The four rotors' torques cancel exactly in floating point (±a·T pairs, ±C_Q·Ω² pairs).
        assert_eq!((s.q, s.w), ([1.0, 0.0, 0.0, 0.0], [0.0; 3]), "{}: the attitude moved", layout.name());
        // Thrust equals the weight to rounding: 10 s of a 1e-15 m/s² residue is far below 1e-9 m.
        assert!(norm(&s.p) < 1e-9 && norm(&s.v) < 1e-9, "{}: drifted to {:?} {:?}", layout.name(), s.p, s.v);
        assert_eq!(s.p[0], 0.0);
        assert_eq!(s.p[1], 0.0);
    }
}

#[test]
fn rotors_off_it_falls_freely() {
    let p = QuadParams::default();
    let mut q = quad(p, quiet());
    q.set(QuadState { v: [1.5, -0.5, 2.0], ..QuadState::default() }, [0.0; 4]);
    for k in 0..3000 {
        q.step_rotors(k as f64 * H, H, [0.0; 4]);
    }
    let t = 3.0;
    let s = q.state();
    // RK4 is exact for a polynomial of degree ≤ 4: only rounding is left.
    let want_p = [1.5 * t, -0.5 * t, 2.0 * t - 0.5 * p.g * t * t];
    let want_v = [1.5, -0.5, 2.0 - p.g * t];
    for i in 0..3 {
        assert!((s.p[i] - want_p[i]).abs() < 1e-9, "p[{i}] {} vs {}", s.p[i], want_p[i]);
        assert!((s.v[i] - want_v[i]).abs() < 1e-9, "v[{i}] {} vs {}", s.v[i], want_v[i]);
    }
    assert_eq!((s.q, s.w), ([1.0, 0.0, 0.0, 0.0], [0.0; 3]));
}

/// 10 s of a torque-free body (rotors off, no drag or disturbance) from `s0`, calling `each` after
/// every step; returns the quad and the worst relative drift of the world momentum and the energy.
fn spin_free(p: QuadParams, s0: QuadState, mut each: impl FnMut(&QuadState)) -> (Quad, f64) {
    let mut q = quad(p, quiet());
    q.set(s0, [0.0; 4]);
    let (l0, e0) = momentum_energy(&p, &s0);
    let mut worst: f64 = 0.0;
    for k in 0..10_000 {
        q.step_rotors(k as f64 * H, H, [0.0; 4]);
        each(q.state());
        let (l, e) = momentum_energy(&p, q.state());
        let dl = norm(&[l[0] - l0[0], l[1] - l0[1], l[2] - l0[2]]) / norm(&l0);
        worst = worst.max(dl).max((e - e0).abs() / e0);
    }
    (q, worst)
}

#[test]
fn a_torque_free_spin_about_a_principal_axis_stays_there_and_conserves_momentum_and_energy() {
    let p = QuadParams { j: [1e-3, 2e-3, 3e-3], ..QuadParams::default() };
    for axis in 0..3 {
        let mut s0 = QuadState::default();
        s0.w[axis] = 7.0;
        let (q, worst) = spin_free(p, s0, |_| {});
        assert!(worst < 1e-9, "axis {axis}: relative drift {worst:e}");
        let s = q.state();
        assert_eq!(s.w, s0.w, "axis {axis}: the spin left its axis");
        // The angle turned is ω·t = 70 rad: the quaternion's half-angle says the same.
        let half = s.q[1 + axis].atan2(s.q[0]);
        let turned = (2.0 * half).rem_euclid(std::f64::consts::TAU);
        let want = 70.0f64.rem_euclid(std::f64::consts::TAU);
        assert!((turned - want).abs() < 1e-9, "axis {axis}: turned {turned}, want {want}");
    }
}

#[test]
fn a_torque_free_spin_off_every_axis_conserves_momentum_and_energy() {
    let p = QuadParams { j: [1e-3, 2e-3, 3e-3], ..QuadParams::default() };
    let (_, worst) = spin_free(p, QuadState { w: [3.0, 1.0, 5.0], ..QuadState::default() }, |_| {});
    // RK4's own error at h = 1 ms with |ω| ≈ 6 rad/s: (|ω|·h)⁵ per step is ~1e-11 over 10 s.
    assert!(worst < 1e-9, "relative drift {worst:e}");
}

#[test]
fn a_spin_about_the_intermediate_axis_tumbles() {
    // Dzhanibekov: J = diag(1, 2, 3)·1e-3, a spin about y nudged by 1e-4 rad/s (1e-5 of the spin)
    // flips over and back.
    let p = QuadParams { j: [1e-3, 2e-3, 3e-3], ..QuadParams::default() };
    let (mut lowest, mut flips, mut last_sign) = (f64::MAX, 0, 1.0);
    let s0 = QuadState { w: [1e-4, 10.0, 1e-4], ..QuadState::default() };
    let (_, worst) = spin_free(p, s0, |s| {
        let w = s.w[1];
        lowest = lowest.min(w);
        if w.signum() != last_sign {
            flips += 1;
            last_sign = w.signum();
        }
    });
    assert!(lowest < -9.0, "ω_y never reversed: lowest {lowest}");
    assert!(flips >= 2, "it flipped {flips} times in 10 s");
    assert!(worst < 1e-9, "while tumbling, relative drift {worst:e}");
    // The same nudge about the major and minor axes stays put (|ω| off-axis stays tiny).
    for (axis, w) in [(0, [10.0, 1e-4, 1e-4]), (2, [1e-4, 1e-4, 10.0])] {
        let (q, _) = spin_free(p, QuadState { w, ..QuadState::default() }, |_| {});
        let s = q.state();
        let off: f64 = (0..3).filter(|&i| i != axis).map(|i| s.w[i].abs()).fold(0.0, f64::max);
        assert!(off < 1e-3 && s.w[axis] > 9.99, "axis {axis}: {:?}", s.w);
    }
}

#[test]
fn one_rotors_thrust_gives_the_torque_and_yaw_the_geometry_predicts() {
    let p = QuadParams::default();
    let g = Geometry::new(&p).unwrap();
    let d = p.l / 2f64.sqrt();
    let (w, t) = (600.0, p.c_t * 600.0 * 600.0);
    let yaw = p.c_q * w * w;
    // Betaflight's Quad X, x forward, y left: a rotor's thrust along body z at r gives r × T;
    // its drag turns the body against its spin (a CW rotor yaws the body CCW, +z).
    // Rotor i at (x, y) with spin s: τ = (y·T, −x·T, −s·C_Q·Ω²), written out per rotor.
    let cases = [
        (0, "rear right, CW", [-d, -d], [-d * t, d * t, yaw]),
        (1, "front right, CCW", [d, -d], [-d * t, -d * t, -yaw]),
        (2, "rear left, CCW", [-d, d], [d * t, d * t, -yaw]),
        (3, "front left, CW", [d, d], [d * t, -d * t, yaw]),
    ];
    for (i, name, [x, y], tau) in cases {
        assert!((g.rotors[i].pos[0] - x).abs() < 1e-15 && (g.rotors[i].pos[1] - y).abs() < 1e-15, "{name}");
        let mut omega = [0.0; 4];
        omega[i] = w;
        let ds = derivative(&p, &g, false, &[0.0; 6], &QuadState::default(), &omega, None);
        for (a, (tau, j)) in tau.iter().zip(p.j).enumerate() {
            let want = tau / j;
            assert!((ds.w[a] - want).abs() <= 1e-12 * want.abs().max(1.0), "{name}: ω̇[{a}] {} vs {want}", ds.w[a]);
        }
        assert!((ds.v[2] - (t / p.m - p.g)).abs() < 1e-12, "{name}: the thrust lifts by T/m");
        // Physically: a rotor on the right (y < 0) rolls the right side up (negative roll about
        // the nose); one in front (x > 0) pitches the nose up (negative about y, which points left).
        assert_eq!(ds.w[0].signum(), y.signum(), "{name}: roll");
        assert_eq!(ds.w[1].signum(), -x.signum(), "{name}: pitch");
        let cw = g.rotors[i].spin < 0.0;
        assert_eq!(ds.w[2] > 0.0, cw, "{name}: yaw against the spin");
    }
    // And the body then turns that way: front right alone rolls right-side up and noses up.
    let mut q = quad(p, quiet());
    for k in 0..50 {
        q.step_rotors(k as f64 * H, H, [0.0, w, 0.0, 0.0]);
    }
    let [roll, pitch, yaw_angle] = q.state().euler();
    assert!(roll < 0.0 && pitch < 0.0 && yaw_angle < 0.0, "roll {roll} pitch {pitch} yaw {yaw_angle}");
}

#[test]
fn the_x_z_slice_is_the_planar_model_9_to_11() {
    // Pitch θ about y tilts the thrust to +x: ẍ = F·sin θ/m (9), z̈ = F·cos θ/m − g (10),
    // θ̈ = M/J (11) with J = Jy, each with the drag of (8).
    let p = QuadParams::default();
    let g = Geometry::new(&p).unwrap();
    let pp = common::config::PlantParams {
        m: p.m,
        g: p.g,
        j: p.j[1],
        c_dx: p.c_d[0],
        c_dz: p.c_d[2],
        c_dtheta: p.c_rot[1],
        ..Default::default()
    };
    let pd = common::config::DisturbanceConfig { enabled: false, drag: true, ..Default::default() };
    let theta: f64 = 0.3;
    let s = QuadState {
        p: [0.4, 0.0, 1.2],
        v: [0.7, 0.0, -0.2],
        q: [(theta / 2.0).cos(), 0.0, (theta / 2.0).sin(), 0.0],
        w: [0.0, 0.9, 0.0],
    };
    // Front rotors slower than rear: a pitch torque, no roll, no yaw (diagonals balance).
    let omega = [640.0, 600.0, 640.0, 600.0];
    let [f, mx, my, mz] = g.wrench(&omega);
    assert!(mx.abs() < 1e-15 && mz.abs() < 1e-15, "{mx} {mz}");
    let ds = derivative(&p, &g, true, &[0.0; 6], &s, &omega, None);
    let planar = common::State { x: 0.4, z: 1.2, theta, xdot: 0.7, zdot: -0.2, thetadot: 0.9 };
    let dp = crate::planar::dynamics::derivative(&pp, &pd, 0.0, &planar, common::Wrench { f, m: my });
    for (got, want, name) in [(ds.v[0], dp.xdot, "ẍ"), (ds.v[2], dp.zdot, "z̈"), (ds.w[1], dp.thetadot, "θ̈")] {
        assert!((got - want).abs() < 1e-12 * want.abs().max(1.0), "{name}: quad {got}, planar {want}");
    }
    // Nothing leaves the plane but the rounding of the diagonals' torques (Mx ≈ 1e-17 N·m).
    assert!(ds.v[1] == 0.0 && ds.w[0].abs() < 1e-12 && ds.w[2].abs() < 1e-12, "{:?} {:?}", ds.v, ds.w);
}

#[test]
fn the_quaternion_stays_unit_under_any_commands() {
    use rand::{Rng, SeedableRng};
    let p = QuadParams::default();
    let mut q = quad(p, QuadDisturbance::default());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut worst: f64 = 0.0;
    for k in 0..10_000 {
        let cmd = [0; 4].map(|_| rng.random_range(0.0..p.omega_max));
        q.step_rotors(k as f64 * H, H, cmd);
        worst = worst.max((norm(&q.state().q) - 1.0).abs());
    }
    assert!(worst < 1e-14, "|q| − 1 reached {worst:e}");
    assert!(norm(&q.state().w) > 1.0, "random commands should have spun it: {:?}", q.state().w);
}

#[test]
fn the_mixer_inverts_the_wrench_map_for_both_layouts() {
    for layout in [Layout::X, Layout::Plus] {
        let p = QuadParams { layout, ..QuadParams::default() };
        let g = Geometry::new(&p).unwrap();
        for r in 0..4 {
            for c in 0..4 {
                let v: f64 = (0..4).map(|k| g.b[r][k] * g.mix[k][c]).sum();
                assert!((v - f64::from(u8::from(r == c))).abs() < 1e-9, "{}: (B·B⁻¹)[{r}][{c}] = {v}", layout.name());
            }
        }
        let want = [p.m * p.g, 0.01, -0.02, 0.003];
        let w2 = g.mix.map(|row| row.iter().zip(want).map(|(a, b)| a * b).sum::<f64>());
        let got = g.wrench(&w2.map(f64::sqrt));
        for i in 0..4 {
            assert!((got[i] - want[i]).abs() < 1e-9, "{}: {got:?} vs {want:?}", layout.name());
        }
    }
}

#[test]
fn a_motor_lag_follows_its_first_order_step_response() {
    let p = QuadParams { tau_motor: 0.02, ..QuadParams::default() };
    let mut q = quad(p, quiet());
    let w0 = p.hover_speed();
    q.set(QuadState::default(), [w0; 4]);
    for k in 0..20 {
        q.step_rotors(k as f64 * H, H, [w0 + 100.0; 4]);
    }
    let want = w0 + 100.0 * (1.0 - (-1.0f64).exp());
    for w in q.rotor_speeds() {
        // RK4 on Ω̇ = (Ω_cmd − Ω)/τ: (h/τ)⁵/120 ≈ 3e-9 of the gap per step, ~2e-6 rad/s in all.
        assert!((w - want).abs() < 1e-5, "after τ: {w}, want {want}");
    }
}

#[test]
fn commands_beyond_the_rotor_limits_are_limited_and_reported() {
    let p = QuadParams { omega_min: 100.0, ..QuadParams::default() };
    let mut q = quad(p, quiet());
    let a = q.step_rotors(0.0, H, [2000.0, 50.0, 500.0, f64::NAN]);
    assert!(a.saturated);
    assert_eq!(a.omega_cmd, [900.0, 100.0, 500.0, 100.0]);
    assert_eq!(q.rotor_speeds(), a.omega_cmd);
    let a = q.step_rotors(H, H, [500.0; 4]);
    assert!(!a.saturated);
}

#[test]
fn bad_parameters_are_refused_naming_the_field_and_the_range() {
    let err = |p: QuadParams| match p.validate() {
        Err(ConfigError::Field { field, message }) => format!("{field}: {message}"),
        other => panic!("expected a field error, got {other:?}"),
    };
    let d = QuadParams::default();
    let e = err(QuadParams { j: [0.0, 1e-3, 1e-3], ..d });
    assert!(e.starts_with("quad.j[0]: must be a finite number in (0, 100]"), "{e}");
    let e = err(QuadParams { j: [-1e-3, 1e-3, 1e-3], ..d });
    assert!(e.starts_with("quad.j[0]:"), "{e}");
    let e = err(QuadParams { j: [1e-3, 1e-3, 3e-3], ..d });
    assert!(e.starts_with("quad.j[2]:") && e.contains("no rigid body"), "{e}");
    let e = err(QuadParams { c_q: 0.0, ..d });
    assert!(e.starts_with("quad.c_q:") && e.contains("yaw"), "{e}");
    let e = err(QuadParams { omega_max: 500.0, ..d });
    assert!(e.starts_with("quad.omega_max:") && e.contains("cannot hover"), "{e}");
    let e = err(QuadParams { m: f64::NAN, ..d });
    assert!(e.starts_with("quad.m:"), "{e}");
    let e = err(QuadParams { tau_motor: 2.0, ..d });
    assert!(e.starts_with("quad.tau_motor: must be a finite number in [0, 1]"), "{e}");
    assert!(Quad::new(QuadParams { l: 0.0, ..d }, quiet(), &NoiseConfig::default(), 1).is_err());
    assert!(d.validate().is_ok() && QuadParams { layout: Layout::Plus, ..d }.validate().is_ok());
}

#[test]
fn the_disturbances_are_the_planar_defaults_axis_by_axis() {
    let d = QuadDisturbance::default();
    let planar = common::config::DisturbanceConfig::default();
    let t = 1.234;
    let f = forcing(&d, t);
    assert_eq!(f[0], planar.fx[0].at(t) + planar.fx[1].at(t));
    assert_eq!(f[2], planar.fz[0].at(t) + planar.fz[1].at(t));
    assert_eq!(f[3], planar.ftheta[0].at(t) + planar.ftheta[1].at(t));
    assert!(f[1] != f[0] && f[4] != f[3] && f[5].abs() > 0.0, "{f:?}");
    assert_eq!(forcing(&quiet(), t), [0.0; 6]);
}

#[test]
fn the_sensor_is_seeded_and_keeps_the_quaternion_unit() {
    let c = NoiseConfig::default();
    let s = QuadState { q: [0.9, 0.1, -0.3, 0.2], ..QuadState::default() };
    let n = norm(&s.q);
    let s = QuadState { q: s.q.map(|x| x / n), ..s };
    let (mut a, mut b, mut o) =
        (noise::QuadNoise::new(&c, 7), noise::QuadNoise::new(&c, 7), noise::QuadNoise::new(&c, 8));
    let mut spread = 0.0;
    for _ in 0..1000 {
        let (x, y, z) = (a.measure(&s), b.measure(&s), o.measure(&s));
        assert_eq!(x, y);
        assert_ne!(x, z);
        assert!((norm(&x.q) - 1.0).abs() < 1e-15);
        spread += (x.p[0] - s.p[0]).powi(2);
    }
    // The draws have the config's variance (1e-3 m²) within sampling error.
    let var = spread / 1000.0;
    assert!((var - c.var_translation).abs() < 0.2 * c.var_translation, "variance {var}");
    let off = NoiseConfig { enabled: false, ..c };
    assert_eq!(noise::QuadNoise::new(&off, 7).measure(&s), s);
}

#[test]
fn each_component_of_the_sensor_has_its_own_variance_and_the_default_is_the_two_of_noise() {
    let c = NoiseConfig::default();
    let s = QuadState { p: [1.0, 2.0, 3.0], ..QuadState::default() };
    // The default per component is [noise]'s two variances, draw for draw.
    let given = common::quad::QuadSensorConfig {
        var_position: Some([c.var_translation; 3]),
        var_velocity: Some([c.var_translation; 3]),
        var_attitude: Some([c.var_attitude; 3]),
        var_rates: Some([c.var_attitude; 3]),
    };
    let (mut a, mut b) = (noise::QuadNoise::new(&c, 3), noise::QuadNoise::per_component(&c, &given, 3));
    // And both are the draws of the sensor before per-component variances: the shared Gaussian's
    // translation draws on p and v, its attitude draws on the rotation and on ω, in that order.
    let mut g = crate::gaussian::Gaussian::new(&c, 3);
    for _ in 0..100 {
        let y = a.measure(&s);
        assert_eq!(y, b.measure(&s));
        let want_p = s.p.map(|x| x + g.translation());
        let want_v = s.v.map(|x| x + g.translation());
        let _rotation = [g.attitude(), g.attitude(), g.attitude()];
        let want_w = s.w.map(|x| x + g.attitude());
        assert_eq!((y.p, y.v, y.w), (want_p, want_v, want_w));
    }
    // Only x noisy, with 0.01 m²; y and z read true; the rates carry [noise]'s attitude variance.
    let x_only = common::quad::QuadSensorConfig { var_position: Some([0.01, 0.0, 0.0]), ..Default::default() };
    let mut n = noise::QuadNoise::per_component(&c, &x_only, 5);
    let (mut sx, mut sr) = (0.0, 0.0);
    for _ in 0..4000 {
        let y = n.measure(&s);
        assert_eq!((y.p[1], y.p[2]), (2.0, 3.0));
        sx += (y.p[0] - 1.0).powi(2);
        sr += y.w[2].powi(2);
    }
    let (vx, vr) = (sx / 4000.0, sr / 4000.0);
    assert!((vx - 0.01).abs() < 0.1 * 0.01, "x variance {vx}");
    assert!((vr - c.var_attitude).abs() < 0.1 * c.var_attitude, "r variance {vr}");
}

#[test]
fn a_rotor_fault_gives_the_share_of_its_thrust_and_drag_and_a_gust_pushes_the_body() {
    let p = QuadParams::default();
    let g = Geometry::new(&p).unwrap();
    let w = [600.0, 610.0, 620.0, 630.0];
    // Rotor 2 at 30 % of its thrust (and of its drag torque): exactly its column of the wrench
    // map scaled, the others untouched.
    let share = [1.0, 0.3, 1.0, 1.0];
    let got = g.wrench_shared(&w, &share);
    for (a, (got, row)) in got.iter().zip(&g.b).enumerate() {
        let want: f64 = (0..4).map(|i| row[i] * share[i] * w[i] * w[i]).sum();
        assert!((got - want).abs() <= 1e-12 * want.abs().max(1.0), "axis {a}");
    }
    // A whole rotor set is the plain wrench, bit for bit; so is the step.
    assert_eq!(g.wrench_shared(&w, &[1.0; 4]), g.wrench(&w));
    let (mut a, mut b) = (quad(p, quiet()), quad(p, quiet()));
    a.set(QuadState { p: [0.0, 0.0, 1.0], ..QuadState::default() }, w);
    b.set(QuadState { p: [0.0, 0.0, 1.0], ..QuadState::default() }, w);
    assert_eq!(a.step_rotors(0.0, 1e-3, w), b.step_rotors_with(0.0, 1e-3, w, [1.0; 4], [0.0; 3]));
    assert_eq!(a.state(), b.state());
    // A stopped rotor (1, rear right, CW): the applied wrench is the other three's, and the body
    // starts turning about each axis the way that wrench's torques say.
    let mut c = quad(p, quiet());
    c.set(QuadState { p: [0.0, 0.0, 1.0], ..QuadState::default() }, [p.hover_speed(); 4]);
    let applied = c.step_rotors_with(0.0, 1e-3, [p.hover_speed(); 4], [0.0, 1.0, 1.0, 1.0], [0.0; 3]);
    let want = g.wrench_shared(&[p.hover_speed(); 4], &[0.0, 1.0, 1.0, 1.0]);
    assert_eq!(applied.wrench, want);
    for (a, (m, j)) in want[1..].iter().zip(p.j).enumerate() {
        assert_eq!(c.state().w[a].signum(), (m / j).signum(), "axis {a} turns with the missing rotor's torque");
    }
    // A gust of 1 N in +y for one step of 1 ms moves v_y by 1/m·h (to first order).
    let mut d = quad(p, quiet());
    d.set(QuadState { p: [0.0, 0.0, 1.0], ..QuadState::default() }, [p.hover_speed(); 4]);
    d.step_rotors_with(0.0, 1e-3, [p.hover_speed(); 4], [1.0; 4], [0.0, 1.0, 0.0]);
    assert!((d.state().v[1] - 1e-3 / p.m).abs() < 1e-9, "{:?}", d.state().v);
}

#[test]
fn the_ground_holds_a_falling_quad_level_and_still_and_lets_it_take_off() {
    let p = QuadParams { ground: true, ..QuadParams::default() };
    let mut q = quad(p, quiet());
    // 1 m up, tilted and turning, with its rotors off: it falls, lands, rests.
    let tilt = 0.1f64;
    let (s, c) = (0.5 * tilt).sin_cos();
    q.set(QuadState { p: [0.3, -0.2, 1.0], v: [0.5, 0.0, 0.0], q: [c, s, 0.0, 0.0], w: [0.0, 0.0, 0.4] }, [0.0; 4]);
    assert!(!q.touchdowns().on_ground);
    let mut fell = 0;
    for k in 0..1500 {
        q.step_rotors(k as f64 * H, H, [0.0; 4]);
        if !q.touchdowns().on_ground {
            fell = k + 1;
        }
        assert!(q.state().p[2] >= 0.0, "below the ground at step {k}");
    }
    // Free fall from 1 m: √(2·g·h) = 4.43 m/s after √(2h/g) = 0.4515 s.
    let t = q.touchdowns();
    assert_eq!(t.count, 1);
    assert!((t.fastest - (2.0 * p.g).sqrt()).abs() < 0.02, "came down at {} m/s", t.fastest);
    assert!((fell as f64 * H - (2.0 / p.g).sqrt()).abs() < 2e-3, "in the air for {fell} steps");
    let s = *q.state();
    assert_eq!((s.p[2], s.v, s.w), (0.0, [0.0; 3], [0.0; 3]));
    // Level, its heading (0.4 rad/s for 0.45 s) kept, a unit quaternion.
    assert_eq!((s.q[1], s.q[2]), (0.0, 0.0));
    let psi = 2.0 * s.q[3].atan2(s.q[0]);
    assert!((psi - 0.4 * fell as f64 * H).abs() < 1e-2, "heading {psi}");
    assert!((norm(&s.q) - 1.0).abs() < 1e-15);
    // Its feet hold: with the rotors at hover on the ground it does not move at all.
    let rest = s.p;
    for k in 0..1000 {
        q.step_rotors(k as f64 * H, H, [0.999 * p.hover_speed(); 4]);
    }
    assert_eq!(q.state().p, rest);
    assert!(q.touchdowns().on_ground);
    // More thrust than weight lifts it; cut it and it comes down again, slowly.
    for k in 0..300 {
        q.step_rotors(k as f64 * H, H, [1.05 * p.hover_speed(); 4]);
    }
    assert!(q.state().p[2] > 0.01 && !q.touchdowns().on_ground, "did not lift: {:?}", q.state().p);
    for k in 0..2000 {
        q.step_rotors(k as f64 * H, H, [0.95 * p.hover_speed(); 4]);
    }
    let t = q.touchdowns();
    assert!(t.on_ground && t.count == 2 && t.last < 1.0 && t.fastest > 4.0, "{t:?}");
}

#[test]
fn without_the_ground_a_quad_falls_through_z_zero() {
    let mut q = quad(QuadParams::default(), quiet());
    q.set(QuadState { p: [0.0, 0.0, 0.1], ..QuadState::default() }, [0.0; 4]);
    for k in 0..1000 {
        q.step_rotors(k as f64 * H, H, [0.0; 4]);
    }
    assert!(q.state().p[2] < -4.0 && q.touchdowns() == Touchdowns::default());
}
