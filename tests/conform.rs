//! `quadstep conform` against real controllers: quadstep's own (`ctrl-proc`), the Rust SDK's
//! example written against `ctrl_proc::serve` (built here with cargo, as a user builds it), and a
//! controller that labels answers with the next tick, which must fail R4 and make the command
//! exit non-zero; and the Python example (`python/`, written from PROTOCOL.md alone) when
//! `QUADSTEP_PYTHON` names a venv with it installed.
//!
//! Each test owns its instance; every child runs under a watchdog; the controller may start
//! before or after conform (the handshake waits), so nothing waits on a sleep.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::Duration;

use integration::{gentle, instance, quadstep, scratch, serial, wait_with_watchdog};

const LIMIT: Duration = Duration::from_secs(300);

fn conform(inst: &str, extra: &[&str]) -> Child {
    let mut c = quadstep!();
    c.args(["conform", "--instance", inst, "--ticks", "1001"]).args(extra);
    c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()
}

fn ctrl(inst: &str, out: &Path, extra: &[&str]) -> Child {
    let mut c = quadstep!();
    c.args(["ctrl", "--instance", inst, "--out"]).arg(out).args(gentle()).args(extra);
    c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()
}

fn text(o: &Output) -> (String, String) {
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

/// The verdict of rule `r` in conform's table (`pass`, `FAIL`, `n/a`).
fn verdict<'a>(table: &'a str, r: &str) -> &'a str {
    let line =
        table.lines().find(|l| l.split_whitespace().next() == Some(r)).unwrap_or_else(|| panic!("no {r}: {table}"));
    line.split_whitespace().nth(1).unwrap()
}

#[test]
fn quadstep_s_own_controller_passes_every_rule() {
    let _g = serial();
    let (inst, out) = (instance("conf-own"), scratch("conf-own"));
    let c = conform(&inst, &[]);
    let k = ctrl(&inst, &out, &[]);
    let o = wait_with_watchdog(c, LIMIT);
    let ko = wait_with_watchdog(k, LIMIT);
    let (so, se) = text(&o);
    assert_eq!(o.status.code(), Some(0), "{so}\n{se}");
    for r in ["R1", "R2", "R3", "R4", "R5", "R6", "R7", "R9", "R10"] {
        assert_eq!(verdict(&so, r), "pass", "{r}: {so}");
    }
    assert_eq!(verdict(&so, "R8"), "n/a", "free pace: {so}");
    assert!(so.contains("all rules pass"), "{so}");
    // The controller ended as the plant told it (exit 0).
    assert_eq!(ko.status.code(), Some(0), "{}", text(&ko).1);
}

/// Against the quad (protocol v3's kind 2), quadstep's controller builds AIBC-6 from the Vehicle
/// and passes every rule too; so does CPID-6.
#[test]
fn quadstep_s_own_controller_passes_every_rule_flying_the_quad() {
    let _g = serial();
    for law in ["aibc", "cpid"] {
        let (inst, out) = (instance("conf-quad"), scratch(&format!("conf-quad-{law}")));
        let c = conform(&inst, &["--vehicle", "quad"]);
        let k = ctrl(&inst, &out, &["--set", &format!("controller.kind={law}")]);
        let o = wait_with_watchdog(c, LIMIT);
        let ko = wait_with_watchdog(k, LIMIT);
        let (so, se) = text(&o);
        assert_eq!(o.status.code(), Some(0), "{law}: {so}\n{se}");
        for r in ["R1", "R2", "R3", "R4", "R5", "R6", "R7", "R9", "R10"] {
            assert_eq!(verdict(&so, r), "pass", "{law} {r}: {so}");
        }
        assert_eq!(ko.status.code(), Some(0), "{law}: {}", text(&ko).1);
        let said = text(&ko).1;
        assert!(said.contains(law), "{law}: the controller names its law: {said}");
    }
}

/// At real-time pace, conform's plant runs as the real one (pinned, SCHED_FIFO where granted) and
/// judges R8 only on the ticks it was itself on time for: quadstep's controller, run as it runs
/// (pinned to its core, SCHED_FIFO where granted), is never failed in 20 runs, whatever else the
/// machine does (the suite runs beside other tests and, in `.ci/test-under-load`, a busy loop per
/// core). R8 must be actually judged: it passes in most runs rather than being inconclusive.
#[test]
fn quadstep_s_own_controller_is_never_failed_in_20_real_time_runs() {
    let _g = serial();
    let mut r8 = Vec::new();
    for n in 0..20 {
        let (inst, out) = (instance(&format!("conf-rt{n}")), scratch(&format!("conf-rt{n}")));
        let c = conform(&inst, &["--pace", "realtime"]);
        let mut k = quadstep!();
        k.args(["ctrl", "--instance", &inst, "--out"]).arg(&out);
        let k = k.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
        let o = wait_with_watchdog(c, LIMIT);
        let ko = wait_with_watchdog(k, LIMIT);
        let (so, se) = text(&o);
        assert_eq!(o.status.code(), Some(0), "run {n}:\n{so}\n{se}\ncontroller: {}", text(&ko).1);
        assert!(!so.contains("FAIL"), "run {n}: {so}");
        assert!(so.contains("conform's plant: pinned to core 0"), "run {n}: {so}");
        let v = verdict(&so, "R8").to_string();
        assert!(v == "pass" || v == "inconclusive", "run {n}: {so}");
        r8.push(v);
    }
    let passed = r8.iter().filter(|v| *v == "pass").count();
    assert!(passed >= 10, "R8 judged (pass) in only {passed} of 20 runs: {r8:?}");
}

#[test]
fn a_controller_answering_tick_k_plus_1_fails_r4_and_conform_exits_non_zero() {
    let _g = serial();
    let (inst, out) = (instance("conf-ahead"), scratch("conf-ahead"));
    let c = conform(&inst, &[]);
    let k = ctrl(&inst, &out, &["--inject", "ahead"]);
    let o = wait_with_watchdog(c, LIMIT);
    let _ = wait_with_watchdog(k, LIMIT);
    let (so, se) = text(&o);
    assert_eq!(o.status.code(), Some(runtime::outcome::EXIT_OTHER as i32), "{so}\n{se}");
    assert_eq!(verdict(&so, "R4"), "FAIL", "{so}");
    let r4 = so.lines().find(|l| l.starts_with("R4")).unwrap();
    let n: u64 = r4.split_whitespace().rev().nth(1).unwrap().parse().unwrap();
    assert!(n >= 50, "every 10th of ~1000 answers is ahead: {r4}");
    // The good answers still count: the rest of the rules hold.
    for r in ["R1", "R2", "R5", "R6", "R7", "R10"] {
        assert_eq!(verdict(&so, r), "pass", "{r}: {so}");
    }
    assert!(so.contains("1 rule(s) failed"), "{so}");
}

#[test]
fn a_controller_of_protocol_v1_fails_r1_with_both_versions_named() {
    let _g = serial();
    let (inst, out) = (instance("conf-v1"), scratch("conf-v1"));
    let c = conform(&inst, &[]);
    let k = ctrl(&inst, &out, &["--protocol-version", "1"]);
    let o = wait_with_watchdog(c, LIMIT);
    let ko = wait_with_watchdog(k, LIMIT);
    let (so, se) = text(&o);
    assert_eq!(o.status.code(), Some(runtime::outcome::EXIT_OTHER as i32), "{so}\n{se}");
    assert_eq!(verdict(&so, "R1"), "FAIL", "{so}");
    let r1 = so.lines().find(|l| l.starts_with("R1")).unwrap();
    assert!(r1.contains("v3") && r1.contains("v1"), "{r1}");
    assert_eq!(ko.status.code(), Some(runtime::outcome::EXIT_STARTUP as i32), "{}", text(&ko).1);
}

/// Builds the SDK example the way its user would (`cargo build --example`).
fn built_example() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf();
    let o = Command::new(env!("CARGO"))
        // `--workspace`: the features of the suite's own build, which has built the example already
        // (`-p ctrl-proc` alone resolves other features and rebuilt the dependencies: 256 s of CI).
        .args(["build", "--release", "--workspace", "--example", "pd"])
        .current_dir(&root)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let target = std::env::var_os("CARGO_TARGET_DIR").map_or(root.join("target"), PathBuf::from);
    target.join("release/examples/pd")
}

#[test]
fn the_rust_sdk_example_flies_and_passes_every_rule() {
    let exe = built_example();
    let src =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../ctrl-proc/examples/pd.rs")).unwrap();
    assert!(src.lines().count() < 40, "the example must stay under 40 lines");
    let _g = serial();
    let inst = instance("conf-sdk");
    let c = conform(&inst, &[]);
    let k = Command::new(&exe).arg(&inst).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let o = wait_with_watchdog(c, LIMIT);
    let ko = wait_with_watchdog(k, LIMIT);
    let (so, se) = text(&o);
    assert_eq!(o.status.code(), Some(0), "{so}\n{se}\nexample: {}", text(&ko).1);
    assert!(so.contains("all rules pass"), "{so}");
    assert!(text(&ko).1.contains("answered 1001 samples"), "{}", text(&ko).1);
}

#[test]
fn the_python_example_written_from_protocol_md_passes_every_rule() {
    let Some(py) = std::env::var_os("QUADSTEP_PYTHON") else {
        eprintln!("skipped: QUADSTEP_PYTHON not set (a venv with python/ installed; .ci/run makes one)");
        return;
    };
    let _g = serial();
    let inst = instance("conf-py");
    let c = conform(&inst, &[]);
    let k = Command::new(py)
        .args(["-m", "quadstep.examples.pd", "--instance", &inst])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let o = wait_with_watchdog(c, LIMIT);
    let ko = wait_with_watchdog(k, LIMIT);
    let (so, se) = text(&o);
    assert_eq!(o.status.code(), Some(0), "{so}\n{se}\npython: {}", text(&ko).1);
    assert!(so.contains("all rules pass"), "{so}");
    assert_eq!(ko.status.code(), Some(0), "{}", text(&ko).1);
}

/// `quadstep fly --controller-cmd`: the launcher starts the plant and *your* controller (here the
/// SDK's example, as its user builds it), which joins late: the plant's start-up timeout is 2 s in
/// the config, the controller starts after 3 s, and the launcher lets the plant wait for it.
#[test]
fn fly_starts_your_controller_and_waits_for_it() {
    let pd = built_example();
    let _g = serial();
    let out = scratch("ctrl-cmd");
    let mut c = quadstep!();
    c.args(["fly", "--pace", "free", "--ticks", "400", "--json", "--out"])
        .arg(&out)
        .args(["--set", "lockstep.startup_timeout_ms=2000"])
        .args(gentle())
        .arg("--controller-cmd")
        .arg(format!("sleep 3; exec '{}' {{instance}}", pd.display()));
    let o = integration::run(c, LIMIT);
    let (so, se) = text(&o);
    assert_eq!(o.status.code(), Some(0), "{so}\n{se}");
    let r: serde_json::Value = serde_json::from_str(&so).unwrap();
    assert_eq!((r["ticks"].as_u64(), r["on_time"].as_u64()), (Some(400), Some(400)), "{r:#}");
    assert!(r["controller_cmd"].as_str().unwrap().contains(r["instance"].as_str().unwrap()), "{r:#}");
    let ctrl = &r["processes"]["ctrl"];
    assert_eq!((ctrl["died"].as_bool(), ctrl["result_missing"].as_bool()), (Some(false), Some(false)), "{ctrl}");
    assert!(r["ctrl"].is_null(), "no controller telemetry is made up: {r:#}");
    assert!(se.contains("started your controller (pid ") && se.contains("waiting for it to join"), "{se}");
    assert!(se.contains("pd: answered 400 samples"), "your controller's stderr is forwarded: {se}");
    let cfg =
        common::config::Config::from_toml_str(&std::fs::read_to_string(out.join("config.toml")).unwrap()).unwrap();
    assert_eq!(cfg.lockstep.startup_timeout_ms, 600_000, "the run folder says what the plant waited");
}

/// A controller command that ends before it joins stops the flight at once: exit 4, said plainly,
/// the report written (not after the plant's 600 s wait for it).
#[test]
fn fly_stops_when_your_controller_ends_before_joining() {
    let out = scratch("ctrl-cmd-false");
    let mut c = quadstep!();
    c.args(["fly", "--pace", "free", "--ticks", "300", "--out"]).arg(&out).args(gentle());
    c.args(["--controller-cmd", "echo my controller failed to build >&2; exit 3"]);
    let o = integration::run(c, LIMIT);
    let (_, se) = text(&o);
    assert_eq!(o.status.code(), Some(runtime::outcome::EXIT_STARTUP as i32), "{se}");
    assert!(se.contains("my controller failed to build"), "its stderr is forwarded: {se}");
    assert!(se.contains("your controller ended (exit 3) before it joined instance"), "{se}");
    assert!(!se.contains("DIED"), "the plant was stopped, not dead: {se}");
    let r = integration::json(&out.join("report.json"));
    assert_eq!(r["processes"]["ctrl"]["exit_code"], 3, "{r:#}");
}

/// The Python package's controller, started by the launcher in the same way.
#[test]
fn fly_starts_a_python_controller() {
    let Some(py) = std::env::var_os("QUADSTEP_PYTHON") else {
        eprintln!("skipped: QUADSTEP_PYTHON not set (a venv with python/ installed; .ci/run makes one)");
        return;
    };
    let _g = serial();
    let mut c = quadstep!();
    c.args(["fly", "--pace", "free", "--ticks", "300", "--json", "--out"])
        .arg(scratch("ctrl-cmd-py"))
        .args(gentle())
        .arg("--controller-cmd")
        .arg(format!("exec '{}' -m quadstep.examples.pd --instance {{instance}}", py.to_string_lossy()));
    let o = integration::run(c, LIMIT);
    let (so, se) = text(&o);
    assert_eq!(o.status.code(), Some(0), "{so}\n{se}");
    let r: serde_json::Value = serde_json::from_str(&so).unwrap();
    assert_eq!((r["ticks"].as_u64(), r["on_time"].as_u64()), (Some(300), Some(300)), "{r:#}");
}

/// `quadstep compare --controller-cmd`: your controller is flown after quadstep's three, its row
/// `yours` (no paper value beside it, no compute time: it writes no telemetry we trust) built from
/// what the plant measured, its run folder named as theirs.
#[test]
fn compare_flies_your_controller_beside_the_three() {
    let pd = built_example();
    let _g = serial();
    let out = scratch("compare-yours");
    let mut c = quadstep!();
    c.args(["compare", "--pace", "free", "--quiet", "--out"])
        .arg(&out)
        .args(["--set", "sim.duration=0.3"])
        .args(gentle())
        .arg("--controller-cmd")
        .arg(format!("exec '{}' {{instance}}", pd.display()));
    let o = integration::run(c, LIMIT);
    let (so, se) = text(&o);
    assert_eq!(o.status.code(), Some(0), "{so}\n{se}");
    let md = std::fs::read_to_string(out.join("compare.md")).unwrap();
    let rows: Vec<&str> = md.lines().skip(2).collect();
    let names: Vec<&str> = rows.iter().map(|l| l.split('|').nth(1).unwrap().trim()).collect();
    assert_eq!(names, ["cpid", "ibc", "aibc", "yours"], "{md}");
    let yours: Vec<&str> = rows[3].split('|').map(str::trim).collect();
    assert_eq!((yours[2], yours[3], yours[10]), ("-", "-", "-"), "no paper values, no compute: {md}");
    let table_row = so.lines().find(|l| l.starts_with("yours")).unwrap_or_else(|| panic!("{so}"));
    assert!(table_row.contains(" - "), "{table_row}");
    let r = integration::json(&out.join("yours-seed1/report.json"));
    assert_eq!(r["ticks"], 301, "{r:#}");
    assert!(r["controller_cmd"].as_str().unwrap().contains(pd.to_str().unwrap()), "{r:#}");
    assert!(r["ctrl"].is_null(), "{r:#}");
}

/// `quadstep test --controller-cmd`: every scenario flies your controller, as two processes even
/// at free pace, and is judged on the plant's record.
#[test]
fn test_flies_your_controller_through_the_scenarios() {
    let pd = built_example();
    let _g = serial();
    let dir = scratch("test-yours");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("hover_yours.toml");
    std::fs::write(&file, "name = \"hover_yours\"\n[config.sim]\nduration = 0.5\n[criteria]\nrmse_z_max = 1.0\n")
        .unwrap();
    let out = dir.join("out");
    let mut c = quadstep!();
    c.arg("test").arg(&file).args(["--json", "--out"]).arg(&out).args(gentle());
    c.arg("--controller-cmd").arg(format!("exec '{}' {{instance}}", pd.display()));
    let o = integration::run(c, LIMIT);
    let (so, se) = text(&o);
    assert_eq!(o.status.code(), Some(0), "{so}\n{se}");
    let v: serde_json::Value = serde_json::from_str(&so).unwrap();
    let run = &v["runs"][0];
    assert_eq!(run["ticks"], 501, "{run:#}");
    let folder = PathBuf::from(run["dir"].as_str().unwrap());
    let r = integration::json(&folder.join("report.json"));
    assert!(r["controller_cmd"].as_str().unwrap().contains(pd.to_str().unwrap()), "flown through the launcher: {r:#}");
    assert!(se.contains("pd: answered 501 samples"), "{se}");
    let mut c = quadstep!();
    c.arg("test").arg(&file).args(["--jobs", "2", "--controller-cmd", "true"]);
    let o = integration::run(c, LIMIT);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o).1);
    assert!(text(&o).1.contains("--jobs 2: your controller's runs fly one at a time"), "{}", text(&o).1);
}
