//! Beyond the paper (issue 16): the Kalman observer and the anti-windup allocation, in-process.
//! The defaults keep today's Table 3 analogue bit for bit; the options meet (or, where said,
//! miss) the targets over the paper's ten seeds.

use bench::sim::{fly, Keep};
use common::config::{AllocationPolicy, Config, ControllerKind, ObserverKind};
use common::metrics::{Divergence, FlightMetrics};
use common::Trajectory;
use ctrl_proc::{AnyController, Controller};
use plant_proc::Plant;

/// `quadstep sim --seeds 10` as of 8568cd2 (before the options existed), per seed 1..=10 and
/// controller: (rmse_x, rmse_z, saturation_share, torque_roughness, max_abs_theta_deg, ticks,
/// diverged_at_tick). f64 literals in shortest round-trip form, so == is bit equality. Produced on
/// x86_64 Linux with glibc's libm; another libm may differ in the last bit of sin/cos.
const TABLE3_BEFORE: [(ControllerKind, [Figures; 10]); 3] = include!("beyond_golden.in");

/// One flight's figures: rmse_x, rmse_z, saturation_share, torque_roughness, max_abs_theta_deg,
/// ticks, diverged_at_tick.
type Figures = (f64, f64, f64, f64, f64, u64, Option<u64>);

fn metrics(cfg: &Config, kind: ControllerKind, seed: u64) -> FlightMetrics {
    let mut c = cfg.clone();
    c.sim.seed = seed;
    fly(&c, kind, Keep::Nothing).unwrap().metrics
}

#[test]
fn defaults_keep_every_figure_of_table_3_bit_for_bit() {
    let explicit =
        Config::from_toml_str_with("", &["controller.observer=none".into(), "actuator.allocation=per_rotor".into()])
            .unwrap();
    assert_eq!(explicit, Config::default(), "the defaults are none and per_rotor");
    for (kind, seeds) in TABLE3_BEFORE {
        for (i, want) in seeds.iter().enumerate() {
            let m = metrics(&Config::default(), kind, 1 + i as u64);
            let got = (
                m.rmse_x,
                m.rmse_z,
                m.saturation_share,
                m.torque_roughness,
                m.max_abs_theta_deg,
                m.ticks,
                m.diverged_at_tick,
            );
            assert_eq!(got, *want, "{kind:?} seed {}", i + 1);
        }
    }
}

/// RMS over a flight of (estimate − truth) and of (sample − truth), per state component, with
/// the observer running inside the controller on the samples only; the truth is read here, by
/// the test, never by the controller.
fn estimate_and_raw_rms(cfg: &Config, kind: ControllerKind) -> ([f64; 6], [f64; 6]) {
    let traj = Trajectory::from_config(&cfg.trajectory);
    let mut ctrl = AnyController::of_kind(cfg, kind).unwrap();
    let mut plant = Plant::new(cfg);
    let (mut est, mut raw) = ([0.0; 6], [0.0; 6]);
    let v = |s: &common::State| [s.x, s.xdot, s.z, s.zdot, s.theta, s.thetadot];
    let ticks = cfg.sim.ticks();
    let skip = 1000; // the first second: P converges from P₀
    for k in 0..ticks {
        let t = k as f64 * cfg.sim.h;
        let truth = *plant.state();
        let y = plant.sample();
        let out = ctrl.update(&y, &traj.at(t));
        if k >= skip {
            let e = ctrl.observer().unwrap().state();
            for i in 0..6 {
                est[i] += (v(&e)[i] - v(&truth)[i]).powi(2);
                raw[i] += (v(&y)[i] - v(&truth)[i]).powi(2);
            }
        }
        plant.step_rotors(t, cfg.sim.h, out.omega1, out.omega2);
    }
    let n = (ticks - skip) as f64;
    (est.map(|s| (s / n).sqrt()), raw.map(|s| (s / n).sqrt()))
}

#[test]
fn the_observer_estimate_is_well_below_the_raw_noise() {
    let mut cfg = Config::default();
    cfg.controller.observer = ObserverKind::Kalman;
    for compensate in [false, true] {
        cfg.controller.kalman.compensate = compensate;
        let (est, raw) = estimate_and_raw_rms(&cfg, ControllerKind::Aibc);
        let ratio: Vec<f64> = est.iter().zip(&raw).map(|(e, r)| e / r).collect();
        eprintln!("compensate {compensate}: estimate/raw RMS x ẋ z ż θ θ̇ = {ratio:.3?}");
        // Measured: 0.02–0.04 on x, z, θ, 0.14 on ẋ, ż, 0.6 on θ̇ (d_θ/J may change by 15.8 rad/s³
        // against σ = 3.2e-3 rad/s on θ̇: the θ filter is the fastest of the three).
        for (i, name) in ["x", "ẋ", "z", "ż", "θ", "θ̇"].iter().enumerate() {
            let bound = [0.1, 0.25, 0.1, 0.25, 0.1, 0.75][i];
            assert!(ratio[i] < bound, "{name}: estimate error {:.2e} vs raw {:.2e}", est[i], raw[i]);
        }
    }
}

fn mean_over_seeds(cfg: &Config, kind: ControllerKind) -> (f64, f64, Vec<FlightMetrics>) {
    let ms: Vec<_> = (1..=10).map(|s| metrics(cfg, kind, s)).collect();
    let n = ms.len() as f64;
    (ms.iter().map(|m| m.rmse_x).sum::<f64>() / n, ms.iter().map(|m| m.rmse_z).sum::<f64>() / n, ms)
}

#[test]
fn the_aibc_with_the_observer_and_its_feedforward_beats_the_papers_row() {
    let mut cfg = Config::default();
    cfg.controller.observer = ObserverKind::Kalman;
    // The state estimate alone: x below the paper's 0.0037; z stays at the disturbance floor of
    // the altitude PID (about 0.0088 m even with perfect samples), above the paper's 0.0043.
    let (x, z, ms) = mean_over_seeds(&cfg, ControllerKind::Aibc);
    assert!(ms.iter().all(|m| m.diverged.is_none()));
    assert!(x < 0.0037, "x {x}");
    let mut exact = Config::default();
    exact.noise.enabled = false;
    let floor = metrics(&exact, ControllerKind::Aibc, 1).rmse_z;
    assert!(z > 0.0043 && (z / floor - 1.0).abs() < 0.05, "z {z} against the noise-free floor {floor}");
    // With the disturbance estimate subtracted both are below the paper's AIBC row.
    cfg.controller.kalman.compensate = true;
    let (x, z, ms) = mean_over_seeds(&cfg, ControllerKind::Aibc);
    assert!(ms.iter().all(|m| m.diverged.is_none()));
    assert!(x < 0.0037 && z < 0.0043, "x {x} z {z}");
}

#[test]
fn anti_windup_allocation_keeps_cpid_and_ibc_from_the_altitude_runaway() {
    let mut cfg = Config::default();
    cfg.actuator.allocation = AllocationPolicy::AntiWindup;
    for kind in [ControllerKind::Cpid, ControllerKind::Ibc] {
        let (_, z, ms) = mean_over_seeds(&cfg, kind);
        for (i, m) in ms.iter().enumerate() {
            assert_eq!(m.diverged, None, "{kind:?} seed {}: {m:?}", i + 1);
            assert_eq!(m.ticks, 10_001);
        }
        // The thrust is applied as computed: z is held as well as the AIBC holds it.
        assert!(z < 0.0095, "{kind:?} z {z}");
    }
    // Per-rotor clamping loses altitude on every seed (today's figure, for the contrast).
    let m = metrics(&Config::default(), ControllerKind::Ibc, 1);
    assert_eq!(m.diverged, Some(Divergence::AltitudeError));
}
