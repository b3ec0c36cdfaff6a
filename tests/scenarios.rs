//! Scenarios: each fault does what it says, asserted from the plant's truth and tick accounting
//! (never from the faults' own counts alone); a scenario flies the same bit for bit in-process
//! and over two processes; a real SIGSTOP stall at real-time pace; the speed factor; and
//! `quadstep test`, whose JUnit XML a JUnit reader that is not ours (Python's `junitparser`) reads.

use std::path::{Path, PathBuf};
use std::time::Duration;

use bench::sim::{fly_run, Keep};
use common::config::Config;
use common::faults::{FaultConfig, FaultKind, StateField};
use common::wire::{FLAG_FAULT, FLAG_HELD};
use integration::{gentle, instance, json, quadstep, run, scratch, serial};
use runtime::outcome::PlantResult;
use runtime::record::PlantRecord;

const LIMIT: Duration = Duration::from_secs(240);

fn cfg(sets: &[&str], faults: Vec<FaultConfig>) -> Config {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let mut c = Config::from_toml_str_with("", &sets).unwrap();
    c.faults = faults;
    c.validate().unwrap();
    c
}

fn records(c: &Config) -> (PlantResult, Vec<PlantRecord>) {
    let (run, _) = fly_run(c, c.controller.kind, Keep::Trace).unwrap();
    (run.result, run.record)
}

fn fault(kind: FaultKind, at: f64, duration: f64) -> FaultConfig {
    FaultConfig::new(kind, at, Some(duration))
}

fn sensor(kind: FaultKind, state: StateField, value: Option<f64>, at: f64, duration: f64) -> FaultConfig {
    FaultConfig { state: Some(state), value, ..fault(kind, at, duration) }
}

fn held_ticks(rec: &[PlantRecord]) -> Vec<u64> {
    rec.iter().filter(|t| t.truth.header.flags & FLAG_HELD != 0).map(|t| t.truth.header.tick).collect()
}

fn ticks_in(ranges: &[std::ops::Range<u64>]) -> Vec<u64> {
    ranges.iter().flat_map(|r| r.clone()).collect()
}

#[test]
fn sensor_faults_change_the_reading_and_only_the_reading_inside_their_windows() {
    let c = cfg(
        &["noise.enabled=false", "sim.duration=2.0"],
        vec![
            sensor(FaultKind::SensorBias, StateField::Z, Some(0.25), 0.5, 0.1),
            sensor(FaultKind::SensorStuck, StateField::X, None, 0.8, 0.1),
            sensor(FaultKind::SensorDrift, StateField::Theta, Some(0.5), 1.1, 0.1),
            sensor(FaultKind::SensorDropout, StateField::Position, None, 1.4, 0.1),
        ],
    );
    let (r, rec) = records(&c);
    assert_eq!((r.ticks, r.on_time), (2001, 2001), "a reading fault costs no tick: {r:?}");
    let inside = |k: u64, a: u64| (a..a + 100).contains(&k);
    for t in &rec {
        let k = t.truth.header.tick;
        let (y, x) = (t.sample.state(), t.truth.state());
        let any = inside(k, 500) || inside(k, 800) || inside(k, 1100) || inside(k, 1400);
        assert_eq!(t.truth.header.flags & FLAG_FAULT != 0, any, "tick {k}: the truth flags the fault's ticks");
        match k {
            _ if inside(k, 500) => assert!((y.z - x.z - 0.25).abs() < 1e-12, "tick {k}: bias {} vs {}", y.z, x.z),
            _ if inside(k, 1400) => assert!(y.z.is_nan() && y.x.is_nan(), "tick {k}: no position fix"),
            _ => assert_eq!(y.z, x.z, "tick {k}"),
        }
        if inside(k, 800) {
            assert_eq!(y.x, rec[800].truth.state().x, "tick {k}: stuck at the onset's reading");
        } else if !inside(k, 1400) {
            assert_eq!(y.x, x.x, "tick {k}");
        }
        if inside(k, 1100) {
            let want = x.theta + 0.5 * (k - 1100) as f64 * 1e-3;
            assert!((y.theta - want).abs() < 1e-12, "tick {k}: drift {} vs {want}", y.theta);
        } else {
            assert_eq!(y.theta, x.theta, "tick {k}");
        }
    }
    // The stuck reading was a lie: the vehicle itself moved meanwhile.
    assert!((rec[800].truth.state().x - rec[899].truth.state().x).abs() > 1e-6, "x moved under the stuck sensor");
    assert!(rec.iter().all(|t| t.truth.state().x.is_finite() && t.truth.state().z.is_finite()), "the flight went on");
    assert_eq!(r.faults.fault_ticks, 400);
}

#[test]
fn sensor_noise_is_scaled_around_the_truth() {
    let base = cfg(&["sim.duration=1.0"], vec![]);
    let c = cfg(
        &["sim.duration=1.0"],
        vec![
            sensor(FaultKind::SensorNoise, StateField::All, Some(0.0), 0.3, 0.1),
            sensor(FaultKind::SensorNoise, StateField::Z, Some(3.0), 0.6, 0.1),
        ],
    );
    let ((_, b), (_, rec)) = (records(&base), records(&c));
    let noise = |t: &PlantRecord| t.sample.state().z - t.truth.state().z;
    let mut scaled = 0;
    for (k, (t, t0)) in rec.iter().zip(&b).enumerate() {
        let (y, x) = (t.sample.state(), t.truth.state());
        if (300..400).contains(&k) {
            assert_eq!(
                (y.x, y.z, y.theta, y.xdot, y.zdot, y.thetadot),
                (x.x, x.z, x.theta, x.xdot, x.zdot, x.thetadot)
            );
        } else if (600..700).contains(&k) {
            // The same draw of the noise (the same seed), three times as large.
            assert!((noise(t) - 3.0 * noise(t0)).abs() < 1e-9, "tick {k}: {} vs 3·{}", noise(t), noise(t0));
            scaled += usize::from(noise(t0).abs() > 1e-6);
        } else {
            assert!((noise(t) - noise(t0)).abs() < 1e-9, "tick {k}: the noise is the config's outside the windows");
        }
    }
    assert!(scaled > 50, "the noise was there to be scaled: {scaled}");
}

#[test]
fn rotor_faults_take_thrust_and_a_gust_pushes_the_vehicle_as_the_truth_shows() {
    let sets = ["sim.duration=2.0"];
    let base = cfg(&sets, vec![]);
    let act = common::Actuator::new(&base.plant);
    let c = cfg(
        &sets,
        vec![
            FaultConfig { rotor: Some(1), value: Some(0.3), ..fault(FaultKind::RotorLoss, 0.5, 0.2) },
            FaultConfig { rotor: Some(2), ..fault(FaultKind::RotorStop, 1.0, 0.01) },
        ],
    );
    let ((_, b), (r, rec)) = (records(&base), records(&c));
    assert_eq!(r.on_time, 2001);
    for t in &rec {
        let k = t.truth.header.tick;
        let (w1, w2) = (t.truth.omega[0], t.truth.omega[1]);
        let share = match k {
            500..700 => [0.7, 1.0],
            1000..1010 => [1.0, 0.0],
            _ => [1.0, 1.0],
        };
        // What the plant applied: the rotors' speeds, and the wrench they truly gave, (2) with
        // each rotor's thrust c_T·Ω² scaled by its share.
        let (c_t, l) = (base.plant.c_t, base.plant.l);
        let (t1, t2) = (c_t * w1 * w1 * share[0], c_t * w2 * w2 * share[1]);
        assert!((t.truth.f - (t1 + t2)).abs() <= 1e-12 * t.truth.f.abs().max(1.0), "tick {k}: F {}", t.truth.f);
        assert!(
            (t.truth.torque[1] - l * (t1 - t2)).abs() <= 1e-12 * t.truth.f.abs().max(1.0),
            "tick {k}: M {}",
            t.truth.torque[1]
        );
        if share != [1.0, 1.0] {
            assert!(t.truth.f < act.wrench(w1, w2).f, "tick {k}: less thrust than the speeds give");
        }
    }
    // The truth is the fault-free flight's up to the first fault and leaves it after one tick.
    let same = |a: &PlantRecord, z: &PlantRecord| {
        (a.truth.state().x, a.truth.state().z, a.truth.state().theta)
            == (z.truth.state().x, z.truth.state().z, z.truth.state().theta)
    };
    let first = rec.iter().zip(&b).position(|(a, z)| !same(a, z));
    assert_eq!(first, Some(501));

    let gust = cfg(&sets, vec![FaultConfig { force: Some([2.0, 0.0, 0.0]), ..fault(FaultKind::Gust, 1.0, 0.05) }]);
    let (_, g) = records(&gust);
    let first = g.iter().zip(&b).position(|(a, z)| !same(a, z));
    assert_eq!(first, Some(1001), "a gust from t = 1 s acts over [1, 1.001)");
    assert_eq!(
        (g[1000].truth.f, g[1000].truth.torque[1]),
        (b[1000].truth.f, b[1000].truth.torque[1]),
        "the rotors gave the same"
    );
    assert!(
        g[1050].truth.state().x > b[1050].truth.state().x + 1e-5,
        "pushed towards +x: {} vs {}",
        g[1050].truth.state().x,
        b[1050].truth.state().x
    );
}

#[test]
fn link_faults_cost_exactly_their_ticks_and_the_truth_says_which() {
    let c = cfg(
        &["noise.enabled=false", "sim.duration=3.0"],
        vec![
            fault(FaultKind::DropSamples, 0.5, 0.01),
            fault(FaultKind::DropCommands, 1.0, 0.01),
            FaultConfig { ticks: Some(5), ..fault(FaultKind::DelaySamples, 1.5, 0.1) },
            FaultConfig { ticks: Some(3), ..fault(FaultKind::DelayCommands, 2.0, 0.01) },
        ],
    );
    let (r, rec) = records(&c);
    // The same flight without the command delay, to tell what the delay did.
    let mut base = c.clone();
    base.faults.pop();
    let (_, b) = records(&base);
    assert_eq!(held_ticks(&rec), ticks_in(&[500..510, 1000..1010, 2000..2010]));
    assert_eq!((r.deadline_misses, r.on_time), (30, 3001 - 30), "{r:?}");
    assert_eq!(r.failsafe_entries, 0, "10 misses in a row are fewer than failsafe.after_misses");
    // A delayed command is flown when it arrives: up to the delay the flight is the one without
    // it, so what the rotors turned at 2003 is what the controller answered at 2000 there.
    assert_eq!(rec[1999].truth.state().x, b[1999].truth.state().x);
    for k in 2000..2003usize {
        assert_eq!(
            (rec[k].truth.omega[0], rec[k].truth.omega[1]),
            (rec[1999].truth.omega[0], rec[1999].truth.omega[1]),
            "tick {k}: held"
        );
    }
    assert_eq!((rec[2003].truth.omega[0], rec[2003].truth.omega[1]), (b[2000].truth.omega[0], b[2000].truth.omega[1]));
    assert_eq!(r.stale_commands, 0, "a late command is applied, not dropped");
    for k in 1500..1600usize {
        assert_eq!(rec[k].sample.header.tick, k as u64);
        assert_eq!(rec[k].sample.state().x, rec[k - 5].truth.state().x, "tick {k}: the reading of tick {}", k - 5);
    }
    assert_eq!(rec[1600].sample.state().x, rec[1600].truth.state().x);
    let f = r.faults;
    assert_eq!((f.samples_dropped, f.commands_lost, f.commands_delayed, f.commands_applied_late), (10, 10, 10, 10));
}

#[test]
fn a_stalled_or_killed_controller_at_free_pace_misses_its_ticks_and_the_failsafe_acts() {
    let c = cfg(
        &["sim.duration=2.0"],
        vec![fault(FaultKind::ControllerStall, 0.5, 0.05), FaultConfig::new(FaultKind::ControllerKill, 1.5, None)],
    );
    let (r, rec) = records(&c);
    assert_eq!(held_ticks(&rec), ticks_in(&[500..550, 1500..2001]));
    assert_eq!(r.deadline_misses, 50 + 501);
    // failsafe.after_misses = 20: the 20th miss in a row starts it; the first answer ends it.
    assert_eq!(r.failsafe_entered_at, vec![519, 1519]);
    assert_eq!(r.failsafe_left_at, vec![550]);
    assert!(r.in_failsafe_at_end);
    assert_eq!(r.faults.signals_sent, 0, "at free pace a stall is flown as samples not sent, no signal");
    assert_eq!(r.faults.samples_dropped, 50 + 501);
    assert!(rec.iter().all(|t| t.truth.state().z.is_finite()));
}

#[test]
fn the_plants_own_failsafe_flies_on_the_last_reading_through_a_dropout() {
    // Commands lost for 0.3 s (the failsafe descends on the readings) and θ read as NaN inside.
    let c = cfg(
        &["sim.duration=4.0"],
        vec![
            fault(FaultKind::DropCommands, 3.0, 0.3),
            sensor(FaultKind::SensorDropout, StateField::Theta, None, 3.05, 0.2),
        ],
    );
    let act = common::Actuator::new(&c.plant);
    let (r, rec) = records(&c);
    assert_eq!(r.failsafe_entries, 1, "{r:?}");
    for t in &rec[3050..3250] {
        assert!(t.sample.state().theta.is_nan());
        let idle = t.truth.omega[0] <= act.omega_min + 1e-9 && t.truth.omega[1] <= act.omega_min + 1e-9;
        assert!(!idle, "tick {}: the failsafe cut the rotors on a NaN reading", t.truth.header.tick);
        assert!(t.truth.f > 0.5 * c.plant.m * c.plant.g, "tick {}: F = {}", t.truth.header.tick, t.truth.f);
    }
}

/// `quadstep fly --config` with `c` written to a scratch folder for `test`: the folder and the output.
fn fly_config(test: &str, c: &Config) -> (PathBuf, std::process::Output) {
    let out = scratch(test);
    let file = out.join("scenario-config.toml");
    std::fs::write(&file, c.to_toml()).unwrap();
    let mut cmd = quadstep!();
    cmd.args(["fly", "--instance", &instance(test), "--timeout", "200", "--quiet", "--config"])
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .args(gentle());
    (out, run(cmd, LIMIT))
}

#[test]
fn a_scenario_flies_the_same_bit_for_bit_in_process_and_over_two_processes() {
    let _g = serial();
    let c = cfg(
        &["sim.duration=1.999", "lockstep.pace=free"],
        vec![
            sensor(FaultKind::SensorBias, StateField::X, Some(0.05), 0.2, 0.1),
            sensor(FaultKind::SensorNoise, StateField::Z, Some(4.0), 0.3, 0.2),
            sensor(FaultKind::SensorDropout, StateField::Theta, None, 0.4, 0.02),
            FaultConfig { rotor: Some(2), value: Some(0.2), ..fault(FaultKind::RotorLoss, 0.6, 0.3) },
            fault(FaultKind::DropSamples, 0.9, 0.005),
            FaultConfig { ticks: Some(4), ..fault(FaultKind::DelaySamples, 1.0, 0.2) },
            FaultConfig { ticks: Some(2), ..fault(FaultKind::DelayCommands, 1.25, 0.005) },
            fault(FaultKind::ControllerStall, 1.3, 0.03),
            FaultConfig { force: Some([0.5, -0.5, 0.01]), ..fault(FaultKind::Gust, 1.5, 0.1) },
        ],
    );
    let (out, o) = fly_config("scen-det", &c);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (one, rec) = records(&c);
    let two: Vec<PlantRecord> = runtime::record::read(&out.join("plant_record.bin")).unwrap();
    assert_eq!(two.len(), rec.len());
    for (a, b) in two.iter().zip(&rec) {
        let k = a.truth.header.tick;
        // Stamps are the wall clock's over two processes and 0 in-process; everything else agrees.
        assert_eq!(a.truth.header.flags, b.truth.header.flags, "tick {k}");
        assert_eq!(
            (
                a.truth.state().x,
                a.truth.state().z,
                a.truth.state().theta,
                a.truth.f,
                a.truth.torque[1],
                a.truth.omega[0],
                a.truth.omega[1]
            ),
            (
                b.truth.state().x,
                b.truth.state().z,
                b.truth.state().theta,
                b.truth.f,
                b.truth.torque[1],
                b.truth.omega[0],
                b.truth.omega[1]
            ),
            "tick {k}"
        );
        let (ya, yb) = (a.sample.state(), b.sample.state());
        assert!(ya == yb || (ya.theta.is_nan() && yb.theta.is_nan()), "tick {k}: {ya:?} vs {yb:?}");
    }
    let plant = json(&out.join("plant.json"));
    let f = one.faults;
    assert_eq!(plant["faults"]["commands_lost"], f.commands_lost, "{plant}");
    assert_eq!(plant["faults"]["samples_dropped"], f.samples_dropped);
    assert_eq!(plant["deadline_misses"], one.deadline_misses);
    assert_eq!(plant["stale_commands"], one.stale_commands);
    assert_eq!((f.samples_dropped, f.commands_delayed, f.commands_applied_late), (5 + 30, 5, 5), "{f:?}");
    assert_eq!(plant["faults"]["commands_applied_late"], f.commands_applied_late);
}

#[test]
fn a_controller_stall_at_real_time_pace_is_a_real_sigstop_and_the_controller_comes_back() {
    let _g = serial();
    let c = cfg(&["sim.duration=1.499", "lockstep.pace=realtime"], vec![fault(FaultKind::ControllerStall, 0.5, 0.1)]);
    let (out, o) = fly_config("scen-stall", &c);
    assert!(o.status.success(), "both processes end well: {}", String::from_utf8_lossy(&o.stderr));
    let plant = json(&out.join("plant.json"));
    assert_eq!(plant["faults"]["signals_sent"], 2, "SIGSTOP at 0.5 s, SIGCONT at 0.6 s: {plant}");
    assert_eq!(plant["faults"]["samples_dropped"], 0, "a real stall needs no emulation");
    let rec: Vec<PlantRecord> = runtime::record::read(&out.join("plant_record.bin")).unwrap();
    // What holds whatever else the machine does: a stopped controller answers nothing (the
    // signal lands before its sample, bar a tick of race), so the window's ticks are held, the
    // failsafe starts within it, and the controller, let go, takes over again.
    let held_in = held_ticks(&rec).iter().filter(|k| (500..600).contains(*k)).count();
    assert!(held_in >= 98, "held in the stall: {held_in} of 100");
    let left: Vec<u64> = serde_json::from_value(plant["failsafe_left_at"].clone()).unwrap();
    // Twenty ticks without a command put the plant in failsafe, whenever the misses began.
    assert!(rec[525].truth.header.flags & common::wire::FLAG_FAILSAFE != 0, "failsafe in the stall");
    assert!(left.iter().any(|k| *k >= 600), "the controller took over after SIGCONT: {left:?}");
    let report = json(&out.join("report.json"));
    assert_eq!(report["ctrl_exit"], 0, "the controller ended well: {}", report["processes"]);
}

#[test]
fn at_speed_two_the_flight_is_the_free_pace_flight_until_a_tick_is_missed() {
    let _g = serial();
    let free = cfg(&["sim.duration=0.999"], vec![]);
    let (_, want) = records(&free);
    for speed in ["2", "0.5"] {
        let out = scratch(&format!("scen-speed-{speed}"));
        let mut cmd = quadstep!();
        cmd.args(["fly", "--pace", "realtime", "--ticks", "1000", "--quiet", "--timeout", "200"])
            .args(["--instance", &instance("scen-speed"), "--set", &format!("lockstep.speed={speed}"), "--out"])
            .arg(&out)
            .args(gentle());
        let o = run(cmd, LIMIT);
        assert!(o.status.success(), "speed {speed}: {}", String::from_utf8_lossy(&o.stderr));
        let rec: Vec<PlantRecord> = runtime::record::read(&out.join("plant_record.bin")).unwrap();
        assert_eq!(rec.len(), 1000);
        // Until the first tick without a fresh command, the very same flight, bit for bit.
        let first_miss = rec.iter().position(|t| t.truth.header.flags & FLAG_HELD != 0).unwrap_or(rec.len());
        if first_miss < 100 {
            eprintln!("speed {speed}: a tick was missed at {first_miss}: only that prefix is compared");
        }
        for k in 0..first_miss {
            let (a, b) = (&rec[k].truth, &want[k].truth);
            assert_eq!((a.state, a.omega), (b.state, b.omega), "speed {speed} tick {k}");
        }
        // The samples are published on the scaled clock: their median spacing is h / speed, not h.
        // (A skipped tick publishes no sample: its stamp is 0.) Only that the speed was applied is
        // asserted, not how precisely a loaded machine keeps it: a plant catching up after a stall
        // publishes closer than h / speed (measured: a median of 445 µs for 500 µs under the
        // suite's load), a stalled one further apart; h itself would be 2 × h / speed.
        let mut gaps: Vec<u64> = rec
            .windows(2)
            .filter(|w| w[0].sample.header.stamp_ns > 0 && w[1].sample.header.stamp_ns > 0)
            .map(|w| w[1].sample.header.stamp_ns.saturating_sub(w[0].sample.header.stamp_ns))
            .collect();
        gaps.sort_unstable();
        let median = gaps[gaps.len() / 2] as f64;
        let period = 1e6 / speed.parse::<f64>().unwrap();
        assert!(
            median > 0.5 * period && median < 1.5 * period,
            "speed {speed}: median gap {median} ns, period {period} ns"
        );
        assert_eq!(json(&out.join("plant.json"))["on_time"].as_u64().unwrap() + held_ticks(&rec).len() as u64, 1000);
    }
}

fn scenario_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios")
}

#[test]
fn quadstep_test_runs_the_shipped_scenarios_and_only_the_papers_cpid_and_ibc_fail() {
    let _g = serial();
    let out = scratch("scen-shipped");
    let mut cmd = quadstep!();
    cmd.arg("test").arg(scenario_dir()).args(["--jobs", "2", "--out"]).arg(&out).arg("--junit").arg(out.join("j.xml"));
    let o = run(cmd, LIMIT);
    let stdout = String::from_utf8_lossy(&o.stdout);
    // CPID and IBC lose altitude in the paper's noisy flight here (docs/paper.md, "Table 3 analogue"):
    // their scenarios say so, and the command fails for them.
    assert_eq!(o.status.code(), Some(1), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    let shipped = std::fs::read_dir(scenario_dir())
        .unwrap()
        .filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "toml"))
        .count();
    assert!(shipped >= 7, "the paper's three and the four faults");
    assert!(stdout.contains(&format!("{} of {shipped} runs passed", shipped - 2)), "{stdout}");
    let report = json(&out.join("test.json"));
    let runs = report["runs"].as_array().unwrap();
    assert_eq!(runs.len(), shipped);
    for r in runs {
        let failed: Vec<&str> = r["checks"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|c| c["pass"] == false)
            .map(|c| c["name"].as_str().unwrap())
            .collect();
        match r["scenario"].as_str().unwrap() {
            "table3_cpid" | "table3_ibc" => assert!(failed.contains(&"diverged"), "{r}"),
            _ => assert!(failed.is_empty() && r["error"].is_null(), "{r}"),
        }
    }
}

#[test]
fn quadstep_test_fails_on_a_failing_criterion_and_its_junit_reads_in_junitparser() {
    let _g = serial();
    let dir = scratch("scen-junit");
    let good = "name = \"hover_ok\"\n[config.sim]\nduration = 1.0\n[criteria]\nrmse_z_max = 1.0\nfailsafe = false\n";
    let bad = "name = \"too_strict\"\ndescription = \"x within a micrometre <always fails>\"\n[config.sim]\nduration = 1.0\n\
               [[faults]]\nkind = \"drop_commands\"\nat = 0.5\nduration = 0.05\n[criteria]\nrmse_x_max = 1e-6\nfailsafe = false\n";
    std::fs::write(dir.join("a.toml"), good).unwrap();
    std::fs::write(dir.join("b.toml"), bad).unwrap();
    let junit = dir.join("out.xml");
    let mut cmd = quadstep!();
    cmd.arg("test").arg(dir.join("a.toml")).arg(dir.join("b.toml"));
    cmd.args(["--repeat", "2", "--seeds", "3..5", "--out"]).arg(dir.join("runs")).arg("--junit").arg(&junit);
    let o = run(cmd, LIMIT);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(o.status.code(), Some(1), "a failing criterion fails the command: {stdout}");
    assert!(stdout.contains("FAIL rmse_x") && stdout.contains("failsafe_entries"), "{stdout}");
    assert!(stdout.contains("4 of 8 runs passed"), "{stdout}");
    assert!(dir.join("runs/too_strict/seed-4-run-1/trace.csv").is_file(), "a failing run keeps its trace");

    let Some(py) = std::env::var_os("QUADSTEP_PYTHON") else {
        eprintln!("SKIPPED the JUnit reader: QUADSTEP_PYTHON is not set (CI sets it, with junitparser)");
        return;
    };
    let script = r#"
import json, sys
from junitparser import JUnitXml, Failure, Error
xml = JUnitXml.fromfile(sys.argv[1])
out = []
for suite in xml:
    for case in suite:
        res = [{"kind": type(r).__name__, "message": r.message} for r in case.result if isinstance(r, (Failure, Error))]
        out.append({"suite": suite.name, "name": case.name, "classname": case.classname, "results": res})
print(json.dumps({"tests": xml.tests, "failures": xml.failures, "errors": xml.errors, "cases": out}))
"#;
    let o = std::process::Command::new(py).arg("-c").arg(script).arg(&junit).output().unwrap();
    assert!(o.status.success(), "junitparser: {}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!((j["tests"].as_u64(), j["failures"].as_u64(), j["errors"].as_u64()), (Some(8), Some(4), Some(0)), "{j}");
    let cases = j["cases"].as_array().unwrap();
    let failing: Vec<&serde_json::Value> =
        cases.iter().filter(|c| !c["results"].as_array().unwrap().is_empty()).collect();
    assert_eq!(failing.len(), 4);
    for c in failing {
        assert_eq!(c["suite"], "too_strict");
        let m = c["results"][0]["message"].as_str().unwrap();
        assert!(m.contains("rmse_x = ") && m.contains("≤ 0.000001") && m.contains("failsafe_entries"), "{m}");
    }
    let names: Vec<&str> =
        cases.iter().filter(|c| c["suite"] == "hover_ok").map(|c| c["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["seed 3 run 0", "seed 3 run 1", "seed 4 run 0", "seed 4 run 1"]);
}

#[test]
fn a_bad_scenario_is_refused_by_file_and_field_before_anything_flies() {
    let dir = scratch("scen-bad");
    for (text, field, allowed) in [
        ("[criteria]\nrmse_q_max = 1\n", "rmse_q_max", "unknown field"),
        ("[[faults]]\nkind = \"rotor_loss\"\nat = 1.0\nrotor = 1\nvalue = 2.0\n", "faults[0].value", "(0, 1]"),
        ("[[faults]]\nkind = \"sensor_bias\"\nat = 1.0\nvalue = 2.0\n", "faults[0].state", "position"),
        ("[[faults]]\nkind = \"warp\"\nat = 1.0\n", "faults[0].kind", "rotor_loss"),
        ("[criteria]\nrecover_within = 1.0\nrecover_band = 0.1\n", "criteria.recover_within", "no fault"),
        ("colour = \"red\"\n", "colour", "criteria"),
    ] {
        let f = dir.join("s.toml");
        std::fs::write(&f, text).unwrap();
        let o = run(
            {
                let mut c = quadstep!();
                c.arg("test").arg(&f).arg("--out").arg(dir.join("runs"));
                c
            },
            LIMIT,
        );
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{text}: {e}");
        assert!(e.contains("s.toml") && e.contains(field) && e.contains(allowed), "{text}: {e}");
    }
}
