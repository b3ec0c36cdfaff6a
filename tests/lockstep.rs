//! The two processes for real over iceoryx2: determinism against the
//! in-process simulation, real-time accounting, both wait strategies, the
//! version refusal, no cross-talk, no allocation in the tick loops.

use std::time::Duration;

use bench::launcher::{resolve_config, FlyOptions};
use common::config::ControllerKind;
use common::metrics::TRACE_HEADER;
use integration::{
    assert_no_page_faults, assert_trace_is_the_in_process_flight, gentle, in_process_csv, instance, json, quadstep,
    run, scratch, serial, wait_with_watchdog,
};

const LIMIT: Duration = Duration::from_secs(180);

fn fly_cmd(test: &str, out: &std::path::Path, extra: &[&str]) -> std::process::Command {
    let mut c = quadstep!();
    c.args(["fly", "--instance", &instance(test), "--out"]).arg(out).args(gentle()).args(extra);
    c.args(["--timeout", "150"]);
    c
}

#[test]
fn free_pace_two_process_trace_equals_the_in_process_simulation_bit_for_bit() {
    let _g = serial();
    for kind in ControllerKind::ALL {
        for wait in ["block", "spin"] {
            let out = scratch(&format!("det-{}-{wait}", kind.name()));
            let o = run(
                fly_cmd(
                    "det",
                    &out,
                    &["--pace", "free", "--wait", wait, "--ticks", "2000", "--controller", kind.name()],
                ),
                LIMIT,
            );
            assert!(o.status.success(), "{kind:?} {wait}: {}", String::from_utf8_lossy(&o.stderr));
            assert_trace_is_the_in_process_flight(&out, kind, 2000, &format!("{kind:?} {wait}"));
            // The tick loops allocate nothing of their own: every allocation in steady
            // state is iceoryx2 0.10's one per loan (see transports::iox::IoxLink::send).
            let r = json(&out.join("report.json"));
            for side in ["plant", "ctrl"] {
                let a = r[side]["allocations_in_loop"].as_u64().unwrap();
                let l = r[side]["loans_in_loop"].as_u64().unwrap();
                assert!(l > 1000, "{side}: {l}");
                assert_eq!(a, l, "{side}: {a} allocations for {l} iceoryx2 loans");
                assert_no_page_faults(&r[side], &format!("{kind:?} {wait} {side}"));
            }
        }
    }
}

/// The options beyond the paper run inside the controller process from its own resolved config
/// (the observer on the samples only): two processes still equal the in-process flight bit for
/// bit, and the controller's loop still allocates nothing but iceoryx2's loans.
#[test]
fn observer_and_anti_windup_fly_the_same_bits_in_two_processes() {
    let _g = serial();
    let sets = ["controller.observer=kalman", "controller.kalman.compensate=true", "actuator.allocation=anti_windup"];
    for kind in [ControllerKind::Ibc, ControllerKind::Aibc] {
        let out = scratch(&format!("det-beyond-{}", kind.name()));
        let mut args = vec!["--pace", "free", "--wait", "block", "--ticks", "2000", "--controller", kind.name()];
        for s in &sets {
            args.extend(["--set", s]);
        }
        let o = run(fly_cmd("det-beyond", &out, &args), LIMIT);
        assert!(o.status.success(), "{kind:?}: {}", String::from_utf8_lossy(&o.stderr));
        let two = std::fs::read_to_string(out.join("trace.csv")).unwrap();
        let opts = FlyOptions {
            pace: Some(common::config::Pace::Free),
            ticks: Some(2000),
            controller: Some(kind),
            sets: sets.iter().map(|s| s.to_string()).collect(),
            ..Default::default()
        };
        let cfg = resolve_config(&opts).unwrap();
        assert_eq!(cfg.controller.observer, common::config::ObserverKind::Kalman);
        let one = in_process_csv(&opts, kind);
        assert_eq!(two.lines().count(), 2001, "{kind:?}");
        if two != one {
            let first = two.lines().zip(one.lines()).position(|(a, b)| a != b);
            panic!("{kind:?}: traces differ first at line {first:?}");
        }
        let r = json(&out.join("report.json"));
        let (a, l) = (r["ctrl"]["allocations_in_loop"].as_u64().unwrap(), r["ctrl"]["loans_in_loop"].as_u64().unwrap());
        assert_eq!(a, l, "ctrl: {a} allocations for {l} iceoryx2 loans");
    }
}

#[test]
fn realtime_run_accounts_for_every_tick_and_reports_five_histograms() {
    let _g = serial();
    let out = scratch("rt");
    let o = run(fly_cmd("rt", &out, &["--pace", "realtime", "--ticks", "1000", "--json"]), LIMIT);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let file = json(&out.join("report.json"));
    assert_eq!(r["ticks"], file["ticks"]);
    let (ticks, on_time, missed) =
        (r["ticks"].as_u64().unwrap(), r["on_time"].as_u64().unwrap(), r["deadline_misses"].as_u64().unwrap());
    assert_eq!(ticks, 1000);
    assert_eq!(on_time + missed, ticks, "every tick on time or missed");
    for side in ["plant", "ctrl"] {
        assert_no_page_faults(&file[side], &format!("real time, {side}"));
        // The deadline wait's spin runs the law's scratch copy (lockstep.warm_us) and each side
        // loans its next message ahead: still one allocation per iceoryx2 loan and none else.
        let (a, l) =
            (file[side]["allocations_in_loop"].as_u64().unwrap(), file[side]["loans_in_loop"].as_u64().unwrap());
        assert!(l > 500, "{side}: {l}");
        assert_eq!(a, l, "real time, {side}: {a} allocations for {l} iceoryx2 loans");
    }
    for h in ["compute", "round_trip", "one_way", "wake_lateness", "slack"] {
        let c = r["latency_ns"][h]["count"].as_u64().unwrap();
        assert!(c > 0, "{h} is empty");
        for p in ["p50", "p90", "p99", "p999", "max"] {
            assert!(r["latency_ns"][h][p].is_u64(), "{h}.{p}");
        }
    }
    // One wake-up per tick the plant did not skip (its own stalls under load: bounded lag).
    let skipped = r["plant"]["skipped_ticks"].as_u64().unwrap();
    assert_eq!(r["latency_ns"]["wake_lateness"]["count"].as_u64().unwrap(), ticks - skipped);
    assert_eq!(r["latency_ns"]["round_trip"]["count"].as_u64().unwrap(), on_time);
    for k in ["controller", "pace", "wait", "rmse_x", "rmse_z", "stale_commands"] {
        assert!(!r[k].is_null(), "{k}");
    }
    for k in ["pinned", "sched_fifo", "mlockall"] {
        assert!(r["realtime"][k].is_boolean(), "realtime.{k}");
    }
    // Each side says whether it held the PM QoS request (idle cores poll), granted or not.
    for side in ["plant", "ctrl"] {
        let g = &file["realtime"][side];
        assert!(g["cpu_dma_latency"].is_boolean(), "{side}: {g}");
        let said =
            g["notes"].as_array().unwrap().iter().any(|n| n.as_str().unwrap().starts_with("cpu_dma_latency 0 µs"));
        assert!(said, "{side}: the request's outcome is in the notes: {g}");
    }
    assert_eq!(r["pace"], "realtime");
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    assert_eq!(trace.lines().next().unwrap(), TRACE_HEADER);
    assert_eq!(trace.lines().count() as u64, ticks + 1);
}

/// At real time the controller's deadline wait warms a scratch copy of its law (`lockstep.warm_us`):
/// for every planar law, and with the Kalman observer, the copy allocates nothing either.
#[test]
fn every_planar_law_warmed_at_real_time_allocates_nothing_but_the_loans() {
    let _g = serial();
    for (kind, observer) in [("cpid", "none"), ("ibc", "none"), ("aibc", "kalman")] {
        let out = scratch(&format!("warm-{kind}-{observer}"));
        let obs = format!("controller.observer={observer}");
        let args = ["--pace", "realtime", "--ticks", "800", "--controller", kind, "--set", &obs, "--json"];
        let o = run(fly_cmd("warm", &out, &args), LIMIT);
        assert!(o.status.success(), "{kind} {observer}: {}", String::from_utf8_lossy(&o.stderr));
        let c = json(&out.join("ctrl.json"));
        let (a, l) = (c["allocations_in_loop"].as_u64().unwrap(), c["loans_in_loop"].as_u64().unwrap());
        assert!(l > 400, "{kind} {observer}: {l} loans");
        assert_eq!(a, l, "{kind} {observer}: {a} allocations for {l} iceoryx2 loans");
        assert_no_page_faults(&c, &format!("{kind} {observer} ctrl"));
    }
}

#[test]
fn both_wait_strategies_complete_a_free_run() {
    let _g = serial();
    for wait in ["spin", "block", "deadline"] {
        let out = scratch(&format!("wait-{wait}"));
        let o = run(fly_cmd("wait", &out, &["--pace", "free", "--wait", wait, "--ticks", "1500"]), LIMIT);
        assert!(o.status.success(), "{wait}: {}", String::from_utf8_lossy(&o.stderr));
        let r = json(&out.join("report.json"));
        assert_eq!(r["wait"], wait);
        assert_eq!(r["ticks"], 1500);
        assert_eq!(r["on_time"], 1500, "free pace never misses");
        assert_eq!(r["ctrl"]["answered"], 1500);
        // Either strategy flies the very same flight as the in-process simulation.
        let opts = FlyOptions { pace: Some(common::config::Pace::Free), ticks: Some(1500), ..Default::default() };
        let two = std::fs::read_to_string(out.join("trace.csv")).unwrap();
        assert!(two == in_process_csv(&opts, ControllerKind::Aibc), "{wait}: trace differs from the in-process flight");
    }
}

#[test]
fn a_peer_of_another_protocol_version_is_refused_at_start_up_naming_both_versions() {
    let _g = serial();
    let inst = instance("ver");
    let out = scratch("ver");
    let spawn = |role: &str, version: &str| {
        let mut c = quadstep!();
        c.args([role, "--instance", &inst, "--out"]).arg(&out).args(gentle());
        c.args(["--set", "lockstep.startup_timeout_ms=20000", "--protocol-version", version]);
        c.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).spawn().unwrap()
    };
    // A plant of protocol v2 (the planar-only layout) against this build's v3 controller.
    let plant = spawn("plant", "2");
    let ctrl = spawn("ctrl", "3");
    let (p, c) = (wait_with_watchdog(plant, LIMIT), wait_with_watchdog(ctrl, LIMIT));
    let (pe, ce) = (String::from_utf8_lossy(&p.stderr), String::from_utf8_lossy(&c.stderr));
    assert_eq!(p.status.code(), Some(runtime::outcome::EXIT_STARTUP as i32), "plant: {pe}");
    assert_eq!(c.status.code(), Some(runtime::outcome::EXIT_STARTUP as i32), "ctrl: {ce}");
    assert!(pe.contains("v2") && pe.contains("v3") && pe.contains("protocol"), "plant said: {pe}");
    assert!(ce.contains("v3") && ce.contains("v2"), "ctrl said: {ce}");
    assert!(!out.join("trace.csv").exists(), "no tick may run");
}

#[test]
fn two_instances_side_by_side_never_cross_talk() {
    let _g = serial();
    let (a, b) = (scratch("xa"), scratch("xb"));
    fn args(seed: &'static str) -> [&'static str; 8] {
        ["--pace", "free", "--wait", "block", "--ticks", "3000", "--set", seed]
    }
    let ca = fly_cmd("xa", &a, &args("sim.seed=11"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let cb = fly_cmd("xb", &b, &args("sim.seed=12"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let (oa, ob) = (wait_with_watchdog(ca, LIMIT), wait_with_watchdog(cb, LIMIT));
    assert!(
        oa.status.success() && ob.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&oa.stderr),
        String::from_utf8_lossy(&ob.stderr)
    );
    for (dir, seed) in [(&a, 11u64), (&b, 12u64)] {
        let two = std::fs::read_to_string(dir.join("trace.csv")).unwrap();
        let opts = FlyOptions {
            pace: Some(common::config::Pace::Free),
            ticks: Some(3000),
            sets: vec![format!("sim.seed={seed}")],
            ..Default::default()
        };
        assert_eq!(two, in_process_csv(&opts, ControllerKind::Aibc), "seed {seed}: the run saw the other's traffic");
        let r = json(&dir.join("report.json"));
        assert_eq!(r["on_time"], 3000);
        assert_eq!(r["stale_commands"], 0);
        assert_eq!(r["plant"]["rejected"]["future_tick"], 0);
    }
}
