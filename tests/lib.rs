//! Shared helpers of the process tests: a watchdog around every child, unique
//! instances, serialisation of the tests that spawn processes.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

use std::time::{Duration, Instant};

pub mod fc;

/// The `quadstep` front door built for the tests (each test file passes
/// `env!("CARGO_BIN_EXE_quadstep-under-test")`, which Cargo sets only there).
#[macro_export]
macro_rules! quadstep {
    () => {
        std::process::Command::new(env!("CARGO_BIN_EXE_quadstep-under-test"))
    };
}

/// Held while a test that spawns processes (or is CPU-heavy) runs; released on drop.
pub struct SerialGuard {
    _file: std::fs::File,
}

/// Serialises the process and CPU-heavy tests across every test binary and runner on this host
/// (an exclusive `flock` on one file in the temp dir: threads of one binary, binaries run side by
/// side, and nextest's one-process-per-test all take the same lock).
pub fn serial() -> SerialGuard {
    let path = std::env::temp_dir().join("quadstep-tests.lock");
    SerialGuard { _file: flock_exclusive(&path, None) }
}

/// An exclusive `flock` on `path` (created if missing), held while the file lives; waits for it
/// for ever, or panics after `limit`.
pub fn flock_exclusive(path: &Path, limit: Option<Duration>) -> std::fs::File {
    use std::os::fd::AsRawFd;
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .read(true)
        .write(true)
        .open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let start = Instant::now();
    loop {
        let how = if limit.is_some() { libc::LOCK_EX | libc::LOCK_NB } else { libc::LOCK_EX };
        // SAFETY: flock on a descriptor we own.
        if unsafe { libc::flock(file.as_raw_fd(), how) } == 0 {
            return file;
        }
        let e = std::io::Error::last_os_error();
        let busy = e.kind() == std::io::ErrorKind::WouldBlock || e.kind() == std::io::ErrorKind::Interrupted;
        assert!(busy, "flock {}: {e}", path.display());
        if let Some(limit) = limit {
            assert!(start.elapsed() < limit, "{} has been held by another for {limit:?}", path.display());
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

/// A subscriber to an instance's truth stream, opened *before* the clock master starts so that
/// its connection is set up before the loop (a subscriber that joins mid-run makes iceoryx2 set
/// up a connection, with allocations, inside the plant's tick). The synchronisation point of the
/// process tests: wait for a tick seen, never for a time.
pub struct TruthWatch {
    instance: String,
    monitor: transports::iox::TruthMonitor,
}

impl TruthWatch {
    /// Subscribes to `quadstep/<instance>/truth` (creating the service if no one has yet).
    pub fn open(instance: &str) -> Self {
        let monitor = transports::iox::TruthMonitor::open(instance)
            .unwrap_or_else(|e| panic!("truth monitor on {instance}: {e}"));
        Self { instance: instance.to_string(), monitor }
    }

    /// Waits until the newest truth message satisfies `pred`; panics after `limit`.
    pub fn until(
        &mut self,
        limit: Duration,
        what: &str,
        mut pred: impl FnMut(&common::wire::Truth) -> bool,
    ) -> common::wire::Truth {
        let start = Instant::now();
        loop {
            if let Some(t) = self.monitor.latest() {
                if pred(&t) {
                    return t;
                }
            }
            assert!(start.elapsed() < limit, "{what}: not seen on {}'s truth stream within {limit:?}", self.instance);
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Waits until tick `tick` (or a later one) has been seen; panics after `limit`.
    pub fn tick(&mut self, tick: u64, limit: Duration) -> common::wire::Truth {
        self.until(limit, &format!("tick {tick}"), |t| t.header.tick >= tick)
    }
}

/// Waits until the truth stream of `instance` shows tick `tick` (or later), i.e. the clock master
/// has run that far; panics after `limit`. Joins mid-run: prefer [`TruthWatch`] opened before the
/// processes start where the test counts allocations.
pub fn wait_for_tick(instance: &str, tick: u64, limit: Duration) -> common::wire::Truth {
    let start = Instant::now();
    let mut m =
        transports::iox::TruthMonitor::open(instance).unwrap_or_else(|e| panic!("truth monitor on {instance}: {e}"));
    loop {
        if let Some(t) = m.latest() {
            if t.header.tick >= tick {
                return t;
            }
        }
        assert!(start.elapsed() < limit, "tick {tick} not seen on {instance}'s truth stream within {limit:?}");
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Waits until the `role` process on `instance` has greeted (it is up and holds its role).
pub fn wait_for_greeting(instance: &str, role: runtime::link::Role, limit: Duration) -> common::wire::Hello {
    transports::iox::wait_for_greeting(instance, role, limit)
        .unwrap_or_else(|e| panic!("no greeting of the {} on {instance}: {e}", role.name()))
}

/// Waits until the truth stream of `instance` satisfies `pred` on its newest message; panics after `limit`.
pub fn wait_for_truth(
    instance: &str,
    limit: Duration,
    what: &str,
    mut pred: impl FnMut(&common::wire::Truth) -> bool,
) -> common::wire::Truth {
    let start = Instant::now();
    let mut m =
        transports::iox::TruthMonitor::open(instance).unwrap_or_else(|e| panic!("truth monitor on {instance}: {e}"));
    loop {
        if let Some(t) = m.latest() {
            if pred(&t) {
                return t;
            }
        }
        assert!(start.elapsed() < limit, "{what}: not seen on {instance}'s truth stream within {limit:?}");
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// A unique iceoryx2 instance for one test.
pub fn instance(test: &str) -> String {
    format!("t-{test}-{}-{:x}", std::process::id(), runtime::realtime::now_ns() & 0xffffff)
}

/// A fresh scratch folder.
pub fn scratch(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("quadstep-{}", instance(test)));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Overrides that keep a test friendly to other tests: no pinning, no SCHED_FIFO, no mlockall.
pub fn gentle() -> Vec<String> {
    ["realtime.pin=false", "realtime.sched_fifo=false", "realtime.mlockall=false"]
        .iter()
        .flat_map(|s| ["--set".to_string(), s.to_string()])
        .collect()
}

/// Waits for a child under a watchdog; kills it (and fails) when the time is up. Its piped
/// stdout and stderr are read while it runs: a child that writes more than a pipe holds (64 KiB)
/// would otherwise block on the write and never exit.
pub fn wait_with_watchdog(mut child: Child, limit: Duration) -> Output {
    fn drain<R: std::io::Read + Send + 'static>(pipe: Option<R>) -> std::sync::mpsc::Receiver<Vec<u8>> {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            if let Some(mut p) = pipe {
                let _ = p.read_to_end(&mut buf);
            }
            let _ = tx.send(buf);
        });
        rx
    }
    let (stdout, stderr) = (drain(child.stdout.take()), drain(child.stderr.take()));
    let start = Instant::now();
    // The child's exit is the event: its pidfd turns readable (a kernel without pidfd_open, before
    // 5.3, is looked at every 10 ms instead).
    // SAFETY: pidfd_open of our own child's pid; the descriptor is closed below.
    let pidfd = unsafe { libc::syscall(libc::SYS_pidfd_open, child.id() as libc::pid_t, 0) } as libc::c_int;
    let (status, killed) = loop {
        match child.try_wait() {
            Ok(Some(status)) => break (status, false),
            Ok(None) if start.elapsed() > limit => {
                let _ = child.kill();
                break (child.wait().unwrap(), true);
            }
            Ok(None) if pidfd >= 0 => {
                let left = limit.saturating_sub(start.elapsed()).as_millis().clamp(1, i32::MAX as u128) as i32;
                let mut p = libc::pollfd { fd: pidfd, events: libc::POLLIN, revents: 0 };
                // SAFETY: one valid pollfd; an interrupted poll is looked at again.
                unsafe { libc::poll(&mut p, 1, left) };
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(10)),
            Err(e) => panic!("waiting for child: {e}"),
        }
    };
    if pidfd >= 0 {
        // SAFETY: our own descriptor, closed once.
        unsafe { libc::close(pidfd) };
    }
    // A killed child's own children may hold its pipes open: what they wrote within 5 s, then.
    let take = |rx: std::sync::mpsc::Receiver<Vec<u8>>| match killed {
        true => rx.recv_timeout(Duration::from_secs(5)).unwrap_or_default(),
        false => rx.recv().unwrap_or_default(),
    };
    let out = Output { status, stdout: take(stdout), stderr: take(stderr) };
    if killed {
        panic!(
            "watchdog: child killed after {limit:?}\nstdout: {}\nstderr: {}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    out
}

/// Runs a command with captured output under a watchdog.
pub fn run(mut cmd: Command, limit: Duration) -> Output {
    let child = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    wait_with_watchdog(child, limit)
}

/// Reads a JSON file.
pub fn json(path: &Path) -> serde_json::Value {
    let t = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&t).unwrap()
}

/// Asserts that one side's loop (a plant.json, ctrl.json or a report's `plant`/`ctrl`) took no
/// page fault after its first 100 ticks: everything the tick touches was resident before it. With
/// or without mlockall: without it (the tests' `gentle` set-up) a fault is still a first touch,
/// since nothing presses this machine's memory enough for the kernel to take a page back.
pub fn assert_no_page_faults(side: &serde_json::Value, what: &str) {
    let faults = side["page_faults_in_loop"].as_u64().unwrap_or_else(|| panic!("{what}: no page_faults_in_loop"));
    assert_eq!(faults, 0, "{what}: the tick loop page-faulted {faults} times");
}

/// Pids whose parent is `parent` (from /proc/<pid>/stat: the ppid follows the `)` of the name).
pub fn children_of(parent: u32) -> Vec<u32> {
    let Ok(dir) = std::fs::read_dir("/proc") else { return Vec::new() };
    dir.filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
        .filter(|pid| {
            std::fs::read_to_string(format!("/proc/{pid}/stat"))
                .ok()
                .and_then(|s| s.rsplit_once(')')?.1.split_whitespace().nth(1)?.parse::<u32>().ok())
                == Some(parent)
        })
        .collect()
}

/// The trace.csv the in-process simulation of `opts` with `kind` writes.
pub fn in_process_csv(opts: &bench::launcher::FlyOptions, kind: common::config::ControllerKind) -> String {
    let cfg = bench::launcher::resolve_config(opts).unwrap();
    let f = bench::sim::fly(&cfg, kind, bench::sim::Keep::Trace).unwrap();
    let mut s = Vec::new();
    use std::io::Write;
    writeln!(s, "{}", common::metrics::TRACE_HEADER).unwrap();
    for r in &f.trace {
        r.write_csv(&mut s).unwrap();
    }
    String::from_utf8(s).unwrap()
}

/// Asserts that the two-process free-pace flight of `kind` in `out` (`ticks` ticks) wrote the
/// in-process simulation's trace bit for bit (`what` names the flight in a failure).
pub fn assert_trace_is_the_in_process_flight(out: &Path, kind: common::config::ControllerKind, ticks: u64, what: &str) {
    let two = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let opts = bench::launcher::FlyOptions {
        pace: Some(common::config::Pace::Free),
        ticks: Some(ticks),
        controller: Some(kind),
        ..Default::default()
    };
    let one = in_process_csv(&opts, kind);
    assert_eq!(two.lines().count() as u64, ticks + 1, "{what}");
    if two != one {
        let first = two.lines().zip(one.lines()).position(|(a, b)| a != b);
        panic!("{what}: traces differ first at line {first:?}");
    }
}

/// Asserts the plant's accounting of a 3 s real-time flight (3 001 ticks) in `out` whose
/// controller was killed and whose second controller took over.
pub fn assert_a_second_controller_took_over(out: &Path) {
    let r = json(&out.join("plant.json"));
    let n = |k: &str| r[k].as_u64().unwrap();
    assert_eq!(r["ending"], "completed");
    assert_eq!(n("ticks"), 3001);
    assert_eq!(n("on_time") + n("deadline_misses"), 3001, "every tick accounted for");
    assert!(n("failsafe_entries") >= 1 && n("failsafe_ticks") > 0, "{r}");
    assert!(n("failsafe_exits") >= 1, "the new controller took over: {r}");
    assert_eq!(n("controller_seen_dead"), 1, "the dead controller was noticed, once: {r}");
}
