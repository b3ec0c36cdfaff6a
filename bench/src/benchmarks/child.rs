//! Helper processes of the benchmarks: this binary re-executed in a hidden role,
//! always reaped, and killed by a watchdog when it overstays.

use std::ffi::OsString;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};

/// A helper process that is killed and reaped when dropped before it was waited for.
pub struct Helper {
    child: Option<Child>,
    what: String,
}

impl Helper {
    /// Starts `quadstep <role> <args…>` with stdout discarded and stderr inherited.
    ///
    /// The helper starts with every CPU allowed (see [`with_all_cpus`]) and pins itself.
    pub fn spawn(role: &str, args: &[OsString]) -> Result<Self> {
        let exe = std::env::current_exe().context("locating the quadstep binary")?;
        let child = with_all_cpus(|| {
            Command::new(exe)
                .arg(role)
                .args(args)
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::inherit())
                .spawn()
        })
        .with_context(|| format!("starting the {role} helper"))?;
        Ok(Self { child: Some(child), what: role.to_string() })
    }

    /// Whether the helper has exited already (a failed start-up, a crash).
    pub fn exited(&mut self) -> bool {
        self.child.as_mut().is_none_or(|c| !matches!(c.try_wait(), Ok(None)))
    }

    /// Waits up to `limit` for a successful exit; kills the helper when the time is up.
    pub fn wait(mut self, limit: Duration) -> Result<()> {
        let Some(mut child) = self.child.take() else { return Ok(()) };
        let start = Instant::now();
        loop {
            if let Some(st) = child.try_wait()? {
                if !st.success() {
                    bail!("the {} helper failed ({st})", self.what);
                }
                return Ok(());
            }
            if start.elapsed() > limit {
                let _ = child.kill();
                let _ = child.wait();
                bail!("watchdog: the {} helper took longer than {} s and was killed", self.what, limit.as_secs_f64());
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

impl Drop for Helper {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A path or value as a command-line argument.
pub fn arg(s: impl Into<OsString>) -> OsString {
    s.into()
}

/// A unique name stem for this process's resources (shm objects, socket paths, instances).
pub fn unique(tag: &str) -> String {
    format!("qsb-{tag}-{}-{:x}", std::process::id(), runtime::realtime::now_ns() & 0xffff_ffff)
}

/// Runs `f` with this thread allowed on every CPU, then restores its affinity.
///
/// A child inherits its parent's affinity mask, and `runtime::realtime::setup` only finds the
/// cores of its current mask (`core_affinity::get_core_ids`): a child of a process pinned
/// to core 0 could never pin itself to core 1. Processes spawned inside `f` can.
pub fn with_all_cpus<T>(f: impl FnOnce() -> T) -> T {
    // SAFETY: cpu_set_t is plain data; the calls get valid pointers and sizes for this thread.
    unsafe {
        let mut old: libc::cpu_set_t = std::mem::zeroed();
        let size = std::mem::size_of::<libc::cpu_set_t>();
        let have = libc::sched_getaffinity(0, size, &mut old) == 0;
        let mut all: libc::cpu_set_t = std::mem::zeroed();
        let n = libc::sysconf(libc::_SC_NPROCESSORS_CONF).clamp(1, libc::CPU_SETSIZE as libc::c_long) as usize;
        for cpu in 0..n {
            libc::CPU_SET(cpu, &mut all);
        }
        libc::sched_setaffinity(0, size, &all);
        let r = f();
        if have {
            libc::sched_setaffinity(0, size, &old);
        }
        r
    }
}
