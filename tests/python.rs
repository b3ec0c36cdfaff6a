//! The Python package (`python/`, written from PROTOCOL.md alone) flown against the plant: its PD
//! example flies the default trajectory at free pace with every tick on time and nothing rejected,
//! and a SIGTERM makes it send one STOP command that ends the plant's run.
//!
//! Needs a Python with the package installed: `QUADSTEP_PYTHON` names it (`.ci/python` makes a
//! venv and prints its python). Without it every test says so and passes.

use std::ffi::OsString;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use integration::{gentle, instance, json, quadstep, scratch, serial, wait_with_watchdog, TruthWatch};

const LIMIT: Duration = Duration::from_secs(120);

/// A child killed when the test ends before it was waited for (a failed assertion, a watchdog).
struct Guard(Option<Child>);

impl Guard {
    fn take(&mut self) -> Child {
        self.0.take().expect("child already taken")
    }

    fn pid(&self) -> libc::pid_t {
        self.0.as_ref().map_or(0, |c| c.id() as libc::pid_t)
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn python() -> Option<OsString> {
    let p = std::env::var_os("QUADSTEP_PYTHON").filter(|p| !p.is_empty());
    if p.is_none() {
        println!("skipped: QUADSTEP_PYTHON not set");
    }
    p
}

fn plant(inst: &str, out: &Path, extra: &[&str]) -> Guard {
    let mut c = quadstep!();
    c.args(["plant", "--instance", inst, "--out"]).arg(out).args(gentle()).args(extra);
    Guard(Some(c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()))
}

/// `python -m quadstep.examples.pd`, from the scratch folder so that the installed package runs.
fn pd(python: &OsString, inst: &str, out: &Path) -> Guard {
    let mut c = Command::new(python);
    c.args(["-m", "quadstep.examples.pd", "--instance", inst]).current_dir(out);
    Guard(Some(c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()))
}

/// The package's own PD with its session's port registry wrapped: once, right after the sample
/// listener (the last receive-side port, before any send-side port), it runs `hook` (Python, with
/// `self` the session and `sys`, `os`, `time` imported).
fn pd_with_hook_after_receive_side(python: &OsString, inst: &str, out: &Path, hook: &str) -> Guard {
    let hook: String = hook.lines().map(|l| format!("        {l}\n")).collect();
    let script = format!(
        "import os, sys, time\nimport quadstep.controller as qc\nfrom quadstep.examples import pd\n\
         orig = qc._Session.port\nsaid = []\ndef port(self, p):\n    orig(self, p)\n    \
         if type(p).__name__ == \"Listener\" and not said:\n        said.append(1)\n{hook}    return p\n\
         qc._Session.port = port\nsys.exit(pd.main(sys.argv[1:]))\n"
    );
    let mut c = Command::new(python);
    c.args(["-c", &script, "--instance", inst]).current_dir(out);
    Guard(Some(c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()))
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn python_pd_flies_the_default_trajectory_at_free_pace() {
    let Some(py) = python() else { return };
    let _g = serial();
    let (inst, out) = (instance("python-pd"), scratch("python-pd"));
    let mut plant = plant(&inst, &out, &["--set", "lockstep.pace=free", "--set", "sim.duration=2"]);
    let mut ctrl = pd(&py, &inst, &out);

    let c = wait_with_watchdog(ctrl.take(), LIMIT);
    let p = wait_with_watchdog(plant.take(), LIMIT);
    let (ce, pe) = (text(&c.stderr), text(&p.stderr));
    assert_eq!(c.status.code(), Some(0), "python pd: {ce}\nplant: {pe}");
    assert_eq!(p.status.code(), Some(0), "plant: {pe}\npython pd: {ce}");
    assert!(ce.contains(&format!("instance {inst}, role ctrl, protocol 3")), "start line: {ce}");
    assert!(ce.contains("answered 2001 samples"), "summary line: {ce}");

    let r = json(&out.join("plant.json"));
    let n = |k: &str| r[k].as_u64().unwrap_or_else(|| panic!("{k} in {r}"));
    assert_eq!(r["ending"], "completed", "{r}");
    assert_eq!(n("ticks"), 2001, "2 s at h = 1 ms: {r}");
    assert_eq!(n("on_time"), n("ticks"), "free pace: every tick on time: {r}");
    assert_eq!(n("deadline_misses"), 0, "{r}");
    assert_eq!(n("stale_commands"), 0, "{r}");
    for kind in ["non_finite", "out_of_range", "future_tick", "wrong_version", "before_sample"] {
        assert_eq!(r["rejected"][kind], 0, "rejected.{kind}: {r}");
    }
    for axis in ["rmse_x", "rmse_z"] {
        let e = r["metrics"][axis].as_f64().unwrap_or_else(|| panic!("metrics.{axis} in {r}"));
        assert!(e.is_finite() && e < 0.1, "metrics.{axis} = {e}: {r}");
    }
    assert!(r["metrics"]["diverged"].is_null(), "{r}");
}

#[test]
fn python_sigterm_sends_one_stop_that_ends_the_run() {
    let Some(py) = python() else { return };
    let _g = serial();
    let (inst, out) = (instance("python-term"), scratch("python-term"));
    let mut watch = TruthWatch::open(&inst);
    let mut plant = plant(&inst, &out, &["--set", "lockstep.pace=free", "--set", "sim.duration=60"]);
    let mut ctrl = pd(&py, &inst, &out);
    watch.tick(500, LIMIT);
    // SAFETY: signalling our own child by pid.
    unsafe { libc::kill(ctrl.pid(), libc::SIGTERM) };

    let c = wait_with_watchdog(ctrl.take(), LIMIT);
    let p = wait_with_watchdog(plant.take(), LIMIT);
    let (ce, pe) = (text(&c.stderr), text(&p.stderr));
    assert_eq!(c.status.code(), Some(5), "python pd: {ce}\nplant: {pe}");
    assert!(ce.contains("SIGTERM") && ce.contains("STOP sent"), "{ce}");
    assert_eq!(p.status.code(), Some(6), "the controller stopped: {pe}\npython pd: {ce}");
    let r = json(&out.join("plant.json"));
    assert_eq!(r["ending"], "peer_stopped", "{r}");
    let n = |k: &str| r[k].as_u64().unwrap_or_else(|| panic!("{k} in {r}"));
    assert!(n("ticks") >= 500, "{r}");
    assert_eq!(n("on_time"), n("ticks"), "every tick flown was answered on time: {r}");
    for kind in ["non_finite", "out_of_range", "future_tick", "wrong_version", "before_sample"] {
        assert_eq!(r["rejected"][kind], 0, "rejected.{kind} (the STOP command is never applied): {r}");
    }
}

/// The handshake (PROTOCOL.md §4 step 5): the plant publishes sample 0 only once the controller's
/// send side (command publisher and notifier) exists, so a controller that opens its ports slowly
/// loses no first tick. Here the Python controller waits 500 ms between its receive side and its
/// send side, at real-time pace, and finds no sample waiting when it opens its send side.
#[test]
fn the_plant_starts_tick_0_only_when_the_controllers_send_side_exists() {
    let Some(py) = python() else { return };
    let _g = serial();
    let (inst, out) = (instance("python-slow-ports"), scratch("python-slow-ports"));
    let mut p = plant(&inst, &out, &["--set", "lockstep.pace=realtime", "--set", "sim.duration=0.3"]);
    // The deliberate pause of a slow controller, then a look for a sample that came before its send side.
    let hook = "time.sleep(0.5)
early = self.ports[-2].receive()
print(f\"slow: samples before our send side: {0 if early is None else 1}\", file=sys.stderr)
if early is not None:
    early.delete()";
    let mut c = pd_with_hook_after_receive_side(&py, &inst, &out, hook);
    let c = wait_with_watchdog(c.take(), LIMIT);
    let p = wait_with_watchdog(p.take(), LIMIT);
    let (ce, pe) = (text(&c.stderr), text(&p.stderr));
    assert!(ce.contains("slow: samples before our send side: 0"), "python: {ce}\nplant: {pe}");
    assert_eq!(c.status.code(), Some(0), "python: {ce}\nplant: {pe}");
    assert_eq!(p.status.code(), Some(0), "plant: {pe}\npython: {ce}");
}

/// A controller that greets, then dies in the handshake (here after its receive side, before its
/// send side) ends a plant's wait at once with exit 3, said by name, rather than leaving it to wait
/// out its start-up deadline (for `plant-proc` run by hand: forever).
#[test]
fn a_controller_dying_in_the_handshake_ends_the_plants_wait_with_exit_3() {
    let Some(py) = python() else { return };
    let _g = serial();
    let (inst, out) = (instance("python-dies"), scratch("python-dies"));
    let mut p = plant(&inst, &out, &["--set", "lockstep.startup_timeout_ms=60000"]);
    let mut c = pd_with_hook_after_receive_side(&py, &inst, &out, "os._exit(9)");
    let c = wait_with_watchdog(c.take(), LIMIT);
    assert_eq!(c.status.code(), Some(9), "{}", text(&c.stderr));
    // Exit 3 and the death named, not exit 4 at its 60 s start-up deadline ("no ctrl appeared").
    let p = wait_with_watchdog(p.take(), LIMIT);
    let pe = text(&p.stderr);
    assert_eq!(p.status.code(), Some(runtime::outcome::EXIT_PEER_DEAD as i32), "{pe}");
    assert!(pe.contains("exited during the handshake"), "{pe}");
}

/// The Python package flies the quad: a hover controller written from PROTOCOL.md §3
/// (`tests/python_quad_hover.py`) builds its mixer from the rotors on the wire, answers every
/// tick with four speeds in range, and holds the point (measured: 0.4, 0.3 and 1.1 mm RMSE in
/// x, y, z with the sensor noise on).
#[test]
fn a_python_controller_flies_the_quad_from_the_vehicle_on_the_wire() {
    let Some(py) = python() else { return };
    let _g = serial();
    let out = scratch("python-quad");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("python_quad_hover.py");
    let cmd = format!("exec {} {} --instance {{instance}}", py.to_string_lossy(), script.display());
    let mut c = quadstep!();
    c.args(["fly", "--vehicle", "quad", "--pace", "free", "--ticks", "2001", "--out"]).arg(&out).args(gentle());
    // Without the time-varying disturbances a PD holds the point to millimetres; a wrong sign or
    // slot in the mixer it built from the wire would not hold it at all.
    c.args(["--set", "quad_trajectory.kind=hover", "--set", "disturbance.enabled=false"]);
    c.args(["--controller-cmd", &cmd, "--timeout", "100"]);
    let o = integration::run(c, LIMIT);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let r = json(&out.join("report.json"));
    assert_eq!(r["on_time"], 2001, "every tick answered in time: {r}");
    assert_eq!(r["plant"]["rejected"]["out_of_range"], 0);
    assert_eq!(r["plant"]["rejected"]["non_finite"], 0);
    let m = &r["plant"]["metrics"];
    for k in ["rmse_x", "rmse_y", "rmse_z"] {
        let e = m[k].as_f64().unwrap();
        assert!(e < 0.01, "{k} {e}: the hover held");
    }
}
