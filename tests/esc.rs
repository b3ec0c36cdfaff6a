//! The ESC bridge for real: `quadstep-esc` in the plant's place, the unchanged
//! controller role (`quadstep ctrl`), and a pseudo-terminal standing in for the
//! serial line to the ESCs. The frames read back from the pty master are decoded
//! and checked against the calibration, the arming sequence, the rate limit and
//! the motor stop on SIGTERM and on a killed controller.

use std::fs::File;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use common::record::{CtrlRecord, PlantRecord};
use esc_bridge::encoding::{decode_stream, Motor, Protocol};
use integration::{gentle, instance, json, quadstep, run, scratch, serial, wait_with_watchdog};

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

fn bridge(inst: &str, out: &Path, pty: &Pty, esc_toml: &Path, extra: &[&str]) -> Child {
    let mut c = Command::new(env!("CARGO_BIN_EXE_quadstep-esc-under-test"));
    c.args(["--instance", inst, "--serial", &pty.slave, "--baud", "115200", "--esc-config"]).arg(esc_toml);
    c.arg("--out").arg(out).args(gentle()).args(extra);
    c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()
}

/// The unchanged controller role, exactly as against the plant.
fn ctrl(inst: &str, out: &Path) -> Child {
    let mut c = quadstep!();
    c.args(["ctrl", "--instance", inst, "--out"]).arg(out).args(gentle());
    c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()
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
    let b = bridge(&inst, &out, &pty, &toml, &["--set", "sim.duration=1.5"]);
    let c = ctrl(&inst, &out);
    let (bo, co) = (wait_with_watchdog(b, LIMIT), wait_with_watchdog(c, LIMIT));
    let bytes = pty.bytes();
    assert!(bo.status.success(), "bridge: {}", String::from_utf8_lossy(&bo.stderr));
    assert!(co.status.success(), "controller: {}", String::from_utf8_lossy(&co.stderr));

    let r = json(&out.join("esc.json"));
    let n = |k: &str| r[k].as_u64().unwrap();
    assert_eq!(r["ending"], "completed");
    assert_eq!(r["protocol"], "dshot600");
    assert_eq!(n("ticks"), 1501);
    assert_eq!(n("on_time") + n("deadline_misses"), 1501, "every tick accounted for: {r}");
    assert!(n("on_time") > 1400, "the controller answered in time: {r}");
    assert_eq!(n("frames"), 300 + 1501 + 20);
    assert_eq!(n("bytes") as usize, bytes.len());
    assert_eq!(n("bytes"), 7 * n("frames"));
    let (a, l) = (n("allocations_in_loop"), n("loans_in_loop"));
    assert!(a == l || n("deadline_misses") >= 5, "{a} allocations for {l} iceoryx2 loans: {r}");
    let c = json(&out.join("ctrl.json"));
    assert_eq!(c["ending"], "plant_stopped", "the controller saw the bridge as its plant: {c}");
    // Every command the bridge took in time was answered; on a loaded machine the controller may
    // lose a sample or two from its 4-deep buffer, never more than the ticks.
    let answered = c["answered"].as_u64().unwrap();
    assert!(answered >= n("on_time") && answered <= 1501, "answered {answered}: {c}");

    let rows = esc_rows(&out);
    let frames = frames_match_rows(&bytes, &rows, Protocol::Dshot600);
    // Arming: 300 motor-stop frames before anything else, and the first throttle only after them.
    assert!(rows[..300].iter().all(|r| r.phase == "arming" && r.tick.is_none()));
    assert!(frames[..300].iter().all(|f| *f == [0, 0]), "arming frames are motor stop");
    let first_throttle = frames.iter().position(|f| f[0] >= 48 || f[1] >= 48).unwrap();
    assert!(first_throttle >= 300, "arming precedes throttle: first throttle at frame {first_throttle}");
    assert_eq!(r["first_throttle_frame"].as_u64().unwrap() as usize, first_throttle);
    // Every armed frame is the calibration's throttle of the commanded Ω (max_step = 1: no rate limit).
    let enc = Protocol::Dshot600.encoder(false);
    let (act_lo, act_hi) = (400.0, common::Config::default().plant.omega_max());
    let mut checked = 0;
    for (f, row) in frames.iter().zip(&rows).filter(|(_, r)| r.tick.is_some()) {
        assert_eq!(row.phase, "armed", "{row:?}");
        if row.omega[0].is_nan() {
            assert_eq!(*f, [0, 0], "no throttle before the first command: {row:?}");
            continue;
        }
        for (m, (&w, &sent)) in row.omega.iter().zip(f).enumerate() {
            assert!(w >= act_lo - 1e-6 && w <= act_hi + 1e-6, "commanded Ω in range: {row:?}");
            let thr = predicted_throttle(&pts, w);
            let want = 48 + (thr * 1999.0).round() as u32;
            assert_eq!(sent, want, "motor {}: Ω {w} → throttle {thr} → DShot {want}, line has {sent}", m + 1);
            assert_eq!(enc.value(Motor::Throttle(thr)), want);
        }
        checked += 1;
    }
    assert!(checked > 1400, "{checked} frames checked");
    // The controller flew the simulated bench plant to hover: Ω near sqrt(mg / 2C_T) ≈ 1482 rad/s at the end.
    let last = rows.iter().rev().find(|r| r.tick.is_some() && r.fresh).unwrap();
    assert!(last.tick.unwrap() > 1400 && (last.omega[0] - 1482.0).abs() < 300.0, "{last:?}");
    // And the run ends with the motor-stop frames.
    assert!(rows[rows.len() - 20..].iter().all(|r| r.phase == "stop"));
    assert!(frames[frames.len() - 20..].iter().all(|f| *f == [0, 0]));
}

/// Index of the last throttle frame and checks that everything after it is motor stop.
fn last_throttle_then_only_stop(frames: &[[u32; 2]]) -> usize {
    let last = frames.iter().rposition(|f| f[0] != 0 || f[1] != 0).expect("some throttle was sent");
    assert!(frames[last + 1..].iter().all(|f| *f == [0, 0]));
    last
}

#[test]
fn sigterm_ends_with_motor_stop_frames_and_steps_respect_the_rate_limit() {
    let _g = serial();
    let (inst, out) = (instance("esc-term"), scratch("esc-term"));
    let toml = write_esc_toml(&out, "[esc]\nmax_step = 0.02\n");
    let pty = Pty::open();
    let b = bridge(&inst, &out, &pty, &toml, &["--set", "sim.duration=30"]);
    let c = ctrl(&inst, &out);
    std::thread::sleep(Duration::from_millis(2000));
    signal(&b, libc::SIGTERM);
    let (bo, co) = (wait_with_watchdog(b, LIMIT), wait_with_watchdog(c, LIMIT));
    let bytes = pty.bytes();
    assert_eq!(bo.status.code(), Some(common::run::EXIT_SIGNAL as i32), "{}", String::from_utf8_lossy(&bo.stderr));
    assert!(co.status.success(), "the controller ends cleanly: {}", String::from_utf8_lossy(&co.stderr));
    let r = json(&out.join("esc.json"));
    assert_eq!(r["ending"], "signal");
    assert_eq!(r["disarm_reason"], "signal");
    let rows = esc_rows(&out);
    let frames = frames_match_rows(&bytes, &rows, Protocol::Dshot600);
    let last = last_throttle_then_only_stop(&frames);
    assert!(frames.len() - 1 - last >= 50, "at least stop_frames = 50 motor-stop frames after the last throttle");
    assert!(rows[rows.len() - 50..].iter().all(|r| r.phase == "stop"));
    // Default arming: 500 motor-stop frames first.
    assert!(frames[..500].iter().all(|f| *f == [0, 0]));
    // Rate limit: 0.02 of the range per tick = 39.98 DShot steps, the first from motor stop (48).
    let throttles: Vec<[u32; 2]> = frames.iter().copied().filter(|f| f[0] >= 48).collect();
    assert!(throttles.len() > 1000, "{} throttle frames", throttles.len());
    assert!(throttles[0].iter().all(|&v| v <= 48 + 40), "soft start from zero throttle: {:?}", throttles[0]);
    for w in throttles.windows(2) {
        for m in 0..2 {
            assert!(w[1][m].abs_diff(w[0][m]) <= 41, "step {:?} → {:?} beyond the rate limit", w[0], w[1]);
        }
    }
}

#[test]
fn a_killed_controller_leads_to_motor_stop_within_the_failsafe_ticks() {
    let _g = serial();
    let (inst, out) = (instance("esc-kill"), scratch("esc-kill"));
    let toml = write_esc_toml(&out, "[esc]\nprotocol = \"dshot300\"\n");
    let pty = Pty::open();
    let b = bridge(&inst, &out, &pty, &toml, &["--set", "sim.duration=30", "--set", "failsafe.after_misses=20"]);
    let mut c = ctrl(&inst, &out);
    std::thread::sleep(Duration::from_millis(2000));
    signal(&c, libc::SIGKILL);
    let _ = c.wait();
    let bo = wait_with_watchdog(b, LIMIT);
    let bytes = pty.bytes();
    let e = String::from_utf8_lossy(&bo.stderr);
    assert_eq!(bo.status.code(), Some(common::run::EXIT_PEER_DEAD as i32), "{e}");
    assert!(e.contains("controller") && e.contains("died"), "{e}");
    let r = json(&out.join("esc.json"));
    assert_eq!(r["ending"], "peer_dead");
    let rows = esc_rows(&out);
    let frames = frames_match_rows(&bytes, &rows, Protocol::Dshot300);
    let last_fresh = rows.iter().rposition(|r| r.fresh).unwrap();
    let first_stop = last_fresh + frames[last_fresh..].iter().position(|f| *f == [0, 0]).unwrap();
    assert!(
        first_stop - last_fresh <= 20,
        "motor stop {} ticks after the last command; failsafe.after_misses = 20",
        first_stop - last_fresh
    );
    let last = last_throttle_then_only_stop(&frames);
    assert!(last < first_stop);
    assert!(matches!(r["disarm_reason"].as_str(), Some("dead_controller" | "failsafe")), "{r}");
    assert!(r["controller_seen_dead"].as_u64().unwrap() >= 1);
}

#[test]
fn consecutive_misses_disarm_for_good_even_when_the_controller_comes_back() {
    let _g = serial();
    let (inst, out) = (instance("esc-stop"), scratch("esc-stop"));
    let toml = write_esc_toml(&out, "[esc]\narm_ms = 200\n");
    let pty = Pty::open();
    let b = bridge(&inst, &out, &pty, &toml, &["--set", "sim.duration=3.0", "--set", "failsafe.after_misses=20"]);
    let c = ctrl(&inst, &out);
    std::thread::sleep(Duration::from_millis(1500));
    signal(&c, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(150));
    signal(&c, libc::SIGCONT);
    let (bo, co) = (wait_with_watchdog(b, LIMIT), wait_with_watchdog(c, LIMIT));
    let bytes = pty.bytes();
    assert!(bo.status.success(), "bridge: {}", String::from_utf8_lossy(&bo.stderr));
    assert!(co.status.success(), "controller: {}", String::from_utf8_lossy(&co.stderr));
    let r = json(&out.join("esc.json"));
    assert_eq!(r["disarm_reason"], "failsafe", "{r}");
    let rows = esc_rows(&out);
    let frames = frames_match_rows(&bytes, &rows, Protocol::Dshot600);
    // The first run of 20 misses in a row: motor stop on its 20th tick exactly.
    let ticks: Vec<(usize, &Row)> = rows.iter().enumerate().filter(|(_, r)| r.tick.is_some()).collect();
    let mut run = 0;
    let mut disarm_at = None;
    for (i, row) in &ticks {
        run = if row.fresh { 0 } else { run + 1 };
        if run == 20 {
            disarm_at = Some(*i);
            break;
        }
        if !row.omega[0].is_nan() {
            assert_ne!(frames[*i], [0, 0], "throttle until the failsafe: {row:?}");
        }
    }
    let at = disarm_at.expect("a run of 20 misses");
    assert_eq!(rows[at].tick.unwrap(), r["disarmed_at_tick"].as_u64().unwrap());
    assert!(frames[at..].iter().all(|f| *f == [0, 0]), "motor stop from the 20th miss on");
    // The controller came back (fresh commands again), yet the bridge stayed disarmed.
    assert!(rows[at..].iter().filter(|r| r.fresh).count() > 500, "the controller answered again");
    assert!(rows[at..].iter().filter(|r| r.tick.is_some()).all(|r| r.phase == "disarmed"));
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
    let toml = write_esc_toml(&out, "[esc]\nprotocol = \"msp\"\narm_ms = 100\n");
    let pty = Pty::open();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_quadstep-esc-under-test"));
    cmd.args(["--instance", &inst, "--serial", &pty.slave, "--baud", "1000000", "--source", "replay", "--replay"]);
    cmd.arg(&rec).arg("--esc-config").arg(&toml).arg("--out").arg(&out).args(gentle());
    let b = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let c = ctrl(&inst, &out);
    let (bo, co) = (wait_with_watchdog(b, LIMIT), wait_with_watchdog(c, LIMIT));
    let bytes = pty.bytes();
    assert!(bo.status.success(), "bridge: {}", String::from_utf8_lossy(&bo.stderr));
    assert!(co.status.success(), "controller: {}", String::from_utf8_lossy(&co.stderr));
    let r = json(&out.join("esc.json"));
    assert_eq!(r["source"], "replay");
    assert_eq!(r["ticks"], 800, "the replay's 800 rows, one per tick");
    let answered = json(&out.join("ctrl.json"))["answered"].as_u64().unwrap();
    assert!(answered >= r["on_time"].as_u64().unwrap() && answered <= 800, "answered {answered}: {r}");
    let rows = esc_rows(&out);
    // The replay gives the controller the very samples of the recorded run (plant_record.bin), so
    // the unchanged controller answers with the recorded commands, bit for bit, for as long as it
    // has seen every sample in order (a loaded machine may make it lose one from its buffer;
    // from there its integrators differ from the recorded run's).
    let recorded: Vec<PlantRecord> = common::record::read(&rec.join("plant_record.bin")).unwrap();
    assert_eq!(recorded.len(), 800);
    let seen: Vec<CtrlRecord> = common::record::read(&out.join("ctrl_record.bin")).unwrap();
    assert_eq!(seen.len() as u64, answered);
    for s in &seen {
        let k = s.sample.header.tick as usize;
        assert_eq!(s.sample.state(), recorded[k].sample.state(), "tick {k}: the controller got the recorded sample");
    }
    let intact = seen.iter().enumerate().take_while(|(i, s)| s.sample.header.tick == *i as u64).count();
    assert!(intact >= 100, "only the first {intact} samples arrived in order");
    for s in &seen[..intact] {
        let (k, c) = (s.sample.header.tick as usize, &recorded[s.sample.header.tick as usize].command);
        assert_eq!([s.command.omega1, s.command.omega2], [c.omega1, c.omega2], "tick {k}: commanded otherwise");
    }
    let mut same = 0;
    for row in rows.iter().filter(|r| r.fresh && r.tick.unwrap() < intact as u64) {
        let k = row.tick.unwrap() as usize;
        let c = &recorded[k].command;
        assert_eq!(row.omega, [c.omega1, c.omega2], "tick {k}: the bridge got another command than recorded");
        same += 1;
    }
    assert!(same >= intact / 2, "{same} of {intact} ticks compared on the bridge's side");
    let frames = frames_match_rows(&bytes, &rows, Protocol::Msp);
    assert_eq!(bytes.len(), 22 * frames.len());
    assert!(frames[..100].iter().all(|f| *f == [1000, 1000]), "MSP arming frames at 1000");
    assert!(frames.iter().all(|f| f.iter().all(|v| (1000..=2000).contains(v))));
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
        ("[esc]\nprotocol = \"msp\"\n", "115200", 2, &["--baud 115200", "msp", "22000"]),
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
    assert_eq!(o.status.code(), Some(common::run::EXIT_STARTUP as i32), "{e}");
    assert!(e.contains("/dev/null") && e.contains("not a serial device"), "{e}");
    assert!(pty.bytes().is_empty(), "nothing reaches the line when the start-up is refused");
}
