//! The 6-DoF quad flown in-process by AIBC-6 and CPID-6 (the paper's Remark 2): the laws of
//! `ctrl-proc` against the rigid body of `vehicles` (`bench::quad`, what `quadstep sim
//! --vehicle quad` flies), at h = 1 ms with the rotor speeds held over each step, judged on the
//! plant's truth. Not yet over the wire: protocol v3 is open (issue 25).

use bench::quad::{fly, law, table, Conditions, TRAJECTORIES};
use common::config::NoiseConfig;
use common::quad::QuadTrajectory;
use ctrl_proc::quad::aibc::{Aibc6, Aibc6Config};
use ctrl_proc::quad::QuadController;
use vehicles::quad::{QuadParams, QuadState};

#[test]
fn at_hover_aibc6_asks_for_the_weight_and_nothing_else() {
    let c = Aibc6Config::default();
    let mut law = Aibc6::new(c.clone()).unwrap();
    let y = QuadState { p: [0.0, 0.0, 1.0], ..QuadState::default() };
    let hover = QuadTrajectory::Hover { p: [0.0, 0.0, 1.0], psi: 0.0 };
    let out = law.update(&y, &hover.at(0.0));
    let w = c.quad.m * c.quad.g;
    assert!((out.wrench[0] - w).abs() < 1e-12 && out.wrench[1..] == [0.0; 3], "{:?}", out.wrench);
    for o in out.omega {
        assert!((o - c.quad.hover_speed()).abs() < 1e-9, "{:?}", out.omega);
    }
    assert!(!out.saturated);
}

#[test]
fn both_laws_track_the_helix_and_the_figure_8_without_disturbances() {
    // Started on the trajectory (its position and velocity) but level with ψ = 0: the helix asks
    // for ψ = 0.3 rad, so the yaw loop has a step to take.
    let q = QuadParams::default();
    for (name, tr) in TRAJECTORIES {
        let a = fly(law("aibc").as_mut(), q, tr, &Conditions::nominal(), 1, 20.0);
        let c = fly(law("cpid").as_mut(), q, tr, &Conditions::nominal(), 1, 20.0);
        for f in [&a, &c] {
            assert!(f.diverged_at.is_none() && f.saturated == 0.0 && f.max_tilt < 0.2, "{name}: {f:?}");
            assert!(f.rmse[3] < 0.05, "{name}: ψ {f:?}");
        }
        for ax in 0..3 {
            assert!(a.rmse[ax] < 1e-3, "{name}: AIBC-6 axis {ax}: {a:?}");
            assert!(c.rmse[ax] < 0.1, "{name}: CPID-6 axis {ax}: {c:?}");
        }
        // The cascade lags the moving reference through its differentiators; AIBC-6 does not.
        assert!(a.rmse[0] * 10.0 < c.rmse[0] && a.rmse[1] * 10.0 < c.rmse[1], "{name}: {a:?} vs {c:?}");
    }
}

#[test]
fn through_the_papers_noise_and_disturbances_aibc6_holds_and_cpid6_does_not() {
    // The paper's noise (σ = 3.2 cm on position) and (8)-style disturbances on every axis, 3
    // seeds. AIBC-6 with the paper's AIBC gains holds within centimetres, though its rotors sit at
    // their limits much of the time (the quad's thrust-to-weight is 2.1; the planar default's
    // rotors can each lift 3 mg). CPID-6 differentiates its noisy set-points twice (A4) and
    // diverges, as the planar CPID does under this noise (docs/paper.md).
    let rows = table(3, 20.0, &Conditions::disturbed(NoiseConfig::default()));
    for r in &rows {
        match r.controller {
            "aibc" => {
                assert_eq!(r.diverged.0, 0, "{r:?}");
                for ax in 0..3 {
                    assert!(r.rmse_mean[ax] < 0.03, "{} axis {ax}: {r:?}", r.trajectory);
                }
                assert!(r.max_tilt_deg < 20.0, "{r:?}");
            }
            _ => assert!(r.diverged.0 > 0, "CPID-6 held under this noise: {r:?}"),
        }
    }
    // Without the noise both hold, AIBC-6 the closer.
    let calm = Conditions {
        noise: NoiseConfig { enabled: false, ..NoiseConfig::default() },
        ..Conditions::disturbed(NoiseConfig::default())
    };
    let rows = table(1, 20.0, &calm);
    for (a, c) in rows.iter().filter(|r| r.controller == "aibc").zip(rows.iter().filter(|r| r.controller == "cpid")) {
        assert!(a.diverged.0 == 0 && c.diverged.0 == 0, "{a:?} {c:?}");
        assert!(a.rmse_mean[0] < c.rmse_mean[0] && a.rmse_mean[1] < c.rmse_mean[1], "{a:?} vs {c:?}");
    }
}
