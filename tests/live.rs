//! The live view with a viewer that is not quadstep's code: `foxglove_client.py` (Python,
//! `websockets`, written from the Foxglove WebSocket protocol) connects during a flight, sees the
//! channels advertised, subscribes to the truth and the transforms and receives them; a viewer
//! that connects and stalls changes nothing in the flight (free pace: the same trace bit for bit,
//! the same accounting, and the loop's allocations are still only iceoryx2's loans).
//!
//! The Python comes from `QUADSTEP_PYTHON` (CI's `.ci/run` creates a venv and sets it), else
//! `target/ci-venv/bin/python`; without either the tests say why and pass without running (with
//! `QUADSTEP_PYTHON` set, an unusable one fails them). Every child runs under a watchdog and is
//! killed with its own children when a test fails; the tests wait for events (the listening
//! line, an advertisement, a message received, the client's "stalled"), never for a time.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use integration::{children_of, gentle, instance, json, quadstep, scratch, serial, wait_with_watchdog};

const LIMIT: Duration = Duration::from_secs(180);

/// The Python with `websockets`, or why there is none.
fn python() -> Result<PathBuf, String> {
    let (path, required) = match std::env::var_os("QUADSTEP_PYTHON") {
        Some(p) => (PathBuf::from(p), true),
        None => (Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/ci-venv/bin/python"), false),
    };
    let ok = Command::new(&path)
        .args(["-c", "import websockets"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    match (ok, required) {
        (true, _) => Ok(path),
        (false, true) => panic!("QUADSTEP_PYTHON={} has no `websockets` (pip install websockets)", path.display()),
        (false, false) => Err(format!(
            "no Python with `websockets` at {} and QUADSTEP_PYTHON unset (.ci/run creates it)",
            path.display()
        )),
    }
}

fn client_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("foxglove_client.py")
}

/// A child killed (with its own children) when the test ends before it was waited for.
struct Guard(Option<Child>);

impl Guard {
    fn take(&mut self) -> Child {
        self.0.take().expect("child already taken")
    }

    fn pid(&self) -> u32 {
        self.0.as_ref().map_or(0, |c| c.id())
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            for pid in children_of(c.id()) {
                // SAFETY: signalling a child of a process this test started.
                unsafe { libc::kill(pid as libc::pid_t, libc::SIGKILL) };
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Forwards a child's lines to a channel from a thread of their own.
fn lines(r: impl std::io::Read + Send + 'static) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(r).lines().map_while(Result::ok) {
            if tx.send(l).is_err() {
                break;
            }
        }
    });
    rx
}

/// Waits for the first line that `pick` accepts; panics with what came when the child ends or
/// the time is up.
fn wait_line<T>(rx: &mpsc::Receiver<String>, what: &str, mut pick: impl FnMut(&str) -> Option<T>) -> T {
    let start = Instant::now();
    let mut seen = Vec::new();
    loop {
        let left =
            LIMIT.checked_sub(start.elapsed()).unwrap_or_else(|| panic!("{what}: not within {LIMIT:?}: {seen:#?}"));
        match rx.recv_timeout(left) {
            Ok(l) => {
                if let Some(v) = pick(&l) {
                    return v;
                }
                seen.push(l);
            }
            Err(_) => panic!("{what}: not seen: {seen:#?}"),
        }
    }
}

/// The `ws://` URL a process's "live view on …" line names.
fn live_url(l: &str) -> Option<String> {
    let i = l.find("live view on ws://")?;
    Some(l[i + "live view on ".len()..].split_whitespace().next()?.to_string())
}

/// One event line of the client, parsed, when it is `event`.
fn event(l: &str, event: &str) -> Option<serde_json::Value> {
    let v: serde_json::Value = serde_json::from_str(l).ok()?;
    (v["event"] == event).then_some(v)
}

/// The topics and schemas every sink declares: (topic, message encoding, schema name, schema encoding).
const TOPICS: [(&str, &str, &str, &str); 8] = [
    ("/truth", "json", "quadstep.Truth", "jsonschema"),
    ("/reference", "json", "quadstep.Reference", "jsonschema"),
    ("/command/applied", "json", "quadstep.AppliedCommand", "jsonschema"),
    ("/latency", "json", "quadstep.Latency", "jsonschema"),
    ("/tf", "protobuf", "foxglove.FrameTransforms", "protobuf"),
    ("/scene", "protobuf", "foxglove.SceneUpdate", "protobuf"),
    ("/log", "protobuf", "foxglove.Log", "protobuf"),
    ("/events", "protobuf", "foxglove.Event", "protobuf"),
];

/// `quadstep fly --live` at real-time pace with `extra`, long enough never to end by itself before
/// the client is done (the test interrupts it): the launcher, its live view's URL, its run folder,
/// and its stderr's lines, to be kept while it runs (a closed pipe would end it with EPIPE).
fn live_flight(test: &str, extra: &[&str]) -> (Guard, String, PathBuf, mpsc::Receiver<String>) {
    let (inst, out) = (instance(test), scratch(test));
    let mut c = quadstep!();
    c.args(["fly", "--quiet", "--live", "127.0.0.1:0", "--pace", "realtime", "--duration", "120", "--instance", &inst])
        .args(extra)
        .arg("--out")
        .arg(&out)
        .args(gentle())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let mut fly = Guard(Some(c.spawn().unwrap()));
    let stderr = lines(fly.0.as_mut().unwrap().stderr.take().unwrap());
    let url = wait_line(&stderr, "the launcher's live view", live_url);
    (fly, url, out, stderr)
}

/// The client subscribed to `/truth` and `/tf` until `count` of each came: what it said. On a
/// failure, what the launcher wrote on stderr by then (`launcher`) is told too.
fn watch(py: &Path, url: &str, count: u32, launcher: &mpsc::Receiver<String>) -> String {
    let mut client = Command::new(py);
    client.arg(client_script()).args(["--url", url, "--subscribe", "/truth,/tf", "--count", &count.to_string()]);
    let o = integration::run(client, LIMIT);
    let said = String::from_utf8_lossy(&o.stdout).to_string();
    if !o.status.success() {
        let told: Vec<String> = launcher.try_iter().collect();
        panic!("client: {said}\n{}\nthe launcher's stderr:\n{}", String::from_utf8_lossy(&o.stderr), told.join("\n"));
    }
    said
}

#[test]
fn a_foxglove_client_sees_the_channels_and_receives_the_truth_and_the_transforms_during_a_flight() {
    let py = match python() {
        Ok(p) => p,
        Err(why) => return eprintln!("skipped: {why}"),
    };
    let _g = serial();
    let (mut fly, url, out, stderr) = live_flight("live-fly", &[]);
    let said = watch(&py, &url, 25, &stderr);
    let connected = said.lines().find_map(|l| event(l, "connected")).expect(&said);
    assert_eq!(connected["subprotocol"], "foxglove.sdk.v1");
    let adv = said.lines().find_map(|l| event(l, "advertised")).expect(&said);
    let channels = adv["channels"].as_array().unwrap();
    for (topic, enc, schema, schema_enc) in TOPICS {
        let c =
            channels.iter().find(|c| c["topic"] == topic).unwrap_or_else(|| panic!("{topic} not advertised: {adv}"));
        assert_eq!((c["encoding"].as_str(), c["schemaName"].as_str()), (Some(enc), Some(schema)), "{c}");
        assert!(c["schemaEncoding"].is_null() || c["schemaEncoding"] == schema_enc, "{c}");
    }
    let done = said.lines().find_map(|l| event(l, "done")).expect(&said);
    assert!(done["received"]["/truth"].as_u64().unwrap() >= 25, "{done}");
    assert!(done["received"]["/tf"].as_u64().unwrap() >= 25, "{done}");
    assert_eq!(done["truth"]["increasing"], true, "{done}");
    assert_eq!(done["tf_frames"], serde_json::json!(["body", "rotor1", "rotor2", "world"]), "{done}");

    // A viewer that offers only the specification's subprotocol name, as Lichtblick does, gets it
    // back and the same data (the front renames it for the SDK, `live::server::compat`).
    let mut client = Command::new(&py);
    client.arg(client_script()).args(["--url", &url, "--subscribe", "/truth", "--count", "10"]);
    client.args(["--subprotocols", "foxglove.websocket.v1"]);
    let o = integration::run(client, LIMIT);
    let said = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "spec-named client: {said}\n{}", String::from_utf8_lossy(&o.stderr));
    let connected = said.lines().find_map(|l| event(l, "connected")).expect(&said);
    assert_eq!(connected["subprotocol"], "foxglove.websocket.v1");
    let done = said.lines().find_map(|l| event(l, "done")).expect(&said);
    assert!(done["received"]["/truth"].as_u64().unwrap() >= 10, "{done}");

    // Interrupted: both stop cleanly, every tick is accounted for.
    // SAFETY: signalling the launcher this test started.
    unsafe { libc::kill(fly.pid() as libc::pid_t, libc::SIGINT) };
    let o = wait_with_watchdog(fly.take(), LIMIT);
    assert_eq!(o.status.code(), Some(5), "{}", String::from_utf8_lossy(&o.stdout));
    let r = json(&out.join("report.json"));
    let ticks = r["ticks"].as_u64().unwrap();
    assert!(ticks > 0);
    assert_eq!(r["on_time"].as_u64().unwrap() + r["deadline_misses"].as_u64().unwrap(), ticks);

    // The recording declares the very same topics and schemas as the live view.
    let bytes = std::fs::read(out.join("trace.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("an MCAP summary");
    for (topic, enc, schema, schema_enc) in TOPICS {
        let c =
            summary.channels.values().find(|c| c.topic == topic).unwrap_or_else(|| panic!("{topic} not in trace.mcap"));
        let s = c.schema.as_ref().unwrap();
        assert_eq!((c.message_encoding.as_str(), s.name.as_str(), s.encoding.as_str()), (enc, schema, schema_enc));
    }
}

/// Plant and controller by hand at free pace (deterministic), the plant with or without the live
/// view and a stalled viewer; returns the run folder once both ended.
fn free_flight(test: &str, viewer: Option<&Path>) -> PathBuf {
    let (inst, out) = (instance(test), scratch(test));
    // 30 001 ticks (a second or so at free pace, longer on a loaded machine: the stalled
    // viewer is sent 1000 messages a second per topic); the records, and so the trace, cover the
    // first 20 000.
    let flight = ["lockstep.pace=free", "sim.duration=30", "lockstep.record_ticks=20000"];
    let sets: Vec<String> = flight.iter().flat_map(|s| ["--set".to_string(), s.to_string()]).collect();
    let spawn = |role: &str, extra: &[&str]| {
        let mut c = quadstep!();
        c.args([role, "--instance", &inst, "--out"])
            .arg(&out)
            .args(gentle())
            .args(&sets)
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        Guard(Some(c.spawn().unwrap()))
    };
    let mut stalled = None;
    let mut plant = match viewer {
        None => spawn("plant", &[]),
        Some(py) => {
            let mut plant = spawn("plant", &["--live", "127.0.0.1:0", "--live-rate", "1000"]);
            let stderr = lines(plant.0.as_mut().unwrap().stderr.take().unwrap());
            let url = wait_line(&stderr, "the plant's live view", live_url);
            let mut c = Command::new(py);
            c.arg(client_script()).args(["--url", &url, "--stall"]);
            let mut v =
                Guard(Some(c.stdin(Stdio::piped()).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()));
            let said = lines(v.0.as_mut().unwrap().stdout.take().unwrap());
            wait_line(&said, "the viewer subscribed and stalled", |l| event(l, "stalled"));
            stalled = Some(v);
            plant
        }
    };
    // The controller starts only now: the whole flight runs with the viewer stalled.
    let ctrl = spawn("ctrl", &[]);
    let p = wait_with_watchdog(plant.take(), LIMIT);
    let mut ctrl = ctrl;
    let c = wait_with_watchdog(ctrl.take(), LIMIT);
    assert!(p.status.success(), "plant: {}", String::from_utf8_lossy(&p.stderr));
    assert!(c.status.success(), "ctrl: {}", String::from_utf8_lossy(&c.stderr));
    // The viewer never read again; it ends with the test (its guard kills it).
    drop(stalled);
    out
}

#[test]
fn a_viewer_that_connects_and_stalls_changes_nothing_in_the_flight() {
    let py = match python() {
        Ok(p) => p,
        Err(why) => return eprintln!("skipped: {why}"),
    };
    let _g = serial();
    let without = free_flight("live-none", None);
    let with = free_flight("live-stalled", Some(&py));
    let (a, b) = (json(&without.join("plant.json")), json(&with.join("plant.json")));
    for k in ["ticks", "on_time", "deadline_misses", "stale_commands", "skipped_ticks", "rejected", "ending"] {
        assert_eq!(a[k], b[k], "{k}: {} without a viewer, {} with a stalled one", a[k], b[k]);
    }
    let ticks = a["ticks"].as_u64().unwrap();
    assert_eq!(ticks, 30_001);
    assert_eq!(a["on_time"].as_u64().unwrap() + a["deadline_misses"].as_u64().unwrap(), ticks);
    // The loop allocates only iceoryx2's loans, with the live thread in the same process too.
    for (name, r) in [("without", &a), ("with", &b)] {
        let (allocs, loans) = (r["allocations_in_loop"].as_u64().unwrap(), r["loans_in_loop"].as_u64().unwrap());
        assert!(loans > 20_000, "{name}: {loans}");
        assert_eq!(allocs, loans, "{name} the live view: {allocs} allocations for {loans} loans");
    }
    let (ta, tb) = (std::fs::read(without.join("trace.csv")).unwrap(), std::fs::read(with.join("trace.csv")).unwrap());
    assert!(ta.len() > 100_000);
    assert!(ta == tb, "the trace changed with a stalled viewer");
}

/// The quad's live view (`fly --vehicle quad --live`): a Foxglove client written against the
/// protocol sees the quad's own schemas, its truth and its five frames (world → body → rotor1…4);
/// the flight's `trace.mcap` declares the same and its `/truth` carries the quad's pose.
#[test]
fn a_foxglove_client_sees_the_quad_its_four_rotors_and_the_recording_says_the_same() {
    let py = match python() {
        Ok(p) => p,
        Err(why) => return eprintln!("skipped: {why}"),
    };
    let _g = serial();
    let (mut fly, url, out, stderr) = live_flight("live-quad", &["--vehicle", "quad"]);
    let said = watch(&py, &url, 25, &stderr);
    let quad_schemas = [
        ("/truth", "quadstep.QuadTruth"),
        ("/reference", "quadstep.QuadReference"),
        ("/command/applied", "quadstep.QuadAppliedCommand"),
        ("/tf", "foxglove.FrameTransforms"),
        ("/scene", "foxglove.SceneUpdate"),
    ];
    let adv = said.lines().find_map(|l| event(l, "advertised")).expect(&said);
    let channels = adv["channels"].as_array().unwrap();
    for (topic, schema) in quad_schemas {
        let c = channels.iter().find(|c| c["topic"] == topic).unwrap_or_else(|| panic!("{topic}: {adv}"));
        assert_eq!(c["schemaName"].as_str(), Some(schema), "{c}");
    }
    let done = said.lines().find_map(|l| event(l, "done")).expect(&said);
    assert!(done["received"]["/truth"].as_u64().unwrap() >= 25, "{done}");
    assert_eq!(done["truth"]["increasing"], true, "{done}");
    let frames = serde_json::json!(["body", "rotor1", "rotor2", "rotor3", "rotor4", "world"]);
    assert_eq!(done["tf_frames"], frames, "{done}");

    // SAFETY: signalling the launcher this test started.
    unsafe { libc::kill(fly.pid() as libc::pid_t, libc::SIGINT) };
    let o = wait_with_watchdog(fly.take(), LIMIT);
    assert_eq!(o.status.code(), Some(5), "{}", String::from_utf8_lossy(&o.stdout));
    let bytes = std::fs::read(out.join("trace.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("an MCAP summary");
    for (topic, schema) in quad_schemas.into_iter().chain([("/sample", "quadstep.QuadSample")]) {
        let c = summary.channels.values().find(|c| c.topic == topic).unwrap_or_else(|| panic!("{topic}"));
        assert_eq!(c.schema.as_ref().unwrap().name, schema);
    }
    // The recorded /truth is the plant's truth: its first message is tick 0 on the helix's start,
    // level (the quad starts on its trajectory at hover).
    let first =
        mcap::MessageStream::new(&bytes).unwrap().map(Result::unwrap).find(|m| m.channel.topic == "/truth").unwrap();
    let v: serde_json::Value = serde_json::from_slice(&first.data).unwrap();
    assert_eq!((v["tick"].as_u64(), v["qw"].as_f64(), v["omega4"].is_number()), (Some(0), Some(1.0), true), "{v}");
    let cfg = common::Config::load(Some(&out.join("config.toml")), &[]).unwrap();
    let start = cfg.quad_trajectory.trajectory().at(0.0);
    assert_eq!([v["x"].as_f64(), v["y"].as_f64(), v["z"].as_f64()], start.p.map(|a| Some(a.p)), "{v}");
}

/// The live view with Betaflight flying (`fly --vehicle quad --controller betaflight --live`): it
/// is the plant's, whoever flies, so a Foxglove client sees the quad's truth advancing while the
/// firmware flies it; interrupted, the flight's files are written, `report.json` names
/// `betaflight` and the recording holds the quad's truth.
#[test]
fn a_foxglove_client_sees_the_quad_that_betaflight_flies() {
    let py = match python() {
        Ok(p) => p,
        Err(why) => return eprintln!("skipped: {why}"),
    };
    let _g = serial();
    let sitl = integration::fc::sitl_binary();
    let args = ["--vehicle", "quad", "--controller", "betaflight", "--sitl", sitl.to_str().unwrap()];
    let (mut fly, url, out, stderr) = live_flight("live-betaflight", &args);
    let said = watch(&py, &url, 25, &stderr);
    let adv = said.lines().find_map(|l| event(l, "advertised")).expect(&said);
    let truth = adv["channels"].as_array().unwrap().iter().find(|c| c["topic"] == "/truth").expect(&said);
    assert_eq!(truth["schemaName"].as_str(), Some("quadstep.QuadTruth"), "{truth}");
    let done = said.lines().find_map(|l| event(l, "done")).expect(&said);
    assert!(done["received"]["/truth"].as_u64().unwrap() >= 25, "{done}");
    assert_eq!(done["truth"]["increasing"], true, "{done}");

    // SAFETY: signalling the launcher this test started.
    unsafe { libc::kill(fly.pid() as libc::pid_t, libc::SIGINT) };
    let o = wait_with_watchdog(fly.take(), LIMIT);
    assert_eq!(o.status.code(), Some(5), "{}", String::from_utf8_lossy(&o.stdout));
    assert_eq!(json(&out.join("report.json"))["controller"], "betaflight");
    assert!(out.join("betaflight.json").is_file(), "the adapter's account, written after the interrupt");
    let bytes = std::fs::read(out.join("trace.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("an MCAP summary");
    let c = summary.channels.values().find(|c| c.topic == "/truth").expect("/truth recorded");
    assert_eq!(c.schema.as_ref().unwrap().name, "quadstep.QuadTruth");
}
