//! Who can reach the loop. Every resource a live instance uses is this user's and owner-only
//! (the directories 0700, no segment others can open); and, when the test runs as root, a
//! throwaway unprivileged user can neither enter an instance (with quadstep, or with iceoryx2
//! itself and none of quadstep's checks) nor stop a new run by writing to any file quadstep's
//! iceoryx2 uses (what took every later run down before: 0xff into the world-writable
//! management segment).
//!
//! Flights run under a watchdog and are killed with their children when a test fails; the tests
//! synchronise on the truth stream, never on sleeps.

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use integration::{gentle, instance, json, quadstep, run, scratch, serial, wait_for_tick, wait_with_watchdog};
use transports::domain::{euid, Domain};

const LIMIT: Duration = Duration::from_secs(180);

/// A launcher killed (with its children) when the test ends before it was waited for.
struct Flight(Option<Child>);

impl Flight {
    /// `quadstep fly` at real-time pace for long enough to be looked at, on `inst`.
    fn start(inst: &str, out: &Path) -> Self {
        let mut c = quadstep!();
        c.args(["fly", "--pace", "realtime", "--duration", "60", "--instance", inst, "--quiet", "--out"])
            .arg(out)
            .args(gentle());
        Self(Some(c.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap()))
    }

    /// Stops it as Ctrl-C would and waits for its report.
    fn stop(mut self, out: &Path) -> serde_json::Value {
        let c = self.0.take().unwrap();
        // SAFETY: signalling our own child.
        unsafe { libc::kill(c.id() as libc::pid_t, libc::SIGTERM) };
        let o = wait_with_watchdog(c, LIMIT);
        assert_eq!(
            o.status.code(),
            Some(runtime::outcome::EXIT_SIGNAL as i32),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
        json(&out.join("report.json"))
    }
}

impl Drop for Flight {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let pid = c.id() as libc::pid_t;
            // SAFETY: our own child; SIGTERM makes it stop both of its children before it exits.
            unsafe { libc::kill(pid, libc::SIGTERM) };
            let _ = wait_with_watchdog_quiet(&mut c);
        }
    }
}

fn wait_with_watchdog_quiet(c: &mut Child) -> Option<std::process::ExitStatus> {
    let start = std::time::Instant::now();
    while start.elapsed() < Duration::from_secs(20) {
        if let Ok(Some(s)) = c.try_wait() {
            return Some(s);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let _ = c.kill();
    c.wait().ok()
}

/// Every path of the domain: its two directories, everything under the root, and every
/// `/dev/shm` entry of its prefix.
fn domain_paths(d: &Domain) -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let p = e.path();
            out.push(p.clone());
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                walk(&p, out);
            }
        }
    }
    let mut v = vec![d.base.clone(), d.root.clone()];
    walk(&d.root, &mut v);
    for e in std::fs::read_dir("/dev/shm").unwrap().flatten() {
        if e.file_name().to_string_lossy().starts_with(&d.prefix) {
            v.push(e.path());
        }
    }
    v
}

#[test]
fn every_resource_of_a_live_instance_is_this_users_and_owner_only() {
    let _g = serial();
    let (inst, out) = (instance("sec-own"), scratch("sec-own"));
    let flight = Flight::start(&inst, &out);
    wait_for_tick(&inst, 50, LIMIT);
    let d = Domain::of_this_user();
    let paths = domain_paths(&d);
    let segments: Vec<&PathBuf> = paths.iter().filter(|p| p.starts_with("/dev/shm")).collect();
    // The live instance's services are there (data, dynamic config, connections, events).
    assert!(segments.len() >= 10, "only {} segments of {} in /dev/shm: {segments:?}", segments.len(), d.prefix);
    assert!(segments.contains(&&d.mgmt_segment()), "no management segment under our prefix: {segments:?}");
    for dir in [&d.base, &d.root] {
        let m = std::fs::symlink_metadata(dir).unwrap();
        assert!(m.is_dir(), "{}", dir.display());
        assert_eq!((m.uid(), m.mode() & 0o777), (euid(), 0o700), "{}", dir.display());
    }
    for p in &paths {
        let Ok(m) = std::fs::symlink_metadata(p) else { continue }; // a port that ended meanwhile
        assert_eq!(m.uid(), euid(), "{} belongs to uid {}", p.display(), m.uid());
        assert_eq!(m.mode() & 0o002, 0, "{} is writable by others ({:o})", p.display(), m.mode());
        if p.starts_with("/dev/shm") {
            assert_eq!(m.mode() & 0o077, 0, "{} is open to others ({:o})", p.display(), m.mode());
        }
    }
    let r = flight.stop(&out);
    assert!(r["ticks"].as_u64().unwrap_or(0) >= 50, "{r}");
}

/// An unprivileged user that exists for one test (removed on drop).
struct ThrowawayUser {
    name: String,
    uid: u32,
    gid: u32,
}

impl ThrowawayUser {
    fn create() -> Result<Self, String> {
        let name = format!("qsx{}", std::process::id() % 1_000_000);
        let o = Command::new("useradd")
            .args(["--system", "--no-create-home", "--shell", "/usr/sbin/nologin", &name])
            .output()
            .map_err(|e| format!("useradd: {e}"))?;
        if !o.status.success() {
            return Err(format!("useradd {name}: {}", String::from_utf8_lossy(&o.stderr)));
        }
        let id = |flag: &str| -> Result<u32, String> {
            let o = Command::new("id").args([flag, &name]).output().map_err(|e| format!("id: {e}"))?;
            String::from_utf8_lossy(&o.stdout).trim().parse().map_err(|e| format!("id {flag} {name}: {e}"))
        };
        let (uid, gid) = (id("-u")?, id("-g")?);
        assert_ne!(uid, 0);
        Ok(Self { name, uid, gid })
    }

    /// `program args…` run as this user, with a clean environment plus `env`.
    fn command(&self, program: &Path, env: &[(&str, &str)]) -> Command {
        let mut c = Command::new(program);
        c.uid(self.uid).gid(self.gid).env_clear().env("PATH", "/usr/bin:/bin").current_dir("/");
        c.envs(env.iter().copied());
        c
    }
}

impl Drop for ThrowawayUser {
    fn drop(&mut self) {
        // Whatever it created in /dev/shm (a file under our prefix would make every later run
        // refuse to start, rightly): removed with the user, pass or fail.
        if let Ok(dir) = std::fs::read_dir("/dev/shm") {
            for e in dir.flatten() {
                if e.metadata().is_ok_and(|m| m.uid() == self.uid) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        let _ = Command::new("userdel").arg(&self.name).output();
    }
}

/// A copy of one of the test binaries that any user may run (the build tree may not be theirs).
fn runnable_copy(exe: &str, dir: &Path) -> PathBuf {
    let to = dir.join(Path::new(exe).file_name().unwrap());
    std::fs::copy(exe, &to).unwrap();
    std::fs::set_permissions(&to, std::fs::Permissions::from_mode(0o755)).unwrap();
    to
}

#[test]
fn a_throwaway_user_can_neither_enter_an_instance_nor_stop_a_new_run() {
    if euid() != 0 {
        eprintln!("skipped: creating a throwaway user needs root (this test runs as uid {})", euid());
        return;
    }
    let user = match ThrowawayUser::create() {
        Ok(u) => u,
        Err(e) => {
            eprintln!("skipped: no throwaway user could be made: {e}");
            return;
        }
    };
    let _g = serial();
    let (inst, out) = (instance("sec-intruder"), scratch("sec-intruder"));
    let bin = scratch("sec-bin");
    std::fs::set_permissions(&bin, std::fs::Permissions::from_mode(0o755)).unwrap();
    let intruder = runnable_copy(env!("CARGO_BIN_EXE_quadstep-intruder"), &bin);
    let front_door = runnable_copy(env!("CARGO_BIN_EXE_quadstep-under-test"), &bin);

    let flight = Flight::start(&inst, &out);
    let before = wait_for_tick(&inst, 50, LIMIT).header.tick;
    let d = Domain::of_this_user();
    let paths = domain_paths(&d);
    assert!(paths.contains(&d.mgmt_segment()), "{paths:?}");

    // 1. Writing 16 bytes of 0xff into every file quadstep's iceoryx2 uses (the attack of the
    //    issue), and listing the root: every attempt is refused by the kernel.
    let files: Vec<&PathBuf> = paths.iter().filter(|p| !p.is_dir()).collect();
    assert!(files.len() >= 10, "{files:?}");
    // `dd conv=nocreat`: a file that ended meanwhile (a port closed) is not created anew under our
    // prefix; anyone may create a file in /dev/shm, the attack is writing into ours.
    let script = r#"for f in "$@"; do
        if printf '\377\377\377\377\377\377\377\377\377\377\377\377\377\377\377\377' | dd of="$f" conv=nocreat,notrunc 2>/dev/null; then echo "WROTE $f"; fi
      done
      ls "$ROOT" >/dev/null 2>&1 && echo "LISTED $ROOT"
      echo done"#;
    let mut sh = user.command(Path::new("/bin/sh"), &[("ROOT", &d.root.display().to_string())]);
    sh.arg("-c").arg(script).arg("sh").args(&files);
    let o = run(sh, LIMIT);
    let said = String::from_utf8_lossy(&o.stdout);
    assert!(said.trim_end().ends_with("done"), "the script did not run: {said} {}", String::from_utf8_lossy(&o.stderr));
    assert!(!said.contains("WROTE") && !said.contains("LISTED"), "{said}");

    // 2. Entering with iceoryx2 itself, the owner's root and prefix, none of quadstep's checks.
    let mut c = user.command(&intruder, &[]);
    c.args([&d.root.display().to_string(), &d.prefix, &inst]);
    let o = run(c, LIMIT);
    let said = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success() && said.contains("node: refused"), "{said}");

    // 3. Entering with quadstep, pointed at the owner's domain: refused at start-up (exit 4),
    //    naming the directory and its owner.
    let base = d.base.display().to_string();
    let mut c = user.command(&front_door, &[("QUADSTEP_IOX_ROOT", &base)]);
    c.args(["ctrl", "--instance", &inst, "--out", "/tmp"]);
    let o = run(c, LIMIT);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(runtime::outcome::EXIT_STARTUP as i32), "{err}");
    assert!(err.contains(&base) && err.contains("belongs to uid 0"), "{err}");

    // The flight went on through all of it, and ends with every tick accounted for.
    wait_for_tick(&inst, before + 200, LIMIT);
    let r = flight.stop(&out);
    let ticks = r["ticks"].as_u64().unwrap();
    assert!(ticks > before + 200, "{r}");
    assert_eq!(r["on_time"].as_u64().unwrap() + r["deadline_misses"].as_u64().unwrap(), ticks, "{r}");

    // 4. A new run after the attempts starts and flies every tick.
    let out2 = scratch("sec-after");
    let mut c = quadstep!();
    c.args(["fly", "--pace", "free", "--ticks", "500", "--json", "--out"]).arg(&out2).args(gentle());
    let o = run(c, LIMIT);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(json(&out2.join("report.json"))["ticks"].as_u64(), Some(500));
    let _ = std::fs::remove_dir_all(&bin);
}
