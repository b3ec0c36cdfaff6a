//! The paper reproduced in-process: analytic derivatives, nominal accuracy,
//! noisy statistics over seeds, determinism.

use bench::sim::{fly, Keep};
use common::config::{Config, ControllerKind, Switching};

fn nominal() -> Config {
    let mut c = Config::default();
    c.noise.enabled = false;
    c.disturbance.enabled = false;
    c.disturbance.drag = false;
    c
}

/// The analytic φ̇₁ (99) and φ̇₂ (95)+(125) of the AIBC against the flight itself.
///
/// Why not a central difference of φ: the torque is held over each tick (ZOH), so
/// θ̈ = M_k/J jumps at every tick and φ̇₂, which depends on θ̈ through κ, is
/// discontinuous at every sample; a central difference over [t_{k−1}, t_{k+1}]
/// straddles the jump. Over one tick [t_k, t_{k+1}) everything is smooth, so the
/// forward difference (φ[k+1] − φ[k])/h equals the mean of φ̇ over the tick, which
/// the trapezoid of the analytic derivative at both ends approximates to O(h²),
/// with the M_k actually held used at both ends.
#[test]
fn aibc_analytic_derivatives_match_the_zoh_consistent_difference() {
    let mut cfg = nominal();
    cfg.controller.switching = Switching::Sat;
    // A harder manoeuvre than the paper's (θ up to ~25°) so that the s_θ-weighted
    // terms of (95), (100) and κ matter; at the paper's 2° they hide below 0.5 %.
    cfg.trajectory.x_final = 6.0;
    cfg.trajectory.omega_n = 3.0;
    let f = fly(&cfg, ControllerKind::Aibc, Keep::TraceAndTelemetry).unwrap();
    assert_eq!(f.metrics.diverged, None);
    assert!(f.metrics.max_abs_theta_deg > 15.0, "{:?}", f.metrics);
    let (h, j) = (cfg.sim.h, cfg.plant.j);
    let tel = &f.telemetry;
    let rows = &f.trace;
    assert_eq!(tel.len(), 10_001);
    let peak1 = tel.iter().map(|t| t.phi1_dot.abs()).fold(0.0, f64::max);
    let peak2 = tel.iter().map(|t| t.phi2_dot.abs()).fold(0.0, f64::max);
    assert!(peak1 > 0.05 && peak2 > 0.05, "the flight must move: {peak1} {peak2}");
    let (mut worst1, mut worst2) = (0.0f64, 0.0f64);
    for k in 0..tel.len() - 1 {
        let (a, b) = (&tel[k], &tel[k + 1]);
        let theta_ddot = rows[k].m / j; // the applied M_k, held over [t_k, t_{k+1})
        let d1 = (b.phi1 - a.phi1) / h;
        let t1 = 0.5 * (a.phi1_dot + b.phi1_dot);
        let d2 = (b.phi2 - a.phi2) / h;
        let left = a.phi2_dot + a.phi2_dot_theta_ddot_gain * theta_ddot;
        let right = b.phi2_dot + b.phi2_dot_theta_ddot_gain * theta_ddot;
        let t2 = 0.5 * (left + right);
        worst1 = worst1.max((d1 - t1).abs());
        worst2 = worst2.max((d2 - t2).abs());
    }
    // Measured here: ~1.2e-3 and ~2.5e-3 of the peaks (the rest is F held over the tick).
    // Dropping κ or the s·θ̇·N/c² term of (95) breaks this bound; the sharper check of
    // every term is the unit test `aibc::tests` at an arbitrary state (1e-4).
    eprintln!("worst/peak: φ̇₁ {:.2e}, φ̇₂ {:.2e}", worst1 / peak1, worst2 / peak2);
    assert!(worst1 < 0.005 * peak1, "φ̇₁: worst {worst1:.3e} vs peak {peak1:.3e}");
    assert!(worst2 < 0.005 * peak2, "φ̇₂: worst {worst2:.3e} vs peak {peak2:.3e}");
}

#[test]
fn nominal_flights_track_to_the_issue_bounds() {
    let c = nominal();
    let a = fly(&c, ControllerKind::Aibc, Keep::Nothing).unwrap().metrics;
    let i = fly(&c, ControllerKind::Ibc, Keep::Nothing).unwrap().metrics;
    let p = fly(&c, ControllerKind::Cpid, Keep::Nothing).unwrap().metrics;
    for m in [&a, &i, &p] {
        assert_eq!(m.diverged, None);
        assert_eq!(m.ticks, 10_001);
    }
    assert!(a.rmse_x < 2e-5 && a.rmse_z < 2e-5, "AIBC {a:?}");
    assert!(i.rmse_x < 1e-4, "IBC {i:?}");
    assert!(p.rmse_x < 3e-4, "CPID {p:?}");
}

#[test]
fn noisy_statistics_over_ten_seeds_reproduce_the_ordering_of_table_3() {
    let base = Config::default();
    let mean = |kind: ControllerKind| {
        let ms: Vec<_> = (0..10u64)
            .map(|s| {
                let mut c = base.clone();
                c.sim.seed = 100 + s;
                fly(&c, kind, Keep::Nothing).unwrap().metrics
            })
            .collect();
        let n = ms.len() as f64;
        let avg = |f: fn(&common::metrics::FlightMetrics) -> f64| ms.iter().map(f).sum::<f64>() / n;
        (avg(|m| m.rmse_x), avg(|m| m.rmse_z), avg(|m| m.saturation_share), avg(|m| m.torque_roughness), ms)
    };
    let (ax, az, asat, arough, ams) = mean(ControllerKind::Aibc);
    assert!(ams.iter().all(|m| m.diverged.is_none()), "AIBC must not diverge");
    assert!((0.0025..=0.0070).contains(&ax), "AIBC x-RMSE {ax}");
    assert!((0.002..=0.012).contains(&az), "AIBC z-RMSE {az}");
    assert!(asat < 0.01, "AIBC saturation share {asat}");
    let (ix, _, _, irough, ims) = mean(ControllerKind::Ibc);
    let (cx, _, _, crough, cms) = mean(ControllerKind::Cpid);
    assert!(ax < ix / 2.5, "AIBC {ax} vs IBC {ix}");
    assert!(ax < cx / 4.0, "AIBC {ax} vs CPID {cx}");
    assert!(arough < 0.3 * irough && arough < 0.3 * crough, "{arough} {irough} {crough}");
    // CPID and IBC may lose altitude here; then the run is cut and reported, never NaN.
    for m in ims.iter().chain(cms.iter()) {
        assert!(m.rmse_x.is_finite() && m.rmse_z.is_finite() && m.torque_roughness.is_finite());
        if m.diverged.is_some() {
            assert!(m.diverged_at_tick.is_some() && m.ticks < 10_001);
        }
    }
}

#[test]
fn same_seed_same_bits_other_seed_other_noise() {
    let c = Config::default();
    for kind in ControllerKind::ALL {
        let a = fly(&c, kind, Keep::Trace).unwrap();
        let b = fly(&c, kind, Keep::Trace).unwrap();
        assert_eq!(a.trace, b.trace, "{kind:?} not deterministic");
        assert_eq!(a.metrics, b.metrics);
    }
    let mut other = c.clone();
    other.sim.seed += 1;
    let a = fly(&c, ControllerKind::Aibc, Keep::Trace).unwrap();
    let b = fly(&other, ControllerKind::Aibc, Keep::Trace).unwrap();
    assert_ne!(a.trace[10], b.trace[10]);
    assert_ne!(a.metrics.rmse_x, b.metrics.rmse_x);
}

#[test]
fn computed_p3x_flies_like_the_printed_one() {
    let mut c = Config::default();
    let printed = fly(&c, ControllerKind::Aibc, Keep::Nothing).unwrap().metrics;
    c.controller.p3x = common::config::P3xSource::Computed;
    let computed = fly(&c, ControllerKind::Aibc, Keep::Nothing).unwrap().metrics;
    assert_ne!(printed.rmse_x, computed.rmse_x, "the option must change something");
    assert!((computed.rmse_x / printed.rmse_x - 1.0).abs() < 0.1, "{printed:?} {computed:?}");
}
