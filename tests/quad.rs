//! The 6-DoF quad flown in-process by AIBC-6 and CPID-6 (the paper's Remark 2): the laws of
//! `ctrl-proc` against the rigid body of `vehicles` (`bench::quad`, what `quadstep sim
//! --vehicle quad` flies), at h = 1 ms with the rotor speeds held over each step, judged on the
//! plant's truth; and the same quad over two processes (protocol v3), bit for bit the in-process
//! loop, with what it does not have yet refused by name.

use bench::quad::{fly, law, table, Conditions, LAWS, TRAJECTORIES};
use common::config::NoiseConfig;
use common::quad::QuadTrajectory;
use ctrl_proc::quad::aibc::{Aibc6, Aibc6Config};
use ctrl_proc::quad::QuadController;
use vehicles::quad::QuadState;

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
    let cfg = common::Config::default();
    let q = cfg.quad;
    for (name, tr) in TRAJECTORIES {
        let a = fly(law("aibc", &cfg).unwrap().as_mut(), q, tr, &Conditions::nominal(), 1, 20.0, 1e-3);
        let c = fly(law("cpid", &cfg).unwrap().as_mut(), q, tr, &Conditions::nominal(), 1, 20.0, 1e-3);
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
fn through_the_papers_noise_and_disturbances_both_hold_and_cpid6_only_with_its_slow_differentiator() {
    // The paper's noise (σ = 3.2 cm on position) and (8)-style disturbances on every axis, 3
    // seeds. AIBC-6 with the paper's AIBC gains holds within centimetres, though its rotors sit at
    // their limits much of the time (the quad's thrust-to-weight is 2.1; the planar default's
    // rotors can each lift 3 mg). CPID-6 differentiates its noisy set-points twice (A4): with its
    // own f_c of 2 Hz it holds, never at a limit, AIBC-6 the closer; at the plane's 10 Hz it
    // diverges, as the planar CPID does under this noise (docs/paper.md).
    let cfg = common::Config::from_toml_str("[sim]\nduration = 20.0\n").unwrap();
    assert_eq!(cfg.controller.quad_apd_fc, 2.0);
    let rows = table(&cfg, 3, &Conditions::disturbed(NoiseConfig::default()), &LAWS, 1).unwrap();
    for r in &rows {
        assert_eq!(r.diverged.0, 0, "{r:?}");
        let bound = if r.controller == "aibc" { 0.03 } else { 0.08 };
        for ax in 0..3 {
            assert!(r.rmse_mean[ax] < bound, "{} {} axis {ax}: {r:?}", r.controller, r.trajectory);
        }
        assert!(r.max_tilt_deg < 20.0, "{r:?}");
        if r.controller == "cpid" {
            assert!(r.saturated < 0.05, "CPID-6 at 2 Hz sits at a limit: {r:?}");
        }
    }
    for (a, c) in rows.iter().filter(|r| r.controller == "aibc").zip(rows.iter().filter(|r| r.controller == "cpid")) {
        assert!(a.rmse_mean[0] < c.rmse_mean[0] && a.rmse_mean[1] < c.rmse_mean[1], "{a:?} vs {c:?}");
    }
    let mut fast = cfg.clone();
    fast.controller.quad_apd_fc = 10.0;
    let rows = table(&fast, 3, &Conditions::disturbed(NoiseConfig::default()), &["cpid"], 1).unwrap();
    for r in &rows {
        assert!(r.diverged.0 > 0, "CPID-6 at 10 Hz held under this noise: {r:?}");
    }
    // Without the noise both hold, AIBC-6 the closer.
    let calm = Conditions {
        noise: NoiseConfig { enabled: false, ..NoiseConfig::default() },
        ..Conditions::disturbed(NoiseConfig::default())
    };
    let rows = table(&cfg, 1, &calm, &LAWS, 1).unwrap();
    for (a, c) in rows.iter().filter(|r| r.controller == "aibc").zip(rows.iter().filter(|r| r.controller == "cpid")) {
        assert!(a.diverged.0 == 0 && c.diverged.0 == 0, "{a:?} {c:?}");
        assert!(a.rmse_mean[0] < c.rmse_mean[0] && a.rmse_mean[1] < c.rmse_mean[1], "{a:?} vs {c:?}");
    }
}

/// `quadstep sim --vehicle quad` as a user types it: the table, and bad input refused with exit 2
/// naming the field and why.
#[test]
fn sim_vehicle_quad_prints_the_table_and_refuses_a_bad_quad_by_field() {
    use integration::{quadstep, run};
    let limit = std::time::Duration::from_secs(120);
    let mut c = quadstep!();
    c.args(["sim", "--vehicle", "quad", "--seeds", "2", "--set", "sim.duration=3", "--json"]);
    let o = run(c, limit);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 4, "two laws on two trajectories");
    for r in rows {
        assert_eq!(r["flights"].as_array().unwrap().len(), 2, "{r}");
        assert!(r["rmse_mean"].as_array().unwrap().iter().all(|x| x.as_f64().unwrap().is_finite()), "{r}");
    }
    for (set, field, why) in [
        ("quad.j=[0.0, 0.005, 0.009]", "quad.j[0]", "(0, 100]"),
        ("quad.j=[0.001, 0.001, 0.009]", "quad.j[2]", "no rigid body"),
        ("quad.c_q=0.0", "quad.c_q", "yaw"),
        ("quad.omega_max=500", "quad.omega_max", "cannot hover"),
        ("quad.layout=\"h\"", "quad.layout", "x"),
    ] {
        let mut c = quadstep!();
        c.args(["sim", "--vehicle", "quad", "--set", set]);
        let o = run(c, limit);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{set}: {e}");
        assert!(e.contains(field) && e.contains(why), "{set}: {e}");
        assert!(!e.contains("Field {") && !e.contains("panicked"), "{set}: no debug format: {e}");
    }
    // Flags of the planar sweep alone are refused by name, not ignored.
    let mut c = quadstep!();
    c.args(["sim", "--vehicle", "quad", "--beyond"]);
    let o = run(c, limit);
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("--beyond") && e.contains("--vehicle quad"), "{e}");
}

/// `sim --vehicle quad` takes the flags the planar sim takes: `--controller` one law (ibc refused
/// by name), `--jobs` flies the same table on threads, `--trace` writes the first seed's flight on
/// `[quad_trajectory]` (the helix by default), whose rows give the table's own RMSE; `test
/// --vehicle quad` runs only the quad's scenarios and refuses a set with none.
#[test]
fn sim_vehicle_quad_takes_controller_jobs_and_trace_and_test_filters_by_vehicle() {
    use integration::{quadstep, run, scratch};
    let limit = std::time::Duration::from_secs(120);
    let sim = |extra: &[&str]| {
        let mut c = quadstep!();
        c.args(["sim", "--vehicle", "quad", "--set", "sim.duration=1", "--json"]).args(extra);
        run(c, limit)
    };
    let one = sim(&["--seeds", "3"]);
    let two = sim(&["--seeds", "3", "--jobs", "2"]);
    assert!(one.status.success() && two.status.success(), "{}", String::from_utf8_lossy(&two.stderr));
    assert_eq!(one.stdout, two.stdout, "--jobs 2 flies the very table of --jobs 1");
    let cpid: serde_json::Value = serde_json::from_slice(&sim(&["--controller", "cpid"]).stdout).unwrap();
    let names: Vec<_> = cpid.as_array().unwrap().iter().map(|r| r["controller"].as_str().unwrap()).collect();
    assert_eq!(names, ["cpid", "cpid"], "one law, both trajectories");
    let o = sim(&["--controller", "ibc"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("--controller ibc") && e.contains("no 6-DoF form"), "{e}");

    let dir = scratch("sim_quad_trace");
    let csv = dir.join("trace.csv");
    let o = sim(&["--controller", "aibc", "--trace", csv.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let table: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let helix = table.as_array().unwrap().iter().find(|r| r["trajectory"] == "helix").unwrap();
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(runtime::record::QUAD_TRACE_HEADER));
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    assert_eq!(rows.len(), 1000, "1 s at h = 1 ms");
    for (axis, (col, col_d)) in [(1, 7), (2, 8), (3, 9)].into_iter().enumerate() {
        let rmse = (rows.iter().map(|r| (r[col] - r[col_d]).powi(2)).sum::<f64>() / rows.len() as f64).sqrt();
        let want = helix["rmse_mean"][axis].as_f64().unwrap();
        assert!((rmse - want).abs() <= 1e-12 * want.max(1e-3), "axis {axis}: trace {rmse} vs table {want}");
    }

    let set = dir.join("scenarios");
    std::fs::create_dir_all(&set).unwrap();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios");
    for f in ["table3_aibc.toml", "quad_gust_3d.toml"] {
        std::fs::copy(root.join(f), set.join(f)).unwrap();
    }
    let mut c = quadstep!();
    c.args(["test", "--vehicle", "quad", "--json", "--out"]).arg(dir.join("runs")).arg(&set);
    let o = run(c, limit);
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let ran: Vec<_> = report["runs"].as_array().unwrap().iter().map(|r| r["scenario"].as_str().unwrap()).collect();
    assert_eq!(ran, ["quad_gust_3d"], "{}", String::from_utf8_lossy(&o.stderr));
    let mut c = quadstep!();
    c.args(["test", "--vehicle", "quad", "--out"]).arg(dir.join("runs2")).arg(set.join("table3_aibc.toml"));
    let o = run(c, limit);
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("--vehicle quad") && e.contains("sim.vehicle"), "{e}");
}

/// The quad over two processes (protocol v3: plant-proc's `SimQuad`, ctrl-proc's
/// `QuadResponder`, iceoryx2 between them) flies the very flight of the one clock-master loop
/// in-process, bit for bit, tick by tick; every tick accounted, the quad's trace and metrics
/// written, and neither loop allocates beyond iceoryx2's loans.
#[test]
fn the_quad_over_two_processes_is_the_in_process_flight_bit_for_bit() {
    use bench::launcher::{resolve_config, FlyOptions};
    use common::config::{ControllerKind, Pace};
    use integration::{gentle, instance, json, quadstep, run, scratch, serial};
    use runtime::clock_master::{self, Params};
    use runtime::link::InProcess;
    let _g = serial();
    let ticks = 1500u64;
    for kind in [ControllerKind::Aibc, ControllerKind::Cpid] {
        let out = scratch(&format!("quad-wire-{}", kind.name()));
        let mut c = quadstep!();
        c.args(["fly", "--vehicle", "quad", "--instance", &instance("quad-wire"), "--out"]).arg(&out).args(gentle());
        c.args(["--pace", "free", "--wait", "spin", "--ticks", &ticks.to_string(), "--controller", kind.name()]);
        c.args(["--timeout", "150"]);
        // CPID-6 is lost under the paper's noise within a second (docs/aibc6.md): it flies without.
        let quiet = if kind == ControllerKind::Cpid { vec!["noise.enabled=false".to_string()] } else { vec![] };
        for q in &quiet {
            c.args(["--set", q]);
        }
        let o = run(c, std::time::Duration::from_secs(180));
        assert!(o.status.success(), "{kind:?}: {}", String::from_utf8_lossy(&o.stderr));
        let r = json(&out.join("report.json"));
        assert_eq!(r["on_time"], ticks, "free pace never misses");
        assert_eq!(r["ctrl"]["answered"], ticks);
        assert!(r["plant"]["metrics"]["rmse_y"].as_f64().is_some_and(f64::is_finite), "{}", r["plant"]["metrics"]);
        for side in ["plant", "ctrl"] {
            let (a, l) = (r[side]["allocations_in_loop"].as_u64().unwrap(), r[side]["loans_in_loop"].as_u64().unwrap());
            assert!(l > 1000 && a == l, "{side}: {a} allocations for {l} iceoryx2 loans");
        }
        let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
        assert_eq!(trace.lines().next(), Some(runtime::record::QUAD_TRACE_HEADER));
        assert_eq!(trace.lines().count() as u64, ticks + 1);

        // The same flight in-process: the clock master with the law inside its link.
        let opts = FlyOptions {
            pace: Some(Pace::Free),
            ticks: Some(ticks),
            controller: Some(kind),
            sets: [vec!["sim.vehicle=quad".to_string()], quiet].concat(),
            ..Default::default()
        };
        let cfg = resolve_config(&opts).unwrap();
        let mut quad = plant_proc::vehicle::SimQuad::new(&cfg).unwrap();
        let law = ctrl_proc::quad::QuadResponder::new(ctrl_proc::quad::from_config(&cfg).unwrap(), cfg.sim.h);
        let mut link = InProcess::with(law, 0);
        let gauges = runtime::watch::LoopGauges::default();
        let one = clock_master::run(&mut link, &mut quad, Params::from_config(&cfg), &cfg, &gauges, Default::default())
            .unwrap_or_else(|e| match e {});
        let two: Vec<runtime::record::PlantRecord> = runtime::record::read(&out.join("plant_record.bin")).unwrap();
        assert_eq!(two.len(), one.record.len());
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for (k, (a, b)) in two.iter().zip(&one.record).enumerate() {
            assert_eq!(bits(&a.truth.state), bits(&b.truth.state), "{kind:?} tick {k}: the truth differs");
            assert_eq!(bits(&a.truth.omega), bits(&b.truth.omega), "{kind:?} tick {k}: the rotors differ");
            assert_eq!(bits(&a.sample.state), bits(&b.sample.state), "{kind:?} tick {k}: the sample differs");
        }
        assert_eq!(r["plant"]["metrics"]["rmse_x"].as_f64(), Some(one.result.metrics.rmse_x));
        // The controller's record replays through the quad's law, bit for bit.
        let mut c = quadstep!();
        c.args(["replay", "--json"]).arg(&out);
        let o = run(c, std::time::Duration::from_secs(60));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!((v["identical"].as_bool(), v["commands"].as_u64()), (Some(true), Some(ticks)), "{v}");
    }
}

/// What the quad cannot fly is refused by name with exit 2, never flown wrong: the ESC bridge's
/// two-motor framings and planar replay, `ibc` (no 6-DoF form), a planar sensor component and a
/// trajectory beyond its rotors.
#[test]
fn what_the_quad_cannot_fly_is_refused_by_name() {
    use integration::{quadstep, run, scratch};
    let limit = std::time::Duration::from_secs(60);
    let quad = ["--set", "sim.vehicle=quad"];
    let dir = scratch("quad-refused");
    std::fs::create_dir_all(&dir).unwrap();
    let faulty = dir.join("faulty.toml");
    // The quad's sensor faults name its own components: θ is the planar vehicle's.
    let sensor = "kind = \"sensor_bias\"\nat = 0.5\nduration = 0.05\nstate = \"theta\"\nvalue = 0.1\n";
    std::fs::write(&faulty, format!("[sim]\nvehicle = \"quad\"\n[[faults]]\n{sensor}")).unwrap();
    let faulty = faulty.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["config", "--config", faulty], "faults[0].state"),
        (
            vec![
                "config",
                "--set",
                "sim.vehicle=quad",
                "--set",
                "quad_trajectory.radius=3",
                "--set",
                "quad_trajectory.omega=3",
            ],
            "N of thrust",
        ),
    ];
    for (args, says) in cases {
        let mut c = quadstep!();
        c.args(&args);
        let o = run(c, limit);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
        assert!(e.contains(says), "{args:?}: {e}");
    }
    // The ESC bridge drives the quad's four motors over MSP only (the 'D' and 'P' framings carry
    // two), and flies it on its simulated quad, not on a planar recording.
    let esc_cases: [(&[&str], &str); 2] =
        [(&["--protocol", "dshot600"], "esc.protocol"), (&["--source", "replay", "--replay", "/tmp"], "sim.vehicle")];
    for (extra, says) in esc_cases {
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_quadstep-esc-under-test"));
        c.args(["--instance", "quad-esc-refused", "--serial", "/nonexistent/ttyQS0", "--out"])
            .arg(scratch("quad-esc"))
            .args(quad)
            .args(extra);
        let o = run(c, limit);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "quadstep-esc {extra:?}: {e}");
        assert!(e.contains(says), "quadstep-esc {extra:?}: {e}");
    }
    // ibc flies the planar vehicle only: the quad's controller refuses it once it knows the plant.
    let ibc = common::Config::load(None, &["sim.vehicle=quad".into(), "controller.kind=ibc".into()]).unwrap();
    let e = ctrl_proc::quad::from_config(&ibc).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(e.contains("controller.kind"), "{e}");
}

/// `quadstep compare --vehicle quad` flies AIBC-6 and CPID-6 over two processes per seed and tables
/// them per axis: each row is its flights' plant reports (the truth), each flight the in-process
/// clock-master flight of its seed bit for bit, with the path and thrust figures drawn.
#[test]
fn compare_flies_the_quads_two_laws_over_two_processes_and_tables_them_per_axis() {
    use bench::sim::{fly_run, Keep};
    use common::config::ControllerKind;
    use integration::{json, quadstep, run, scratch, serial};
    let _g = serial();
    let out = scratch("quad-compare");
    let mut c = quadstep!();
    c.args(["compare", "--vehicle", "quad", "--seeds", "2", "--quiet", "--set", "sim.duration=1", "--out"]).arg(&out);
    let o = run(c, std::time::Duration::from_secs(240));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{text}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(text.contains("rmse_y [m]") && text.contains("AIBC-6") && text.contains("CPID-6"), "{text}");
    let md = std::fs::read_to_string(out.join("compare.md")).unwrap();
    let rows: Vec<&str> = md.lines().skip(2).collect();
    assert_eq!(rows.len(), 2, "{md}");
    for f in ["quad_path.png", "quad_path.svg", "quad_force.png", "quad_force.svg"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let mut cfg = common::Config::load(None, &["sim.vehicle=quad".into(), "sim.duration=1".into()]).unwrap();
    for (kind, label, row) in [(ControllerKind::Aibc, "AIBC-6", rows[0]), (ControllerKind::Cpid, "CPID-6", rows[1])] {
        assert!(row.starts_with(&format!("| {label} |")), "{row}");
        let mut xs = Vec::new();
        for seed in [1u64, 2] {
            let r = json(&out.join(format!("{}-seed{seed}/report.json", kind.name())));
            let m = &r["plant"]["metrics"];
            cfg.sim.seed = seed;
            let (one, _) = fly_run(&cfg, kind, Keep::Nothing).unwrap();
            let inproc = one.result.metrics;
            assert_eq!(m["rmse_x"].as_f64(), Some(inproc.rmse_x), "{label} seed {seed}");
            assert_eq!(m["rmse_y"].as_f64(), inproc.rmse_y, "{label} seed {seed}");
            assert_eq!(m["rmse_z"].as_f64(), Some(inproc.rmse_z), "{label} seed {seed}");
            xs.push(inproc.rmse_x);
        }
        // The row's x-RMSE is the mean of its seeds' as the plant measured them.
        let mean = format!("{:.5}", (xs[0] + xs[1]) / 2.0);
        assert!(row.split('|').nth(2).is_some_and(|c| c.trim().starts_with(&mean)), "{row} vs {mean}");
    }
}

/// A controller run by hand keeps its own config, not the plant's: it records the Vehicle it
/// flew (`vehicle.bin`), and `replay` flies that vehicle's law, the quad's here, bit for bit.
/// `quadstep sim` reads `sim.vehicle` from the config as `fly` does.
#[test]
fn a_controller_run_by_hand_against_the_quad_replays_from_the_vehicle_it_recorded() {
    use integration::{gentle, instance, quadstep, run, scratch, serial, wait_with_watchdog};
    let _g = serial();
    let limit = std::time::Duration::from_secs(120);
    let (inst, out) = (instance("quad-hand"), scratch("quad-hand"));
    let (p_out, c_out) = (out.join("plant"), out.join("ctrl"));
    let mut p = quadstep!();
    p.args(["plant", "--instance", &inst, "--out"]).arg(&p_out).args(gentle());
    p.args(["--set", "sim.vehicle=quad", "--set", "lockstep.pace=free", "--set", "sim.duration=1"]);
    let plant = p.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::piped()).spawn().unwrap();
    let mut c = quadstep!();
    // The controller's own config says nothing of the quad: it learns it from the wire.
    c.args(["ctrl", "--instance", &inst, "--out"]).arg(&c_out).args(gentle());
    let ctrl = c.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::piped()).spawn().unwrap();
    let (po, co) = (wait_with_watchdog(plant, limit), wait_with_watchdog(ctrl, limit));
    assert!(po.status.success(), "plant: {}", String::from_utf8_lossy(&po.stderr));
    assert!(co.status.success(), "ctrl: {}", String::from_utf8_lossy(&co.stderr));
    assert!(c_out.join("vehicle.bin").exists());
    let own = common::Config::load(Some(&c_out.join("config.toml")), &[]).unwrap();
    assert_eq!(own.sim.vehicle, common::vehicle::Kind::Planar, "the controller's own config is kept");
    let mut r = quadstep!();
    r.args(["replay", "--json"]).arg(&c_out);
    let o = run(r, limit);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!((v["identical"].as_bool(), v["commands"].as_u64()), (Some(true), Some(1001)), "{v}");

    let mut s = quadstep!();
    s.args(["sim", "--set", "sim.vehicle=quad", "--set", "sim.duration=1", "--json"]);
    let o = run(s, limit);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(rows.as_array().map(Vec::len), Some(4), "AIBC-6 and CPID-6 on both trajectories: {rows}");
}

/// The Rust SDK flies a law of your own for the quad (`ctrl_proc::serve_quad`): here AIBC-6 built
/// by the closure from the config it is handed (the plant's `[quad]` off the wire), against the
/// plant process, every tick answered; against a planar plant it refuses by name.
#[test]
fn the_rust_sdk_serves_a_quad_law_and_refuses_a_planar_plant() {
    use integration::{gentle, instance, quadstep, scratch, serial, wait_with_watchdog};
    let _g = serial();
    let limit = std::time::Duration::from_secs(120);
    let quiet = common::Config::load(
        None,
        &["realtime.pin=false".into(), "realtime.sched_fifo=false".into(), "realtime.mlockall=false".into()],
    )
    .unwrap();
    for (vehicle, ok) in [("quad", true), ("planar", false)] {
        let (inst, out) = (instance("quad-sdk"), scratch(&format!("quad-sdk-{vehicle}")));
        let mut p = quadstep!();
        p.args(["plant", "--instance", &inst, "--out"]).arg(&out).args(gentle());
        p.args(["--set", &format!("sim.vehicle={vehicle}"), "--set", "lockstep.pace=free", "--set", "sim.duration=1"]);
        let plant = p.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::piped()).spawn().unwrap();
        let opts = ctrl_proc::ServeOptions { config: quiet.clone(), ..ctrl_proc::ServeOptions::new(&inst) };
        let mut built_for = None;
        let got = ctrl_proc::serve_quad(&opts, |v, cfg| {
            built_for = Some((v.kind, cfg.quad.m));
            ctrl_proc::quad::law("aibc", cfg).unwrap()
        });
        if ok {
            let po = wait_with_watchdog(plant, limit);
            let run = got.unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(run.result.answered, 1001);
            assert_eq!(built_for, Some((common::wire::KIND_QUAD, common::quad::QuadParams::default().m)));
            assert!(po.status.success(), "plant: {}", String::from_utf8_lossy(&po.stderr));
            let r = integration::json(&out.join("plant.json"));
            assert_eq!(r["on_time"], 1001);
        } else {
            let e = got.err().map(|e| runtime::outcome::error_chain(&e)).unwrap_or_default();
            assert!(e.contains("vehicle.kind") && e.contains("planar"), "{e}");
            assert!(built_for.is_none(), "no law is built for a vehicle it does not fly");
            // The plant ends by itself, though the refusing controller's process (this test's)
            // lives on: its ports closed, it has left. Its handshake completes only once the
            // plant has read its greeting, so the plant is past that step: it finds the ports
            // gone either in the handshake or in the run, exit 3 both ways.
            let po = wait_with_watchdog(plant, limit);
            let pe = String::from_utf8_lossy(&po.stderr);
            assert_eq!(po.status.code(), Some(runtime::outcome::EXIT_PEER_DEAD as i32), "plant: {pe}");
            assert!(pe.contains("left during the handshake") || pe.contains("closed its ports"), "plant: {pe}");
        }
    }
}

/// `sim --vehicle quad` tables `[quad_trajectory]` too when the config sets one of its own: the
/// paper's pre-filtered step here, flown by both laws.
#[test]
fn the_quads_table_flies_the_configs_own_trajectory_too() {
    let cfg = common::Config::load(None, &["sim.vehicle=quad".into(), "quad_trajectory.kind=step".into()]).unwrap();
    let names: Vec<&str> = bench::quad::trajectories(&cfg).iter().map(|t| t.0).collect();
    assert_eq!(names, ["helix", "figure-8", "config: step"]);
    let default = common::Config::load(None, &["sim.vehicle=quad".into()]).unwrap();
    assert_eq!(bench::quad::trajectories(&default).len(), 2, "the default is the table's own helix");
    let short = common::Config { sim: common::config::SimConfig { duration: 0.5, ..cfg.sim.clone() }, ..cfg };
    let rows = table(&short, 1, &Conditions::of_config(&short), &LAWS, 1).unwrap();
    let step: Vec<_> = rows.iter().filter(|r| r.trajectory == "config: step").collect();
    assert_eq!(step.len(), 2, "AIBC-6 and CPID-6");
    assert!(step.iter().all(|r| r.rmse_mean.iter().all(|x| x.is_finite())));
}
