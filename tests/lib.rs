//! Shared helpers of the process tests: a watchdog around every child, unique
//! instances, serialisation of the tests that spawn processes.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};

use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// The `quadstep` front door built for the tests (each test file passes
/// `env!("CARGO_BIN_EXE_quadstep-under-test")`, which Cargo sets only there).
#[macro_export]
macro_rules! quadstep {
    () => {
        std::process::Command::new(env!("CARGO_BIN_EXE_quadstep-under-test"))
    };
}

static SERIAL: Mutex<()> = Mutex::new(());

/// Serialises the process tests of one test binary (they compete for the two cores).
pub fn serial() -> MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// A unique iceoryx2 instance for one test.
pub fn instance(test: &str) -> String {
    format!("t-{test}-{}-{:x}", std::process::id(), common::rt::now_ns() & 0xffffff)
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

/// Waits for a child under a watchdog; kills it (and fails) when the time is up.
pub fn wait_with_watchdog(mut child: Child, limit: Duration) -> Output {
    let start = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(_)) => return child.wait_with_output().unwrap(),
            Ok(None) if start.elapsed() > limit => {
                let _ = child.kill();
                let out = child.wait_with_output().unwrap();
                panic!(
                    "watchdog: child killed after {limit:?}\nstdout: {}\nstderr: {}",
                    String::from_utf8_lossy(&out.stdout),
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(10)),
            Err(e) => panic!("waiting for child: {e}"),
        }
    }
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
