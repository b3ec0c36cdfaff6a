//! The ESC bridge for real: `quadstep-esc` in the plant's place, the unchanged
//! controller role (`quadstep ctrl`), and a pseudo-terminal standing in for the
//! serial line to the ESCs. The frames read back from the pty master are decoded
//! and checked against the calibration, the arming sequence, the rate limit and
//! the motor stop on SIGTERM and on a killed controller.
//!
//! The scheduler decides none of them: every test but one runs the bridge at free
//! pace (`--set lockstep.pace=free`: no sleeping to t_k, no deadline, so the counts
//! are exact), and every test that acts on a running flight waits for an event on
//! the instance's truth stream (a tick seen, the disarm flag, the misses grown),
//! never for a sleep. The one real-time test asserts only what holds whatever the
//! scheduler does: every tick accounted for, every frame on the line, the disarm
//! latched.

use std::fs::File;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use common::wire::FLAG_FAILSAFE;
use esc_bridge::encoding::{decode_stream, Motor, Protocol};
use integration::{
    gentle, instance, json, quadstep, run, scratch, serial, wait_for_tick, wait_for_truth, wait_with_watchdog,
};
use runtime::record::{CtrlRecord, PlantRecord};
use transports::iox::TruthMonitor;

const LIMIT: Duration = Duration::from_secs(120);

/// A pseudo-terminal: the master read by a thread, the slave path for the bridge's `--serial`.
struct Pty {
    slave: String,
    // Held open so the master never sees a hang-up between the bridge's open and close.
    _slave_fd: File,
    done: Arc<AtomicBool>,
    reader: JoinHandle<Vec<u8>>,
}

impl Pty {
    fn open() -> Self {
        // SAFETY: plain libc calls on a descriptor we own; `buf` is large enough and NUL-terminated by ptsname_r.
        let (master, slave) = unsafe {
            let m = libc::posix_openpt(libc::O_RDWR | libc::O_NOCTTY);
            assert!(m >= 0, "posix_openpt: {}", std::io::Error::last_os_error());
            assert_eq!(libc::grantpt(m), 0, "grantpt");
            assert_eq!(libc::unlockpt(m), 0, "unlockpt");
            let mut buf = [0 as libc::c_char; 128];
            assert_eq!(libc::ptsname_r(m, buf.as_mut_ptr(), buf.len()), 0, "ptsname_r");
            let path = std::ffi::CStr::from_ptr(buf.as_ptr()).to_string_lossy().into_owned();
            (OwnedFd::from_raw_fd(m), path)
        };
        let slave_fd =
            std::fs::OpenOptions::new().read(true).write(true).custom_flags(libc::O_NOCTTY).open(&slave).unwrap();
        let done = Arc::new(AtomicBool::new(false));
        let d = done.clone();
        let reader = std::thread::spawn(move || {
            let fd = master.as_raw_fd();
            let mut out = Vec::new();
            let mut buf = [0u8; 4096];
            loop {
                let mut p = libc::pollfd { fd, events: libc::POLLIN, revents: 0 };
                // SAFETY: one valid pollfd.
                let r = unsafe { libc::poll(&mut p, 1, 50) };
                if r > 0 && p.revents & libc::POLLIN != 0 {
                    // SAFETY: reading into a local buffer of its length.
                    let n = unsafe { libc::read(fd, buf.as_mut_ptr() as *mut libc::c_void, buf.len()) };
                    if n > 0 {
                        out.extend_from_slice(&buf[..n as usize]);
                        continue;
                    }
                }
                if d.load(Ordering::SeqCst) && r == 0 {
                    return out;
                }
                if r != 0 && p.revents & libc::POLLIN == 0 {
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
        });
        Self { slave, _slave_fd: slave_fd, done, reader }
    }

    /// Everything the bridge wrote, once it has exited.
    fn bytes(self) -> Vec<u8> {
        self.done.store(true, Ordering::SeqCst);
        self.reader.join().unwrap()
    }
}

/// The bridge at free pace: deterministic, whatever the scheduler does.
const FREE: [&str; 2] = ["--set", "lockstep.pace=free"];

fn bridge(inst: &str, out: &Path, pty: &Pty, esc_toml: &Path, extra: &[&str]) -> Child {
    let mut c = Command::new(env!("CARGO_BIN_EXE_quadstep-esc-under-test"));
    c.args(["--instance", inst, "--serial", &pty.slave, "--baud", "115200", "--esc-config"]).arg(esc_toml);
    c.arg("--out").arg(out).args(gentle()).args(extra);
    c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()
}

/// The unchanged controller role, exactly as against the plant.
fn ctrl(inst: &str, out: &Path, extra: &[&str]) -> Child {
    let mut c = quadstep!();
    c.args(["ctrl", "--instance", inst, "--out"]).arg(out).args(gentle()).args(extra);
    c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()
}

/// The processes of one test: waited for under the watchdog; killed (and continued, should one
/// be stopped) if the test fails before that, so no child outlives a failed test.
#[derive(Default)]
struct Flight {
    bridge: Option<Child>,
    ctrl: Option<Child>,
}

impl Flight {
    fn start(bridge: Child, ctrl: Child) -> Self {
        Self { bridge: Some(bridge), ctrl: Some(ctrl) }
    }

    fn bridge(&self) -> &Child {
        self.bridge.as_ref().unwrap()
    }

    fn ctrl(&self) -> &Child {
        self.ctrl.as_ref().unwrap()
    }

    /// Waits for the bridge and then the controller, each under the watchdog.
    fn finish(mut self) -> (Output, Output) {
        let b = wait_with_watchdog(self.bridge.take().unwrap(), LIMIT);
        let c = wait_with_watchdog(self.ctrl.take().unwrap(), LIMIT);
        (b, c)
    }

    /// Waits for the bridge alone (the controller was killed and is reaped here).
    fn finish_bridge(mut self) -> Output {
        if let Some(mut c) = self.ctrl.take() {
            let _ = c.wait();
        }
        wait_with_watchdog(self.bridge.take().unwrap(), LIMIT)
    }
}

impl Drop for Flight {
    fn drop(&mut self) {
        for c in [self.bridge.as_mut(), self.ctrl.as_mut()].into_iter().flatten() {
            signal(c, libc::SIGCONT);
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn stderr(o: &Output) -> std::borrow::Cow<'_, str> {
    String::from_utf8_lossy(&o.stderr)
}

/// Whether a child is in the stopped state (`T` in /proc/PID/stat): SIGSTOP has taken effect.
fn is_stopped(child: &Child) -> bool {
    let stat = std::fs::read_to_string(format!("/proc/{}/stat", child.id())).unwrap_or_default();
    // The state follows the parenthesised command name.
    stat.rsplit_once(')').is_some_and(|(_, rest)| rest.trim_start().starts_with('T'))
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: signalling our own child by pid.
    unsafe { libc::kill(child.id() as libc::pid_t, sig) };
}

fn write_esc_toml(dir: &Path, body: &str) -> PathBuf {
    let p = dir.join("esc.toml");
    std::fs::write(&p, body).unwrap();
    p
}

#[derive(Debug, Clone)]
struct Row {
    tick: Option<u64>,
    phase: String,
    fresh: bool,
    omega: [f64; 2],
    value: [u32; 2],
}

fn esc_rows(out: &Path) -> Vec<Row> {
    let t = std::fs::read_to_string(out.join("esc.csv")).unwrap();
    let mut lines = t.lines();
    assert_eq!(lines.next().unwrap(), esc_bridge::bridge::ESC_CSV_HEADER);
    lines
        .map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            Row {
                tick: if c[1].is_empty() { None } else { Some(c[1].parse().unwrap()) },
                phase: c[2].to_string(),
                fresh: c[3] == "1",
                omega: [c[4].parse().unwrap(), c[5].parse().unwrap()],
                value: [c[8].parse().unwrap(), c[9].parse().unwrap()],
            }
        })
        .collect()
}

/// Decodes the pty stream and checks it frame by frame against esc.csv.
fn frames_match_rows(bytes: &[u8], rows: &[Row], proto: Protocol) -> Vec<[u32; 2]> {
    let enc = proto.encoder(false);
    let frames = decode_stream(&*enc, bytes).unwrap_or_else(|(at, e)| panic!("byte {at}: {e}"));
    assert_eq!(frames.len(), rows.len(), "one frame on the line per row of esc.csv");
    for (i, (f, r)) in frames.iter().zip(rows).enumerate() {
        assert_eq!(*f, r.value, "frame {i}: on the line {f:?}, recorded {r:?}");
    }
    frames
}

/// Piecewise-linear throttle of Ω through `pts`, clamped: the test's own reading of the table.
fn predicted_throttle(pts: &[[f64; 2]], w: f64) -> f64 {
    if w <= pts[0][0] {
        return pts[0][1];
    }
    for p in pts.windows(2) {
        if w <= p[1][0] {
            return p[0][1] + (p[1][1] - p[0][1]) * (w - p[0][0]) / (p[1][0] - p[0][0]);
        }
    }
    pts[pts.len() - 1][1]
}

/// Index of the last throttle frame and checks that everything after it is motor stop.
fn last_throttle_then_only_stop(frames: &[[u32; 2]]) -> usize {
    let last = frames.iter().rposition(|f| f[0] != 0 || f[1] != 0).expect("some throttle was sent");
    assert!(frames[last + 1..].iter().all(|f| *f == [0, 0]));
    last
}

/// The truth stream of an instance, subscribed before the bridge starts: iceoryx2 allocates in
/// the bridge's publisher when it connects a subscriber, so a monitor opened mid-run (as
/// `wait_for_tick` does) would add allocations to the loop's count; this one is connected by the
/// bridge's first truth message, before the count starts.
struct Truths {
    inst: String,
    monitor: TruthMonitor,
}

impl Truths {
    fn open(inst: &str) -> Self {
        Self { inst: inst.to_string(), monitor: TruthMonitor::open(inst).unwrap() }
    }

    /// Waits until the bridge has published the truth of tick `tick` (it has run that far).
    fn wait_for_tick(&mut self, tick: u64) -> common::wire::Truth {
        let start = std::time::Instant::now();
        loop {
            if let Some(t) = self.monitor.latest().filter(|t| t.header.tick >= tick) {
                return t;
            }
            assert!(start.elapsed() < LIMIT, "tick {tick} not seen on {}'s truth stream within {LIMIT:?}", self.inst);
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    fn latest(&mut self) -> Option<common::wire::Truth> {
        self.monitor.latest()
    }
}

/// The counts of `esc.json` a free-pace run must show exactly: every tick run answered in time,
/// one frame per arming frame, tick and stop frame.
fn assert_free_pace_accounting(r: &serde_json::Value, arm: u64, stop: u64, frame_len: u64) -> u64 {
    let n = |k: &str| r[k].as_u64().unwrap_or_else(|| panic!("{k} in {r}"));
    assert_eq!(r["pace"], "free", "{r}");
    let ticks = n("ticks");
    assert_eq!(n("on_time"), ticks, "free pace: every tick on time: {r}");
    assert_eq!(n("deadline_misses"), 0, "free pace has no deadline: {r}");
    assert_eq!(n("stale_commands"), 0, "{r}");
    assert_eq!(n("arm_frames"), arm);
    assert_eq!(n("frames"), arm + ticks + stop, "{r}");
    assert_eq!(n("bytes"), frame_len * n("frames"));
    assert_eq!(r["wake_lateness"]["count"], 0, "free pace sleeps to no t_k: {r}");
    assert_eq!(r["round_trip"]["count"].as_u64(), Some(ticks));
    if ticks > 100 {
        assert_eq!(n("allocations_in_loop"), n("loans_in_loop"), "one allocation per iceoryx2 loan, no other: {r}");
    }
    assert!(r["transport_error"].is_null(), "{r}");
    ticks
}

#[test]
fn frames_on_a_pty_decode_to_the_calibrated_throttles_of_the_unchanged_controllers_commands() {
    let _g = serial();
    let (inst, out) = (instance("esc-pty"), scratch("esc-pty"));
    let pts = [[400.0, 0.02], [1500.0, 0.40], [2500.0, 0.70], [3700.0, 1.0]];
    let toml = write_esc_toml(
        &out,
        "[esc]\nprotocol = \"dshot600\"\narm_ms = 300\nmax_step = 1.0\nstop_frames = 20\n\
         [esc.calibration]\npoints = [[400.0, 0.02], [1500.0, 0.40], [2500.0, 0.70], [3700.0, 1.0]]\n",
    );
    let pty = Pty::open();
    let b = bridge(&inst, &out, &pty, &toml, &[&FREE[..], &["--set", "sim.duration=1.5"]].concat());
    let (bo, co) = Flight::start(b, ctrl(&inst, &out.join("ctrl"), &[])).finish();
    let bytes = pty.bytes();
    assert!(bo.status.success(), "bridge: {}", stderr(&bo));
    assert!(co.status.success(), "controller: {}", stderr(&co));
    // The bridge's folder holds the config it flew (the controller wrote its own elsewhere).
    let flown = common::config::Config::from_toml_str(&std::fs::read_to_string(out.join("config.toml")).unwrap());
    assert_eq!(flown.unwrap().sim.duration, 1.5);

    let r = json(&out.join("esc.json"));
    assert_eq!(r["ending"], "completed");
    assert_eq!(r["protocol"], "dshot600");
    assert_eq!(assert_free_pace_accounting(&r, 300, 20, 7), 1501);
    assert_eq!(r["bytes"].as_u64().unwrap() as usize, bytes.len());
    assert_eq!(r["disarm_reason"], "exit");
    assert_eq!(r["disarmed_at_tick"], 1501);
    let c = json(&out.join("ctrl/ctrl.json"));
    assert_eq!(c["ending"], "plant_stopped", "the controller saw the bridge as its plant: {c}");
    assert_eq!(c["answered"], 1501, "one answer per sample, none lost: {c}");

    let rows = esc_rows(&out);
    let frames = frames_match_rows(&bytes, &rows, Protocol::Dshot600);
    assert_eq!(frames.len(), 300 + 1501 + 20);
    // Arming: 300 motor-stop frames before anything else; the first command (tick 0) is the first throttle.
    assert!(rows[..300].iter().all(|r| r.phase == "arming" && r.tick.is_none()));
    assert!(frames[..300].iter().all(|f| *f == [0, 0]), "arming frames are motor stop");
    assert_eq!(r["first_throttle_frame"], 300);
    assert!(frames[300][0] >= 48 && frames[300][1] >= 48);
    // Every tick's frame is the calibration's throttle of the commanded Ω (max_step = 1: no rate limit).
    let enc = Protocol::Dshot600.encoder(false);
    let (act_lo, act_hi) = (400.0, common::Config::default().plant.omega_max());
    for (k, (f, row)) in frames[300..1801].iter().zip(&rows[300..1801]).enumerate() {
        assert_eq!((row.tick, row.phase.as_str(), row.fresh), (Some(k as u64), "armed", true), "{row:?}");
        for (m, (&w, &sent)) in row.omega.iter().zip(f).enumerate() {
            assert!(w >= act_lo - 1e-6 && w <= act_hi + 1e-6, "commanded Ω in range: {row:?}");
            let thr = predicted_throttle(&pts, w);
            let want = 48 + (thr * 1999.0).round() as u32;
            assert_eq!(sent, want, "motor {}: Ω {w} → throttle {thr} → DShot {want}, line has {sent}", m + 1);
            assert_eq!(enc.value(Motor::Throttle(thr)), want);
        }
    }
    // The controller flew the simulated bench plant to hover: Ω near sqrt(mg / 2C_T) ≈ 1482 rad/s at the end.
    assert!((rows[1800].omega[0] - 1482.0).abs() < 300.0, "{:?}", rows[1800]);
    // And the run ends with the motor-stop frames.
    assert!(rows[1801..].iter().all(|r| r.phase == "stop" && r.tick.is_none()));
    assert!(frames[1801..].iter().all(|f| *f == [0, 0]));
}

#[test]
fn free_pace_flights_repeat_frame_for_frame_and_hostile_commands_change_none() {
    let _g = serial();
    let toml_dir = scratch("esc-det");
    let toml = write_esc_toml(&toml_dir, "[esc]\nprotocol = \"dshot300\"\narm_ms = 50\nstop_frames = 5\n");
    let fly = |name: &str, inject: &[&str]| {
        let (inst, out) = (instance(name), scratch(name));
        let pty = Pty::open();
        let b = bridge(&inst, &out, &pty, &toml, &[&FREE[..], &["--set", "sim.duration=0.999"]].concat());
        let (bo, co) = Flight::start(b, ctrl(&inst, &out, inject)).finish();
        let bytes = pty.bytes();
        assert!(bo.status.success(), "{name} bridge: {}", stderr(&bo));
        assert!(co.status.success(), "{name} controller: {}", stderr(&co));
        let r = json(&out.join("esc.json"));
        assert_eq!(r["ending"], "completed", "{name}: {r}");
        assert_eq!(assert_free_pace_accounting(&r, 50, 5, 7), 1000, "{name}");
        let csv = std::fs::read_to_string(out.join("esc.csv")).unwrap();
        (bytes, csv, r)
    };
    let (bytes, csv, clean) = fly("esc-det-a", &[]);
    assert_eq!(clean["rejected"]["non_finite"], 0);
    assert_eq!(bytes.len(), 7 * (50 + 1000 + 5));
    // The same flight again, in new processes: the same bytes on the line.
    let (again, again_csv, _) = fly("esc-det-b", &[]);
    assert!(again == bytes, "a second free-pace flight sent other frames");
    assert_eq!(again_csv, csv);
    // A controller that sends a NaN command before every 10th good one, or answers every 10th
    // tick once more ahead of its sample: each refused by reason, exactly as the plant refuses it,
    // and not one frame differs.
    for (kind, reason) in [("nan", "non_finite"), ("ahead", "before_sample")] {
        let (hostile, hostile_csv, r) = fly(&format!("esc-det-{kind}"), &["--inject", kind]);
        for other in ["non_finite", "out_of_range", "future_tick", "wrong_version", "before_sample"] {
            let want = if other == reason { 100 } else { 0 };
            assert_eq!(r["rejected"][other], want, "{kind}: rejected.{other} in {r}");
        }
        assert!(hostile == bytes, "{kind}: the hostile commands changed the frames on the line");
        assert_eq!(hostile_csv, csv, "{kind}");
    }
}

#[test]
fn sigterm_ends_with_motor_stop_frames_and_steps_respect_the_rate_limit() {
    let _g = serial();
    let (inst, out) = (instance("esc-term"), scratch("esc-term"));
    let toml = write_esc_toml(&out, "[esc]\nprotocol = \"dshot600\"\nmax_step = 0.02\n");
    let pty = Pty::open();
    let mut truth = Truths::open(&inst);
    let b = bridge(&inst, &out, &pty, &toml, &[&FREE[..], &["--set", "sim.duration=120"]].concat());
    let flight = Flight::start(b, ctrl(&inst, &out, &[]));
    truth.wait_for_tick(1000);
    signal(flight.bridge(), libc::SIGTERM);
    let (bo, co) = flight.finish();
    let bytes = pty.bytes();
    assert_eq!(bo.status.code(), Some(runtime::outcome::EXIT_SIGNAL as i32), "{}", stderr(&bo));
    assert!(co.status.success(), "the controller ends cleanly: {}", stderr(&co));
    let c = json(&out.join("ctrl.json"));
    assert_eq!(c["ending"], "plant_stopped", "{c}");
    let r = json(&out.join("esc.json"));
    assert_eq!(r["ending"], "signal");
    assert_eq!(r["disarm_reason"], "signal");
    let ticks = assert_free_pace_accounting(&r, 500, 50, 7);
    assert!(ticks > 1000 && ticks < 120_001, "the signal came after tick 1000 was seen, before the end: {r}");
    assert_eq!(r["disarmed_at_tick"], ticks, "disarmed at the tick it was waiting for");
    // The controller answered every tick the bridge ran, and perhaps the one it was waiting for.
    let answered = c["answered"].as_u64().unwrap();
    assert!(answered == ticks || answered == ticks + 1, "answered {answered} of {ticks}");
    let rows = esc_rows(&out);
    let frames = frames_match_rows(&bytes, &rows, Protocol::Dshot600);
    // Default arming: 500 motor-stop frames first; then one frame per tick, all armed and fresh;
    // then exactly stop_frames = 50 motor-stop frames, and nothing after the last throttle but those.
    assert!(frames[..500].iter().all(|f| *f == [0, 0]));
    let tick_rows = &rows[500..500 + ticks as usize];
    assert!(tick_rows.iter().all(|r| r.phase == "armed" && r.fresh && r.tick.is_some()));
    assert!(frames[500..500 + ticks as usize].iter().all(|f| f[0] >= 48 && f[1] >= 48), "throttle every tick");
    assert_eq!(last_throttle_then_only_stop(&frames), 500 + ticks as usize - 1);
    assert!(rows[rows.len() - 50..].iter().all(|r| r.phase == "stop"));
    // Rate limit: 0.02 of the range per tick = 39.98 DShot steps, the first from motor stop (48).
    let throttles = &frames[500..500 + ticks as usize];
    assert!(throttles[0].iter().all(|&v| v <= 48 + 40), "soft start from zero throttle: {:?}", throttles[0]);
    let mut largest = 0;
    for w in throttles.windows(2) {
        for m in 0..2 {
            let step = w[1][m].abs_diff(w[0][m]);
            assert!(step <= 40, "step {:?} → {:?} beyond the rate limit", w[0], w[1]);
            largest = largest.max(step);
        }
    }
    assert!(largest >= 39, "the spin-up ran into the rate limit (largest step {largest})");
}

#[test]
fn a_killed_controller_leads_to_motor_stop_at_the_tick_it_was_waiting_for() {
    let _g = serial();
    let (inst, out) = (instance("esc-kill"), scratch("esc-kill"));
    let toml = write_esc_toml(&out, "[esc]\nprotocol = \"dshot300\"\n");
    let pty = Pty::open();
    let mut truth = Truths::open(&inst);
    let b = bridge(&inst, &out, &pty, &toml, &[&FREE[..], &["--set", "sim.duration=120"]].concat());
    let flight = Flight::start(b, ctrl(&inst, &out, &[]));
    truth.wait_for_tick(500);
    signal(flight.ctrl(), libc::SIGKILL);
    let bo = flight.finish_bridge();
    let bytes = pty.bytes();
    let e = stderr(&bo);
    assert_eq!(bo.status.code(), Some(runtime::outcome::EXIT_PEER_DEAD as i32), "{e}");
    assert!(e.contains("controller") && e.contains("died"), "{e}");
    let r = json(&out.join("esc.json"));
    assert_eq!(r["ending"], "peer_dead");
    assert_eq!(r["disarm_reason"], "dead_controller", "{r}");
    assert_eq!(r["controller_seen_dead"], 1, "{r}");
    let ticks = assert_free_pace_accounting(&r, 500, 50, 7);
    assert!(ticks > 500 && ticks < 120_001, "{r}");
    assert_eq!(r["disarmed_at_tick"], ticks, "disarmed at the tick whose command never came");
    let rows = esc_rows(&out);
    let frames = frames_match_rows(&bytes, &rows, Protocol::Dshot300);
    // Every tick run had its command; the next frame after the last one is motor stop.
    let last_tick = 500 + ticks as usize - 1;
    assert!(rows[500..=last_tick].iter().all(|r| r.fresh && r.phase == "armed"));
    assert_eq!(last_throttle_then_only_stop(&frames), last_tick);
    assert!(rows[last_tick + 1..].iter().all(|r| r.phase == "stop"));
    assert_eq!(rows.len(), last_tick + 1 + 50);
}

#[test]
fn a_stopped_controller_holds_a_free_pace_bridge_without_a_miss() {
    let _g = serial();
    let (inst, out) = (instance("esc-hold"), scratch("esc-hold"));
    let toml = write_esc_toml(&out, "[esc]\nprotocol = \"dshot600\"\narm_ms = 100\n");
    let pty = Pty::open();
    let mut truth = Truths::open(&inst);
    let b = bridge(&inst, &out, &pty, &toml, &[&FREE[..], &["--set", "sim.duration=120"]].concat());
    let flight = Flight::start(b, ctrl(&inst, &out, &[]));
    truth.wait_for_tick(500);
    signal(flight.ctrl(), libc::SIGSTOP);
    let start = std::time::Instant::now();
    while !is_stopped(flight.ctrl()) {
        assert!(start.elapsed() < LIMIT, "the controller never stopped");
        std::thread::sleep(Duration::from_millis(1));
    }
    // The controller is stopped: it answered at most the sample after the newest truth published
    // by now, so the bridge can run at most one more tick, then it waits (however long we look).
    let at_stop = truth.latest().expect("truth messages of the flight");
    std::thread::sleep(Duration::from_millis(500));
    let held = truth.latest().unwrap();
    assert!(held.header.tick <= at_stop.header.tick + 1, "the bridge ran on without its controller: {held:?}");
    assert_eq!((held.deadline_misses, held.header.flags & FLAG_FAILSAFE), (0, 0), "no miss, no disarm: {held:?}");
    assert_eq!(held.on_time, held.header.tick + 1);
    signal(flight.ctrl(), libc::SIGCONT);
    // It goes on where it stopped, and a signal ends it.
    truth.wait_for_tick(held.header.tick + 1000);
    signal(flight.bridge(), libc::SIGTERM);
    let (bo, co) = flight.finish();
    let bytes = pty.bytes();
    assert_eq!(bo.status.code(), Some(runtime::outcome::EXIT_SIGNAL as i32), "bridge: {}", stderr(&bo));
    assert!(co.status.success(), "controller: {}", stderr(&co));
    let r = json(&out.join("esc.json"));
    assert_eq!(r["ending"], "signal", "{r}");
    let ticks = assert_free_pace_accounting(&r, 100, 50, 7);
    assert!(ticks > held.header.tick + 1000, "{r}");
    let rows = esc_rows(&out);
    frames_match_rows(&bytes, &rows, Protocol::Dshot600);
    assert!(rows.iter().filter(|r| r.tick.is_some()).all(|r| r.fresh && r.phase == "armed"));
}

#[test]
fn a_controller_whose_every_answer_is_refused_ends_a_free_pace_run_with_motor_stop() {
    let _g = serial();
    let (inst, out) = (instance("esc-rpm"), scratch("esc-rpm"));
    let toml = write_esc_toml(&out, "[esc]\nprotocol = \"dshot600\"\narm_ms = 20\nstop_frames = 5\n");
    let pty = Pty::open();
    let extra = [&FREE[..], &["--set", "lockstep.startup_timeout_ms=3000"]].concat();
    let b = bridge(&inst, &out, &pty, &toml, &extra);
    // Every command in rpm instead of rad/s: all out of range.
    let (bo, co) = Flight::start(b, ctrl(&inst, &out, &["--inject", "rpm"])).finish();
    let bytes = pty.bytes();
    let e = stderr(&bo);
    assert_eq!(bo.status.code(), Some(runtime::outcome::EXIT_OTHER as i32), "{e}");
    assert!(e.contains("no valid command") && e.contains("out_of_range"), "{e}");
    assert!(co.status.success(), "controller: {}", stderr(&co));
    let r = json(&out.join("esc.json"));
    assert_eq!(r["ending"], "commands_rejected", "{r}");
    assert_eq!(r["disarm_reason"], "commands_rejected", "{r}");
    assert_eq!((r["ticks"].as_u64(), r["on_time"].as_u64()), (Some(0), Some(0)), "{r}");
    assert_eq!(r["rejected"]["out_of_range"], 1, "the one answer to tick 0: {r}");
    assert!(r["first_throttle_frame"].is_null(), "{r}");
    let rows = esc_rows(&out);
    let frames = frames_match_rows(&bytes, &rows, Protocol::Dshot600);
    assert_eq!(frames, vec![[0, 0]; 20 + 5], "arming and motor stop, never a throttle");
}

/// The one real-time test: the controller stopped long enough for the bridge to count
/// `failsafe.after_misses` misses in a row, then continued. Whatever the scheduler does, every
/// tick is accounted for, every frame is on the line, the first run of 20 misses disarms on its
/// 20th tick, and from there on nothing but motor stop goes out although the controller answers again.
#[test]
fn consecutive_misses_disarm_for_good_even_when_the_controller_comes_back() {
    let _g = serial();
    let (inst, out) = (instance("esc-stop"), scratch("esc-stop"));
    let toml = write_esc_toml(&out, "[esc]\nprotocol = \"dshot600\"\narm_ms = 200\n");
    let pty = Pty::open();
    let b = bridge(&inst, &out, &pty, &toml, &["--set", "sim.duration=60", "--set", "failsafe.after_misses=20"]);
    let flight = Flight::start(b, ctrl(&inst, &out, &[]));
    let before = wait_for_tick(&inst, 300, LIMIT);
    signal(flight.ctrl(), libc::SIGSTOP);
    // The stall lasts until the bridge has counted the misses and disarmed (its truth says failsafe).
    let disarmed = wait_for_truth(&inst, LIMIT, "disarm after 20 misses", |t| {
        t.deadline_misses >= before.deadline_misses + 20 && t.header.flags & FLAG_FAILSAFE != 0
    });
    signal(flight.ctrl(), libc::SIGCONT);
    // The controller answers in time again, 200 times, while the bridge stays disarmed.
    wait_for_truth(&inst, LIMIT, "the controller back", |t| t.on_time >= disarmed.on_time + 200);
    signal(flight.bridge(), libc::SIGTERM);
    let (bo, co) = flight.finish();
    let bytes = pty.bytes();
    assert_eq!(bo.status.code(), Some(runtime::outcome::EXIT_SIGNAL as i32), "bridge: {}", stderr(&bo));
    assert!(co.status.success(), "controller: {}", stderr(&co));
    let r = json(&out.join("esc.json"));
    let n = |k: &str| r[k].as_u64().unwrap();
    assert_eq!(r["pace"], "realtime");
    assert_eq!(r["ending"], "signal");
    assert_eq!(r["disarm_reason"], "failsafe", "latched: the first reason stays: {r}");
    let ticks = n("ticks");
    assert_eq!(n("on_time") + n("deadline_misses"), ticks, "every tick accounted for: {r}");
    assert!(n("deadline_misses") >= 20, "{r}");
    assert_eq!(n("frames"), 200 + ticks + 50, "arming + one per tick + stop frames: {r}");
    assert_eq!(n("bytes"), 7 * n("frames"));
    assert_eq!(n("bytes") as usize, bytes.len());
    let rows = esc_rows(&out);
    let frames = frames_match_rows(&bytes, &rows, Protocol::Dshot600);
    assert!(frames[..200].iter().all(|f| *f == [0, 0]), "arming frames are motor stop");
    // The first run of 20 misses in a row: motor stop on its 20th tick exactly.
    let ticks_rows: Vec<(usize, &Row)> = rows.iter().enumerate().filter(|(_, r)| r.tick.is_some()).collect();
    assert_eq!(ticks_rows.len() as u64, ticks);
    let mut run = 0;
    let mut disarm_at = None;
    for (i, row) in &ticks_rows {
        run = if row.fresh { 0 } else { run + 1 };
        if run == 20 {
            disarm_at = Some(*i);
            break;
        }
        assert_eq!(row.phase, "armed", "{row:?}");
        if !row.omega[0].is_nan() {
            assert_ne!(frames[*i], [0, 0], "throttle until the failsafe: {row:?}");
        }
    }
    let at = disarm_at.expect("a run of 20 misses");
    assert_eq!(rows[at].tick.unwrap(), n("disarmed_at_tick"));
    assert!(frames[at..].iter().all(|f| *f == [0, 0]), "motor stop from the 20th miss on");
    assert!(rows[at..].iter().filter(|r| r.tick.is_some()).all(|r| r.phase == "disarmed"));
    // The controller came back (fresh commands again), yet the bridge stayed disarmed.
    assert!(rows[at..].iter().filter(|r| r.fresh).count() >= 200, "the controller answered again");
    assert!(rows[rows.len() - 50..].iter().all(|r| r.phase == "stop"));
}

#[test]
fn replay_source_feeds_a_recorded_run_to_the_unchanged_controller() {
    let _g = serial();
    let rec = scratch("esc-rec");
    let mut f = quadstep!();
    f.args(["fly", "--instance", &instance("esc-rec"), "--pace", "free", "--ticks", "800", "--out"]).arg(&rec);
    f.args(gentle());
    let o = run(f, LIMIT);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (inst, out) = (instance("esc-replay"), scratch("esc-replay"));
    let toml = write_esc_toml(&out, "[esc]\nprotocol = \"pwm\"\narm_ms = 100\n");
    let pty = Pty::open();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_quadstep-esc-under-test"));
    cmd.args(["--instance", &inst, "--serial", &pty.slave, "--baud", "1000000", "--source", "replay", "--replay"]);
    cmd.arg(&rec).arg("--esc-config").arg(&toml).arg("--out").arg(&out).args(gentle()).args(FREE);
    let b = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let (bo, co) = Flight::start(b, ctrl(&inst, &out, &[])).finish();
    let bytes = pty.bytes();
    assert!(bo.status.success(), "bridge: {}", stderr(&bo));
    assert!(co.status.success(), "controller: {}", stderr(&co));
    let r = json(&out.join("esc.json"));
    assert_eq!(r["source"], "replay");
    assert_eq!(r["ending"], "completed");
    assert_eq!(assert_free_pace_accounting(&r, 100, 50, 11), 800, "the replay's 800 rows, one per tick");
    assert_eq!(json(&out.join("ctrl.json"))["answered"], 800);
    // The replay gives the controller the very samples of the recorded run (plant_record.bin), in
    // order, so the unchanged controller answers every one with the recorded command, bit for bit.
    let recorded: Vec<PlantRecord> = runtime::record::read(&rec.join("plant_record.bin")).unwrap();
    assert_eq!(recorded.len(), 800);
    let seen: Vec<CtrlRecord> = runtime::record::read(&out.join("ctrl_record.bin")).unwrap();
    assert_eq!(seen.len(), 800);
    for (k, (s, rec)) in seen.iter().zip(&recorded).enumerate() {
        assert_eq!(s.sample.header.tick, k as u64);
        assert_eq!(s.sample.state(), rec.sample.state(), "tick {k}: the controller got the recorded sample");
        let c = &rec.command;
        assert_eq!(s.command.planar_omega(), c.planar_omega(), "tick {k}: commanded otherwise");
    }
    let rows = esc_rows(&out);
    let tick_rows: Vec<&Row> = rows.iter().filter(|r| r.tick.is_some()).collect();
    assert_eq!(tick_rows.len(), 800);
    for (k, row) in tick_rows.iter().enumerate() {
        let c = &recorded[k].command;
        assert_eq!(row.tick, Some(k as u64));
        assert!(row.fresh, "{row:?}");
        assert_eq!(row.omega, c.planar_omega(), "tick {k}: the bridge got another command than recorded");
    }
    let frames = frames_match_rows(&bytes, &rows, Protocol::Pwm);
    assert_eq!(bytes.len(), 11 * frames.len());
    assert!(frames[..100].iter().all(|f| *f == [1_000_000, 1_000_000]), "PWM arming frames at 1000 µs");
    assert!(frames.iter().all(|f| f.iter().all(|v| (1_000_000..=2_000_000).contains(v))));
}

#[test]
fn bad_esc_config_serial_and_baud_are_refused_by_name() {
    let _g = serial();
    let (inst, out) = (instance("esc-bad"), scratch("esc-bad"));
    let pty = Pty::open();
    let cases: [(&str, &str, i32, &[&str]); 5] = [
        (
            "[esc.calibration]\npoints = [[400.0, 0.0], [2000.0, 0.6], [1800.0, 0.8]]\n",
            "115200",
            2,
            &["esc.calibration.points[2]", "strictly monotonic"],
        ),
        ("[esc]\narm_mss = 3\n", "115200", 2, &["arm_mss"]),
        ("[esc]\nmax_step = 2.0\n", "115200", 2, &["esc.max_step", "(0, 1]"]),
        ("[esc]\nprotocol = \"dshot600\"\n", "57600", 2, &["--baud 57600", "dshot600", "7000"]),
        ("", "12345", 2, &["--baud 12345", "115200"]),
    ];
    for (body, baud, code, needles) in cases {
        let toml = write_esc_toml(&out, body);
        let mut c = Command::new(env!("CARGO_BIN_EXE_quadstep-esc-under-test"));
        c.args(["--instance", &inst, "--serial", &pty.slave, "--baud", baud, "--esc-config"]).arg(&toml);
        c.arg("--out").arg(&out).args(gentle());
        let o = run(c, LIMIT);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(code), "{body}: {e}");
        for n in needles {
            assert!(e.contains(n), "{body}: expected `{n}` in: {e}");
        }
    }
    let toml = write_esc_toml(&out, "");
    let mut c = Command::new(env!("CARGO_BIN_EXE_quadstep-esc-under-test"));
    c.args(["--instance", &inst, "--serial", "/dev/null", "--esc-config"]).arg(&toml).args(gentle());
    let o = run(c, LIMIT);
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(runtime::outcome::EXIT_STARTUP as i32), "{e}");
    assert!(e.contains("/dev/null") && e.contains("not a serial device"), "{e}");
    assert!(pty.bytes().is_empty(), "nothing reaches the line when the start-up is refused");
}
