//! The launcher when a process dies or refuses: `quadstep fly` (and `soak`, `compare`) with its
//! controller or its plant killed mid-run write `report.json` with the dead side marked and the
//! outputs of the side that lived, and exit 3; a process that refuses to start makes the launcher
//! exit 4 with that process's reason.
//!
//! Every child runs under a watchdog (and is killed with its children if a test fails); tests
//! synchronise on the truth stream (`wait_for_tick`), never on sleeps, and assert accounting and
//! behaviour, never wall-clock maxima.

use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::Duration;

use integration::{children_of, gentle, instance, json, quadstep, scratch, serial, wait_for_tick, wait_with_watchdog};

const LIMIT: Duration = Duration::from_secs(180);

/// A child that is killed (with its own children) when the test ends before it was waited for.
struct Guard(Option<Child>);

impl Guard {
    fn new(child: Child) -> Self {
        Self(Some(child))
    }

    fn pid(&self) -> u32 {
        self.0.as_ref().map_or(0, |c| c.id())
    }

    fn take(&mut self) -> Child {
        self.0.take().expect("child already taken")
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            for pid in children_of(c.id()) {
                signal(pid, libc::SIGKILL);
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn signal(pid: u32, sig: i32) {
    // SAFETY: signalling a process of this test (a child, or a child of the launcher we started).
    unsafe { libc::kill(pid as libc::pid_t, sig) };
}

/// The command line of a process, one argument per element.
fn cmdline(pid: u32) -> Vec<String> {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .map(|b| {
            b.split(|&c| c == 0).filter(|a| !a.is_empty()).map(|a| String::from_utf8_lossy(a).into_owned()).collect()
        })
        .unwrap_or_default()
}

/// The launcher's child in `role` (`plant` or `ctrl`): its pid and its `--instance`.
fn role_child(launcher: u32, role: &str) -> (u32, String) {
    let found = children_of(launcher).into_iter().find_map(|pid| {
        let args = cmdline(pid);
        if args.get(1).map(String::as_str) != Some(role) {
            return None;
        }
        let inst = args.iter().position(|a| a == "--instance").and_then(|i| args.get(i + 1)).cloned()?;
        Some((pid, inst))
    });
    found.unwrap_or_else(|| panic!("no `{role}` child of the launcher (pid {launcher})"))
}

/// Polls (1 ms) until the launcher has a child in `role`: the event the soak and compare tests
/// synchronise on, because those commands choose their own instance.
fn wait_for_role_child(launcher: u32, role: &str) -> (u32, String) {
    let start = std::time::Instant::now();
    loop {
        let hit = children_of(launcher).into_iter().find(|&pid| cmdline(pid).get(1).map(String::as_str) == Some(role));
        if hit.is_some() {
            return role_child(launcher, role);
        }
        assert!(start.elapsed() < LIMIT, "no `{role}` child of the launcher within {LIMIT:?}");
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn spawn(args: &[&str], out: &Path, extra: &[&str]) -> Guard {
    let mut c = quadstep!();
    c.args(args).arg("--out").arg(out).args(gentle()).args(extra);
    Guard::new(c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap())
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// Messages per MCAP topic.
fn mcap_counts(path: &Path) -> std::collections::BTreeMap<String, u64> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut counts = std::collections::BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        *counts.entry(m.unwrap().channel.topic.clone()).or_default() += 1;
    }
    counts
}

fn exists(out: &Path, f: &str) -> bool {
    out.join(f).metadata().map(|m| m.len() > 0).unwrap_or(false)
}

/// A report of a run whose controller was SIGKILLed mid-flight and whose plant flew on to the end.
fn assert_dead_controller_report(out: &Path, ticks: u64) -> serde_json::Value {
    let r = json(&out.join("report.json"));
    let host = &r["host"];
    assert!(host["kernel"]["release"].is_string(), "the host is known whatever died: {r:#}");
    assert!(host["rt_throttling"]["period_us"].is_i64() && host["rights"]["euid"].is_u64(), "{host}");
    let ctrl = &r["processes"]["ctrl"];
    assert_eq!(ctrl["signal"], "SIGKILL", "{r:#}");
    assert_eq!(ctrl["killed_by_launcher"], false, "{r:#}");
    assert_eq!(ctrl["died"], true, "{r:#}");
    assert_eq!(ctrl["result_missing"], true, "{r:#}");
    assert!(ctrl["exit_code"].is_null(), "{r:#}");
    assert!(r["ctrl"].is_null(), "no controller results are made up: {r:#}");
    for h in ["compute", "one_way"] {
        assert!(r["latency_ns"][h].is_null(), "{h} was only measured by the dead controller: {r:#}");
    }
    assert_eq!(r["processes"]["plant"]["died"], false, "{r:#}");
    let p = &r["plant"];
    let n = |k: &str| p[k].as_u64().unwrap_or_else(|| panic!("plant.{k} in {r:#}"));
    assert_eq!(n("ticks"), ticks, "the plant flew on to the end");
    assert_eq!(r["ticks"], ticks);
    assert_eq!(n("on_time") + n("deadline_misses"), n("ticks"), "every tick accounted for");
    assert_eq!(r["on_time"].as_u64().unwrap() + r["deadline_misses"].as_u64().unwrap(), ticks);
    assert!(n("deadline_misses") > 0 && n("failsafe_entries") >= 1, "the plant flew on in failsafe: {p:#}");
    r
}

#[test]
fn fly_with_its_controller_killed_writes_the_report_the_trace_and_the_plants_outputs_and_exits_3() {
    let _g = serial();
    let (inst, out) = (instance("l-kill-ctrl"), scratch("l-kill-ctrl"));
    let mut fly = spawn(&["fly", "--pace", "realtime", "--duration", "4", "--instance", &inst], &out, &[]);
    wait_for_tick(&inst, 1500, LIMIT);
    let (ctrl, child_inst) = role_child(fly.pid(), "ctrl");
    assert_eq!(child_inst, inst);
    signal(ctrl, libc::SIGKILL);
    let o = wait_with_watchdog(fly.take(), LIMIT);
    let (so, se) = (text(&o.stdout), text(&o.stderr));
    assert_eq!(o.status.code(), Some(runtime::outcome::EXIT_PEER_DEAD as i32), "stdout:\n{so}\nstderr:\n{se}");
    assert_dead_controller_report(&out, 4001);
    assert!(so.contains("ctrl: DIED (SIGKILL), no results"), "{so}");
    // Said as it happened: the controller's greeting, then its loss (by its pid).
    assert!(se.contains(&format!("a controller joined (pid {ctrl})")), "{se}");
    assert!(se.contains(&format!("the controller (pid {ctrl}) is gone")), "{se}");
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    // One row per tick recorded (a record the writer could not take in time is counted instead).
    let dropped = json(&out.join("report.json"))["plant"]["records_dropped"].as_u64().unwrap();
    assert_eq!(trace.lines().count() as u64, 4001 - dropped + 1, "one row per tick, after the header");
    let counts = mcap_counts(&out.join("trace.mcap"));
    assert_eq!(counts.get("/truth"), Some(&(4001 - dropped)), "{counts:?}");
    // A tick the plant skipped (its own stall, bounded lag) published no sample.
    let skipped = json(&out.join("report.json"))["plant"]["skipped_ticks"].as_u64().unwrap();
    assert_eq!(counts.get("/sample"), Some(&(4001 - skipped)), "{counts:?}");
    for stem in [
        "fig5_x",
        "fig6_z",
        "fig7_9_force",
        "fig7_9_torque",
        "fig7_9_rotors",
        "timing_latency",
        "timing_accounting",
        "latency_round_trip",
        "latency_wake_lateness",
        "latency_slack",
    ] {
        for ext in ["png", "svg"] {
            assert!(exists(&out, &format!("{stem}.{ext}")), "{stem}.{ext} missing");
        }
    }
    // What needs the dead controller's histograms is skipped, and said so; nothing of it is drawn.
    let r = json(&out.join("report.json"));
    let skipped: Vec<&str> =
        r["outputs"]["skipped"].as_array().unwrap().iter().map(|s| s["what"].as_str().unwrap()).collect();
    for stem in ["latency_compute", "latency_one_way"] {
        assert!(skipped.contains(&stem), "{stem} not reported as skipped: {skipped:?}");
        assert!(!out.join(format!("{stem}.png")).exists(), "{stem}.png drawn without its input");
    }
    // Its records it had written as it flew: the file of a process that never finished it, read
    // as the records it holds, each a tick it answered before it died (the kill came after tick
    // 1500 was seen, the flight has 4001).
    let recs: Vec<runtime::record::CtrlRecord> = runtime::record::read(&out.join("ctrl_record.bin")).unwrap();
    assert!(!recs.is_empty(), "the killed controller's records are gone");
    assert!(recs.windows(2).all(|w| w[0].sample.header.tick < w[1].sample.header.tick), "in tick order");
    assert!(recs.iter().all(|c| c.command.header.tick == c.sample.header.tick && c.sample.header.tick < 4001));
    assert!(exists(&out, "fig11_virtual.png") && exists(&out, "fig11_virtual.svg"), "figure 11 from those records");
}

#[test]
fn fly_with_its_plant_killed_writes_the_report_and_the_controllers_outputs_and_exits_3() {
    let _g = serial();
    let (inst, out) = (instance("l-kill-plant"), scratch("l-kill-plant"));
    let mut fly = spawn(&["fly", "--pace", "realtime", "--duration", "4", "--instance", &inst], &out, &[]);
    wait_for_tick(&inst, 1500, LIMIT);
    let (plant, _) = role_child(fly.pid(), "plant");
    signal(plant, libc::SIGKILL);
    let o = wait_with_watchdog(fly.take(), LIMIT);
    let (so, se) = (text(&o.stdout), text(&o.stderr));
    assert_eq!(o.status.code(), Some(runtime::outcome::EXIT_PEER_DEAD as i32), "stdout:\n{so}\nstderr:\n{se}");
    assert!(so.contains("plant: DIED (SIGKILL), no results"), "{so}");
    let r = json(&out.join("report.json"));
    let p = &r["processes"]["plant"];
    assert_eq!(p["signal"], "SIGKILL", "{r:#}");
    assert_eq!(p["killed_by_launcher"], false, "{r:#}");
    assert_eq!(p["died"], true, "{r:#}");
    assert_eq!(p["result_missing"], true, "{r:#}");
    // The flight's figures come from what the plant applied and measured: without it, none.
    assert!(r["plant"].is_null(), "{r:#}");
    for k in ["ticks", "rmse_x", "rmse_z", "on_time", "deadline_misses", "stale_commands", "ticks_per_s"] {
        assert!(r[k].is_null(), "{k} without the plant's results: {r:#}");
    }
    for h in ["round_trip", "wake_lateness", "slack"] {
        assert!(r["latency_ns"][h].is_null(), "{h} was only measured by the dead plant: {r:#}");
    }
    // The controller noticed, wrote its results, and they are all in the report.
    assert_eq!(r["processes"]["ctrl"]["died"], false, "{r:#}");
    assert_eq!(r["ctrl"]["ending"], "peer_dead", "{r:#}");
    let answered = r["ctrl"]["answered"].as_u64().unwrap();
    assert!(answered > 0, "{r:#}");
    assert_eq!(r["latency_ns"]["compute"]["count"].as_u64(), Some(answered));
    for f in ["ctrl.json", "ctrl_record.bin", "compute.hgrm", "one_way.hgrm"] {
        assert!(exists(&out, f), "{f} missing");
    }
    for stem in ["latency_compute", "latency_one_way", "fig11_virtual"] {
        assert!(exists(&out, &format!("{stem}.png")) && exists(&out, &format!("{stem}.svg")), "{stem} missing");
    }
    // The plant's records it had written as it flew, up to its death: the MCAP and the figures of
    // the true flight are drawn from them (what the plant applied and measured), one /truth per
    // record; what needs its results or histograms is not.
    let recs: Vec<runtime::record::PlantRecord> = runtime::record::read(&out.join("plant_record.bin")).unwrap();
    assert!(!recs.is_empty(), "the killed plant's records are gone");
    // Every tick from 0 in order, but for a record the writer could not take in time at real time
    // (counted in plant.json, which a killed plant never wrote): so in order from 0, gaps allowed.
    assert_eq!(recs[0].truth.header.tick, 0);
    assert!(recs.windows(2).all(|w| w[0].truth.header.tick < w[1].truth.header.tick), "in tick order");
    assert!((recs.len() as u64) < 4001, "the plant died before the end: {} records", recs.len());
    let counts = mcap_counts(&out.join("trace.mcap"));
    assert_eq!(counts.get("/truth"), Some(&(recs.len() as u64)), "{counts:?}");
    assert!(exists(&out, "fig5_x.png"), "the true flight up to the plant's death");
    assert!(!out.join("ctrl_view.mcap").exists(), "the plant's records are the trace");
    for f in ["trace.csv", "latency_round_trip.png", "round_trip.hgrm"] {
        assert!(!out.join(f).exists(), "{f} cannot exist without the plant's results");
    }
}

#[test]
fn fly_against_a_running_plant_exits_4_with_the_plants_reason() {
    let _g = serial();
    let (inst, first, out) = (instance("l-refuse"), scratch("l-refuse-1"), scratch("l-refuse-2"));
    let long = ["--set", "lockstep.pace=realtime", "--set", "sim.duration=120"];
    let mut plant = spawn(&["plant", "--instance", &inst], &first, &long);
    let mut ctrl = spawn(&["ctrl", "--instance", &inst], &first, &long);
    // The first plant is up and flying once its truth stream runs; then it holds the plant role
    // alone (its controller killed, it flies on in failsafe), so only the new plant is refused.
    wait_for_tick(&inst, 100, LIMIT);
    let mut c = ctrl.take();
    signal(c.id(), libc::SIGKILL);
    let _ = c.wait();
    let mut fly = spawn(&["fly", "--pace", "realtime", "--duration", "4", "--instance", &inst], &out, &[]);
    let o = wait_with_watchdog(fly.take(), LIMIT);
    let (so, se) = (text(&o.stdout), text(&o.stderr));
    assert_eq!(o.status.code(), Some(runtime::outcome::EXIT_STARTUP as i32), "stdout:\n{so}\nstderr:\n{se}");
    // The launcher's own message carries the refusing plant's reason (not only its forwarded stderr).
    let own = se.lines().find(|l| l.starts_with("quadstep:")).unwrap_or_else(|| panic!("no launcher message: {se}"));
    assert!(own.contains("another plant is already running"), "{own}");
    assert!(own.contains("the controller was stopped by the launcher"), "the other side is stopped: {own}");
    assert!(!se.contains("reading plant.json"), "{se}");
    // The first plant kept its run: stopped now, it writes its results.
    let p = plant.take();
    signal(p.id(), libc::SIGTERM);
    let po = wait_with_watchdog(p, LIMIT);
    let r = json(&first.join("plant.json"));
    assert!(r["ticks"].as_u64().unwrap() > 100, "{}", text(&po.stderr));
}

#[test]
fn soak_with_its_controller_killed_writes_the_report_and_exits_3() {
    let _g = serial();
    let out = scratch("l-soak");
    let mut soak = spawn(&["soak", "--duration", "4", "--every", "1"], &out, &[]);
    let (ctrl, inst) = wait_for_role_child(soak.pid(), "ctrl");
    wait_for_tick(&inst, 1500, LIMIT);
    signal(ctrl, libc::SIGKILL);
    let o = wait_with_watchdog(soak.take(), LIMIT);
    let (so, se) = (text(&o.stdout), text(&o.stderr));
    assert_eq!(o.status.code(), Some(runtime::outcome::EXIT_PEER_DEAD as i32), "stdout:\n{so}\nstderr:\n{se}");
    let r = assert_dead_controller_report(&out, 4001);
    assert!(!r["status"].as_array().unwrap().is_empty(), "the soak's status lines are kept: {r:#}");
    assert!(so.contains("ctrl: DIED (SIGKILL), no results"), "{so}");
    assert!(exists(&out, "trace.csv") && exists(&out, "trace.mcap"));
}

#[test]
fn compare_with_a_controller_killed_stops_with_exit_3_naming_the_dead_side() {
    let _g = serial();
    let out = scratch("l-compare");
    let mut cmp =
        spawn(&["compare", "--pace", "realtime", "--seeds", "1", "--quiet"], &out, &["--set", "sim.duration=3"]);
    let (ctrl, inst) = wait_for_role_child(cmp.pid(), "ctrl");
    wait_for_tick(&inst, 1500, LIMIT);
    signal(ctrl, libc::SIGKILL);
    let o = wait_with_watchdog(cmp.take(), LIMIT);
    let (so, se) = (text(&o.stdout), text(&o.stderr));
    assert_eq!(o.status.code(), Some(runtime::outcome::EXIT_PEER_DEAD as i32), "stdout:\n{so}\nstderr:\n{se}");
    let own = se.lines().find(|l| l.starts_with("quadstep:")).unwrap_or_else(|| panic!("no launcher message: {se}"));
    assert!(own.contains("the controller DIED (SIGKILL)"), "{own}");
    // The flight that lost its controller left its report, with the dead side marked.
    let flights: Vec<PathBuf> =
        std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().path()).filter(|p| p.is_dir()).collect();
    assert_eq!(flights.len(), 1, "{flights:?}");
    assert_dead_controller_report(&flights[0], 3001);
    assert!(!out.join("compare.md").exists(), "no comparison is made from a flight without its controller");
}
