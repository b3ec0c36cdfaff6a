//! The two processes for real over Zenoh (issue 14): a free-pace flight bit-identical to the
//! in-process run, a killed and a restarted controller handled as over iceoryx2, and a flight
//! across two network namespaces joined by a veth pair (root only; skipped with the reason).

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bench::launcher::FlyOptions;
use common::config::ControllerKind;
use common::wire::{Truth, FLAG_FAILSAFE};
use integration::{
    assert_a_second_controller_took_over, assert_trace_is_the_in_process_flight, gentle, in_process_csv, instance,
    json, quadstep, run, scratch, serial, wait_with_watchdog,
};
use transports::zenoh_link::{ZenohOptions, ZenohTruthMonitor};

const LIMIT: Duration = Duration::from_secs(120);

/// A free TCP port on loopback (the kernel's pick, released for the plant to listen on).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: signalling our own child by pid.
    unsafe { libc::kill(child.id() as libc::pid_t, sig) };
}

/// Kills a child still running when the test ends, however it ends.
struct Reap(Option<Child>);

impl Drop for Reap {
    fn drop(&mut self) {
        if let Some(c) = &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Reap {
    fn take(&mut self) -> Child {
        self.0.take().unwrap()
    }
}

fn spawn_role(role: &str, inst: &str, out: &Path, transport: &[String], extra: &[&str]) -> Reap {
    let mut c = quadstep!();
    c.args([role, "--instance", inst, "--out"]).arg(out).args(gentle()).args(transport).args(extra);
    Reap(Some(c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()))
}

/// Waits until the truth seen by `m` satisfies `pred`; panics after `limit`.
fn until(m: &ZenohTruthMonitor, limit: Duration, what: &str, pred: impl Fn(&Truth) -> bool) -> Truth {
    let start = Instant::now();
    loop {
        if let Some(t) = m.latest() {
            if pred(&t) {
                return t;
            }
        }
        assert!(start.elapsed() < limit, "{what}: not seen on the zenoh truth stream within {limit:?}");
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn trace_rows(out: &Path) -> usize {
    let t = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    t.lines().count() - 1
}

#[test]
fn free_pace_flight_over_zenoh_equals_the_in_process_simulation_bit_for_bit() {
    let _g = serial();
    // The second flight runs Zenoh's low-latency transport, set by a Zenoh config file.
    let lowlatency = scratch("zdet-config").join("lowlatency.json5");
    std::fs::write(&lowlatency, "{ transport: { unicast: { lowlatency: true, qos: { enabled: false } } } }").unwrap();
    for (kind, config) in [(ControllerKind::Aibc, None), (ControllerKind::Cpid, Some(&lowlatency))] {
        let out = scratch(&format!("zdet-{}", kind.name()));
        let mut c = quadstep!();
        c.args(["fly", "--transport", "zenoh", "--instance", &instance("zdet"), "--out"]).arg(&out).args(gentle());
        c.args(["--pace", "free", "--ticks", "2000", "--controller", kind.name(), "--timeout", "100"]);
        if let Some(f) = config {
            c.arg("--zenoh-config").arg(f);
        }
        let o = run(c, LIMIT);
        assert!(o.status.success(), "{kind:?}: {}", String::from_utf8_lossy(&o.stderr));
        assert_trace_is_the_in_process_flight(&out, kind, 2000, &format!("{kind:?}"));
        // Accounting per transport: over Zenoh the loop's thread allocates inside Zenoh's `put`
        // (ALLOCS_PER_SEND = 2 per message, counted as loans) and a constant few beyond them (2
        // measured at 2 000 and at 20 000 ticks: not per tick), which are not traced to their source.
        let r = json(&out.join("report.json"));
        assert_eq!(r["on_time"], 2000, "{r}");
        for side in ["plant", "ctrl"] {
            let a = r[side]["allocations_in_loop"].as_u64().unwrap();
            let l = r[side]["loans_in_loop"].as_u64().unwrap();
            assert!(l > 1000, "{side}: {l}");
            if config.is_none() {
                assert!(
                    a >= l && a - l <= 8,
                    "{side}: {a} allocations on the loop thread for {l} counted in zenoh's puts"
                );
            } else {
                // Zenoh's low-latency transport writes on the caller's thread: 8 allocations per
                // message that goes on the wire instead of 2 (measured: plant 19 000 and ctrl 15 200
                // at 2 000 ticks, 39 000 and 31 200 at 4 000; the truth has no subscriber here and
                // stays at 2). Still a constant per message, never growing with the run.
                assert!(a >= l && a <= 4 * l + 8, "{side}: {a} allocations on the loop thread for {l} loans");
            }
        }
    }
}

#[test]
fn a_zenoh_config_file_that_zenoh_cannot_read_is_refused_by_name_before_any_loop() {
    let bad = scratch("zconf-bad").join("bad.json5");
    std::fs::write(&bad, "{ transport: { unicast: { lowlatency: \"yes please\" } } }").unwrap();
    let out = scratch("zconf-bad-run");
    let mut c = quadstep!();
    c.args(["plant", "--instance", &instance("zconf"), "--transport", "zenoh", "--zenoh-config"]).arg(&bad);
    c.arg("--out").arg(&out);
    let o = run(c, LIMIT);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("--zenoh-config") && err.contains("bad.json5"), "{err}");
    // Over iceoryx2 the flag means nothing and is refused as such.
    let mut c = quadstep!();
    c.args(["plant", "--instance", &instance("zconf"), "--zenoh-config"]).arg(&bad).arg("--out").arg(&out);
    let o = run(c, LIMIT);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("--zenoh-config needs --transport zenoh"), "{err}");
}

/// The config of the kill tests: 3 s at real-time pace.
const RT: [&str; 4] = ["--set", "lockstep.pace=realtime", "--set", "sim.duration=3.0"];

/// A real-time flight over Zenoh on loopback whose controller was SIGKILLed at tick 700 (seen on
/// the truth stream); the plant still runs.
struct KilledController {
    inst: String,
    out: std::path::PathBuf,
    monitor: ZenohTruthMonitor,
    plant: Reap,
    /// This flight's endpoint.
    ep: String,
}

/// The transport flags of a role on endpoint `ep` (`flag`: `--listen` or `--connect`).
fn zenoh_flags(ep: &str, flag: &str) -> Vec<String> {
    vec!["--transport".to_string(), "zenoh".to_string(), flag.to_string(), ep.to_string()]
}

impl KilledController {
    fn fly(name: &str) -> Self {
        let (inst, out) = (instance(name), scratch(name));
        let ep = format!("tcp/127.0.0.1:{}", free_port());
        let monitor = ZenohTruthMonitor::open(&inst, &ZenohOptions { connect: vec![ep.clone()], ..Default::default() })
            .expect("zenoh truth monitor");
        let plant = spawn_role("plant", &inst, &out, &zenoh_flags(&ep, "--listen"), &RT);
        let mut ctrl = spawn_role("ctrl", &inst, &out, &zenoh_flags(&ep, "--connect"), &RT);
        until(&monitor, LIMIT, "tick 700", |t| t.header.tick >= 700);
        let mut c = ctrl.take();
        signal(&c, libc::SIGKILL);
        let _ = c.wait();
        Self { inst, out, monitor, plant, ep }
    }
}

#[test]
fn over_zenoh_a_killed_controller_is_noticed_and_a_restarted_one_takes_over() {
    let _g = serial();
    let KilledController { inst, out, monitor, mut plant, ep } = KilledController::fly("zkill");
    // The plant noticed (misses, then its liveliness subscriber saw the token go): failsafe.
    until(&monitor, LIMIT, "failsafe", |t| t.header.flags & FLAG_FAILSAFE != 0);
    let mut ctrl2 = spawn_role("ctrl", &inst, &out, &zenoh_flags(&ep, "--connect"), &RT);
    let p = wait_with_watchdog(plant.take(), LIMIT);
    let c2 = wait_with_watchdog(ctrl2.take(), LIMIT);
    assert!(p.status.success(), "plant: {}", String::from_utf8_lossy(&p.stderr));
    assert!(c2.status.success(), "new controller: {}", String::from_utf8_lossy(&c2.stderr));
    assert_a_second_controller_took_over(&out);
    assert_eq!(trace_rows(&out), 3001);
    let c = json(&out.join("ctrl.json"));
    assert!(c["answered"].as_u64().unwrap() > 100, "the second controller answered: {c}");
}

#[test]
fn over_zenoh_a_killed_controller_without_a_successor_ends_the_plant_as_peer_dead() {
    let _g = serial();
    let KilledController { out, mut plant, .. } = KilledController::fly("zalone");
    let p = wait_with_watchdog(plant.take(), LIMIT);
    let e = String::from_utf8_lossy(&p.stderr);
    assert_eq!(p.status.code(), Some(runtime::outcome::EXIT_PEER_DEAD as i32), "{e}");
    let r = json(&out.join("plant.json"));
    let n = |k: &str| r[k].as_u64().unwrap();
    assert_eq!(r["ending"], "peer_dead", "{r}");
    assert_eq!(n("ticks"), 3001);
    assert_eq!(n("on_time") + n("deadline_misses"), 3001, "every tick accounted for");
    assert_eq!(r["in_failsafe_at_end"], true);
    assert_eq!(n("controller_seen_dead"), 1, "{r}");
}

/// Two network namespaces joined by a veth pair, removed on drop whatever happens.
struct Netns {
    names: [String; 2],
}

impl Netns {
    fn ip(args: &[&str]) -> Result<(), String> {
        bench::benchmarks::netns::ip(args)
    }

    /// Creates `qs-a-<tag>` (10.77.0.1/30) and `qs-b-<tag>` (10.77.0.2/30), linked by a veth pair.
    fn create(tag: &str) -> Result<Self, String> {
        let n = Self { names: [format!("qs-a-{tag}"), format!("qs-b-{tag}")] };
        let [a, b] = [n.names[0].as_str(), n.names[1].as_str()];
        Self::ip(&["netns", "add", a])?;
        Self::ip(&["netns", "add", b])?;
        Self::ip(&["-n", a, "link", "add", "veth-a", "type", "veth", "peer", "name", "veth-b", "netns", b])?;
        Self::ip(&["-n", a, "addr", "add", "10.77.0.1/30", "dev", "veth-a"])?;
        Self::ip(&["-n", b, "addr", "add", "10.77.0.2/30", "dev", "veth-b"])?;
        for (ns, dev) in [(a, "veth-a"), (b, "veth-b")] {
            Self::ip(&["-n", ns, "link", "set", dev, "up"])?;
            Self::ip(&["-n", ns, "link", "set", "lo", "up"])?;
        }
        Ok(n)
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        for n in &self.names {
            let _ = Self::ip(&["netns", "del", n]);
        }
    }
}

#[test]
fn a_flight_across_two_network_namespaces_over_a_veth_pair() {
    let _g = serial();
    let tag = format!("{:x}", runtime::realtime::now_ns() & 0xffffff);
    let ns = match Netns::create(&tag) {
        Ok(ns) => ns,
        Err(why) => {
            println!(
                "SKIPPED a_flight_across_two_network_namespaces_over_a_veth_pair: cannot create namespaces ({why})"
            );
            return;
        }
    };
    let (inst, out) = (instance("znetns"), scratch("znetns"));
    let exe = env!("CARGO_BIN_EXE_quadstep-under-test");
    let role = |netns: &str, role: &str, flag: &str, ep: &str| {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", netns, exe, role, "--instance", &inst, "--out"]).arg(&out).args(gentle());
        c.args(["--transport", "zenoh", flag, ep, "--set", "lockstep.pace=free", "--set", "sim.duration=2.0"]);
        Reap(Some(c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()))
    };
    // The plant listens on its namespace's address only; the controller reaches it across the veth.
    let mut plant = role(&ns.names[0], "plant", "--listen", "tcp/10.77.0.1:7447");
    let mut ctrl = role(&ns.names[1], "ctrl", "--connect", "tcp/10.77.0.1:7447");
    let p = wait_with_watchdog(plant.take(), LIMIT);
    let c = wait_with_watchdog(ctrl.take(), LIMIT);
    assert!(p.status.success(), "plant: {}", String::from_utf8_lossy(&p.stderr));
    assert!(c.status.success(), "controller: {}", String::from_utf8_lossy(&c.stderr));
    let r = json(&out.join("plant.json"));
    assert_eq!(r["ending"], "completed", "{r}");
    assert_eq!(r["on_time"], 2001, "{r}");
    let opts = FlyOptions {
        pace: Some(common::config::Pace::Free),
        duration: Some(2.0),
        controller: Some(ControllerKind::Aibc),
        ..Default::default()
    };
    let one = in_process_csv(&opts, ControllerKind::Aibc);
    let two = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    assert!(two == one, "the flight across namespaces differs from the in-process one");
    drop(ns);
}

#[test]
fn bad_transport_flags_name_the_flag_and_the_allowed_values() {
    for (args, says) in [
        (&["fly", "--transport", "tcp"][..], ["--transport", "allowed are iceoryx2"]),
        (&["plant", "--instance", "x", "--transport", "dds"][..], ["--transport", "allowed are iceoryx2"]),
        (
            &["ctrl", "--instance", "x", "--transport", "zenoh", "--connect", "udp/1.2.3.4:7447"][..],
            ["--connect", "tcp only"],
        ),
        (&["plant", "--instance", "x", "--transport", "zenoh", "--listen", "nonsense"][..], ["--listen", "nonsense"]),
        (&["plant", "--instance", "x", "--listen", "tcp/127.0.0.1:7447"][..], ["--listen needs --transport zenoh", ""]),
        (&["ctrl", "--instance", "x", "--scout"][..], ["--scout needs --transport zenoh", ""]),
    ] {
        let mut c = quadstep!();
        c.args(args);
        let o = run(c, LIMIT);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(runtime::outcome::EXIT_CONFIG as i32), "{args:?}: {e}");
        assert!(says.iter().all(|s| e.contains(s)), "{args:?}: {e}");
    }
}

/// A Python with Zenoh's own package (`eclipse-zenoh`): `QUADSTEP_PYTHON` when it has it. With
/// `QUADSTEP_PYTHON` set (as CI sets it) a missing package fails the test rather than skipping it.
fn zenoh_python() -> Option<std::ffi::OsString> {
    let py = std::env::var_os("QUADSTEP_PYTHON").filter(|p| !p.is_empty());
    let Some(py) = py else {
        eprintln!("skipped: QUADSTEP_PYTHON not set (a venv with eclipse-zenoh; .ci/run makes one)");
        return None;
    };
    let ok = Command::new(&py).args(["-c", "import zenoh"]).output().is_ok_and(|o| o.status.success());
    assert!(ok, "QUADSTEP_PYTHON has no `zenoh` package: pip install eclipse-zenoh (as .ci/run does)");
    Some(py)
}

/// `python tests/<name> args…`, piped, killed if the test ends first.
fn python_script(py: &std::ffi::OsStr, name: &str, args: &[&str]) -> Reap {
    let mut c = Command::new(py);
    c.arg(Path::new(env!("CARGO_MANIFEST_DIR")).join(name)).args(args);
    Reap(Some(c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()))
}

/// A controller written from PROTOCOL.md §11 alone with Zenoh's own Python API
/// (`tests/zenoh_pd.py`, by someone who read no source) flies the plant over Zenoh, every tick
/// answered, and passes `quadstep conform --transport zenoh`.
#[test]
fn a_zenoh_controller_written_from_the_spec_flies_and_passes_conform() {
    let Some(py) = zenoh_python() else { return };
    let _g = serial();
    let (inst, out) = (instance("z-py"), scratch("z-py"));
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let free = ["--set", "lockstep.pace=free", "--set", "sim.duration=2"];
    let mut plant = spawn_role("plant", &inst, &out, &zenoh_flags(&ep, "--listen"), &free);
    let mut k = python_script(&py, "zenoh_pd.py", &["--instance", &inst, "--connect", &ep]);
    let ko = wait_with_watchdog(k.take(), LIMIT);
    let po = wait_with_watchdog(plant.take(), LIMIT);
    let (ke, pe) = (String::from_utf8_lossy(&ko.stderr), String::from_utf8_lossy(&po.stderr));
    assert_eq!(ko.status.code(), Some(0), "python: {ke}\nplant: {pe}");
    assert_eq!(po.status.code(), Some(0), "plant: {pe}\npython: {ke}");
    let r = json(&out.join("plant.json"));
    assert_eq!((r["ticks"].as_u64(), r["on_time"].as_u64()), (Some(2001), Some(2001)), "{r}");
    for kind in ["non_finite", "out_of_range", "future_tick", "wrong_version", "before_sample"] {
        assert_eq!(r["rejected"][kind], 0, "rejected.{kind}: {r}");
    }
    assert!(r["metrics"]["rmse_z"].as_f64().unwrap() < 0.1, "{r}");

    let inst = instance("z-py-conform");
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let mut q = quadstep!();
    q.args(["conform", "--instance", &inst, "--ticks", "1001", "--transport", "zenoh", "--listen", &ep]);
    let mut q = Reap(Some(q.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()));
    let mut k = python_script(&py, "zenoh_pd.py", &["--instance", &inst, "--connect", &ep]);
    let qo = wait_with_watchdog(q.take(), LIMIT);
    let ko = wait_with_watchdog(k.take(), LIMIT);
    let so = String::from_utf8_lossy(&qo.stdout);
    assert_eq!(
        qo.status.code(),
        Some(0),
        "{so}\n{}\npython: {}",
        String::from_utf8_lossy(&qo.stderr),
        String::from_utf8_lossy(&ko.stderr)
    );
    assert!(so.contains("all rules pass"), "{so}");
    assert!(so.contains("quer(ies) of quadstep/"), "R2 judged from the vehicle queries: {so}");
}

/// The handshake over Zenoh (PROTOCOL.md §11 step 4): the plant publishes sample 0 only after the
/// controller's Hello publication, which comes after its command publisher; a controller that
/// declares its publisher 1 s late (`tests/zenoh_late_ports.py`) sees no sample before it, at
/// real-time pace.
#[test]
fn over_zenoh_the_plant_publishes_no_sample_before_the_controllers_hello() {
    let Some(py) = zenoh_python() else { return };
    let _g = serial();
    let (inst, out) = (instance("z-late"), scratch("z-late"));
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let mut plant = spawn_role("plant", &inst, &out, &zenoh_flags(&ep, "--listen"), &["--set", "sim.duration=0.5"]);
    let mut k = python_script(&py, "zenoh_late_ports.py", &[&inst, &ep]);
    let ko = wait_with_watchdog(k.take(), LIMIT);
    let said = String::from_utf8_lossy(&ko.stdout);
    let count = |what: &str| -> u64 {
        let l = said.lines().find(|l| l.contains(what)).unwrap_or_else(|| panic!("no `{what}` in {said}"));
        l.split_whitespace().last().unwrap().parse().unwrap()
    };
    assert_eq!(count("samples before publisher"), 0, "{said}");
    assert_eq!(count("samples before hello put"), 0, "{said}");
    assert!(count("samples after hello put") > 0, "{said}");
    let mut p = plant.take();
    signal(&p, libc::SIGTERM);
    let _ = p.wait();
}
