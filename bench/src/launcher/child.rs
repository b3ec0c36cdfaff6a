//! The two children of a flight: starting each role (or your controller's command), forwarding
//! its stderr with a tail kept for the report, stopping it with a grace period, reading the
//! result it wrote, and a start-up refusal's reason.

use super::*;

/// Lines of each child's stderr kept for the report and for a refusal's reason.
pub(super) const STDERR_TAIL: usize = 20;

/// How long a process is given to stop on SIGTERM (when its peer refused to start) before SIGKILL.
pub(super) const STOP_GRACE: Duration = Duration::from_secs(5);

/// The name of a signal ("SIGKILL"), or "signal N".
pub fn signal_name(sig: i32) -> String {
    let name = match sig {
        libc::SIGHUP => "SIGHUP",
        libc::SIGINT => "SIGINT",
        libc::SIGQUIT => "SIGQUIT",
        libc::SIGILL => "SIGILL",
        libc::SIGTRAP => "SIGTRAP",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGFPE => "SIGFPE",
        libc::SIGKILL => "SIGKILL",
        libc::SIGUSR1 => "SIGUSR1",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGUSR2 => "SIGUSR2",
        libc::SIGPIPE => "SIGPIPE",
        libc::SIGALRM => "SIGALRM",
        libc::SIGTERM => "SIGTERM",
        libc::SIGXCPU => "SIGXCPU",
        libc::SIGXFSZ => "SIGXFSZ",
        libc::SIGSYS => "SIGSYS",
        _ => return format!("signal {sig}"),
    };
    name.to_string()
}

/// One child process of the launcher: its stderr forwarded line by line (the last lines kept),
/// the signals the launcher sent it, and its exit status once reaped.
pub(super) struct Proc {
    pub(super) role: &'static str,
    /// "the plant" / "the controller".
    pub(super) name: &'static str,
    pub(super) child: Child,
    pub(super) status: Option<ExitStatus>,
    pub(super) sent: Vec<i32>,
    pub(super) tail: Arc<Mutex<VecDeque<String>>>,
    pub(super) reader: Option<std::thread::JoinHandle<()>>,
    /// Your controller (`--controller-cmd`): it writes no result file, and none is missed.
    pub(super) foreign: bool,
}

/// Copies a child's stderr to ours line by line and keeps its last [`STDERR_TAIL`] lines.
pub(super) fn forward_stderr(pipe: ChildStderr, tail: &Mutex<VecDeque<String>>) {
    let mut r = BufReader::new(pipe);
    let mut buf = Vec::new();
    loop {
        buf.clear();
        match r.read_until(b'\n', &mut buf) {
            Ok(0) | Err(_) => break,
            Ok(_) => {
                {
                    let mut e = std::io::stderr().lock();
                    let _ = e.write_all(&buf);
                    if !buf.ends_with(b"\n") {
                        let _ = e.write_all(b"\n");
                    }
                }
                let line = String::from_utf8_lossy(&buf).trim_end().to_string();
                if !line.is_empty() {
                    let mut t = tail.lock().unwrap_or_else(|e| e.into_inner());
                    if t.len() == STDERR_TAIL {
                        t.pop_front();
                    }
                    t.push_back(line);
                }
            }
        }
    }
}

/// How long the plant waits for a controller started with `--controller-cmd` (ms).
pub const CONTROLLER_CMD_STARTUP_MS: u64 = 600_000;

/// `cmd` with `{instance}`, `{out}` and `{config}` replaced, each value single-quoted for `sh`.
pub fn expand_controller_cmd(cmd: &str, instance: &str, out: &Path, config: &Path) -> String {
    let q = |v: &str| format!("'{}'", v.replace('\'', "'\\''"));
    cmd.replace("{instance}", &q(instance))
        .replace("{out}", &q(&out.display().to_string()))
        .replace("{config}", &q(&config.display().to_string()))
}

impl Proc {
    /// Starts your controller: `sh -c CMD` with the instance in its arguments (`{instance}`) and
    /// environment (`QUADSTEP_INSTANCE`, `QUADSTEP_OUT`, `QUADSTEP_CONFIG`), pinned to
    /// `realtime.ctrl_core` and at the controller's SCHED_FIFO priority when the config asks and the
    /// host grants it (set before `exec`, so its threads inherit them).
    pub(super) fn spawn_command(cmd: &str, instance: &str, config: &Path, out: &Path, cfg: &Config) -> Result<Self> {
        use std::os::unix::process::CommandExt;
        let text = expand_controller_cmd(cmd, instance, out, config);
        let rt = cfg.realtime.clone();
        let mut c = Command::new("sh");
        c.arg("-c")
            .arg(&text)
            .env("QUADSTEP_INSTANCE", instance)
            .env("QUADSTEP_OUT", out)
            .env("QUADSTEP_CONFIG", config)
            .stderr(Stdio::piped());
        // SAFETY: between fork and exec only async-signal-safe system calls on this process, with
        // valid arguments; failures are ignored (the controller then runs unpinned, at normal priority).
        unsafe {
            c.pre_exec(move || {
                if rt.pin && rt.ctrl_core < libc::CPU_SETSIZE as usize {
                    let mut set: libc::cpu_set_t = std::mem::zeroed();
                    libc::CPU_SET(rt.ctrl_core, &mut set);
                    libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
                }
                if rt.sched_fifo {
                    let p = libc::sched_param { sched_priority: rt.priority };
                    libc::sched_setscheduler(0, libc::SCHED_FIFO, &p);
                }
                Ok(())
            });
        }
        let child = c.spawn().with_context(|| format!("starting your controller: sh -c {text}"))?;
        Self::with_child("ctrl", child, true)
    }

    pub(super) fn spawn(
        role: &'static str,
        instance: &str,
        config: &Path,
        out: &Path,
        extra: &[String],
        netns: Option<&Path>,
    ) -> Result<Self> {
        use std::os::fd::AsRawFd;
        use std::os::unix::process::CommandExt;
        let exe = std::env::current_exe().context("locating the quadstep binary")?;
        let mut c = Command::new(exe);
        let ns = match netns {
            Some(p) => {
                Some(std::fs::File::open(p).with_context(|| format!("opening the network namespace {}", p.display()))?)
            }
            None => None,
        };
        if let Some(fd) = ns.as_ref().map(|f| f.as_raw_fd()) {
            // SAFETY: between fork and exec one system call (setns, async-signal-safe) on an fd this
            // process holds open until after the spawn.
            unsafe {
                c.pre_exec(move || {
                    if libc::setns(fd, libc::CLONE_NEWNET) == 0 {
                        Ok(())
                    } else {
                        Err(std::io::Error::last_os_error())
                    }
                });
            }
        }
        let child = c
            .arg(role)
            .args(["--instance", instance])
            .args(extra)
            .arg("--config")
            .arg(config)
            .arg("--out")
            .arg(out)
            .arg("--quiet")
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("starting the {role} process"))?;
        drop(ns);
        Self::with_child(role, child, false)
    }

    /// A started child: its stderr forwarded (and its tail kept) by a thread of its own.
    pub(super) fn with_child(role: &'static str, mut child: std::process::Child, foreign: bool) -> Result<Self> {
        let tail = Arc::new(Mutex::new(VecDeque::with_capacity(STDERR_TAIL)));
        let reader = match child.stderr.take() {
            Some(pipe) => {
                let t = Arc::clone(&tail);
                match std::thread::Builder::new().name(format!("{role}-stderr")).spawn(move || forward_stderr(pipe, &t))
                {
                    Ok(h) => Some(h),
                    Err(e) => {
                        let _ = child.kill();
                        let _ = child.wait();
                        return Err(e).with_context(|| format!("forwarding the {role} process's stderr"));
                    }
                }
            }
            None => None,
        };
        let name = match (role, foreign) {
            ("plant", _) => "the plant",
            (_, true) => "your controller",
            _ => "the controller",
        };
        Ok(Self { role, name, child, status: None, sent: Vec::new(), tail, reader, foreign })
    }

    pub(super) fn pid(&self) -> u32 {
        self.child.id()
    }

    pub(super) fn result_file(&self) -> String {
        format!("{}.json", self.role)
    }

    pub(super) fn poll(&mut self) -> Result<Option<ExitStatus>> {
        if self.status.is_none() {
            self.status = self.child.try_wait().with_context(|| format!("waiting for the {} process", self.role))?;
        }
        Ok(self.status)
    }

    pub(super) fn running(&self) -> bool {
        self.status.is_none()
    }

    /// Sends `sig` unless the process was already reaped (so its pid cannot have been reused).
    pub(super) fn signal(&mut self, sig: i32) {
        if self.running() {
            // SAFETY: signalling our own child by pid; it is not reaped yet, so the pid is still ours.
            unsafe { libc::kill(self.child.id() as libc::pid_t, sig) };
            self.sent.push(sig);
        }
    }

    pub(super) fn kill(&mut self) {
        self.signal(libc::SIGKILL);
        if self.running() {
            self.status = self.child.wait().ok();
        }
    }

    /// SIGTERM, then SIGKILL when it has not stopped within `grace`.
    pub(super) fn stop(&mut self, grace: Duration) {
        self.signal(libc::SIGTERM);
        let t = Instant::now();
        while self.running() && t.elapsed() < grace {
            if self.poll().is_err() {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        self.kill();
    }

    /// Exited with 2 (config) or 4 (start-up refused) by itself, without its result: it refused to start.
    pub(super) fn refused(&self, out: &Path) -> Option<u8> {
        let code = self.status?.code()?;
        let startup = [runtime::outcome::EXIT_CONFIG, runtime::outcome::EXIT_STARTUP];
        let c = startup.into_iter().find(|&c| i32::from(c) == code)?;
        (self.sent.is_empty() && !out.join(self.result_file()).exists()).then_some(c)
    }

    pub(super) fn died_by_foreign_signal(&self) -> bool {
        self.status.and_then(|s| s.signal()).is_some_and(|sig| !self.sent.contains(&sig))
    }

    /// Its last lines on stderr (waits for the forwarding thread, which ends with the process).
    pub(super) fn stderr_tail(&mut self) -> Vec<String> {
        if !self.running() {
            if let Some(h) = self.reader.take() {
                let _ = h.join();
            }
        }
        self.tail.lock().unwrap_or_else(|e| e.into_inner()).iter().cloned().collect()
    }

    /// Its last line on stderr, or what it did without one.
    pub(super) fn reason(&mut self) -> String {
        let code = self.status.and_then(|s| s.code()).map_or("?".to_string(), |c| c.to_string());
        match self.stderr_tail().pop() {
            Some(line) => line,
            None => format!("{} exited {code} at start-up and said nothing on stderr", self.name),
        }
    }

    pub(super) fn report(&mut self, result_missing: bool, result_error: Option<String>) -> ProcessReport {
        let signal = self.status.and_then(|s| s.signal());
        let killed_by_launcher = signal.is_some_and(|s| self.sent.contains(&s));
        ProcessReport {
            pid: self.pid(),
            exit_code: self.status.and_then(|s| s.code()),
            signal: signal.map(signal_name),
            killed_by_launcher,
            result_file: self.result_file(),
            result_missing,
            result_error,
            died: result_missing || (signal.is_some() && !killed_by_launcher),
            stderr_tail: self.stderr_tail(),
        }
    }
}

impl Drop for Proc {
    /// A child is never left behind, whatever error ended the launcher early.
    fn drop(&mut self) {
        if self.running() {
            self.kill();
        }
    }
}

/// Reads a process's result file: the result, or none and why (none without a reason when it is absent).
pub(super) fn read_result<T: serde::de::DeserializeOwned>(path: &Path) -> (Option<T>, Option<String>) {
    match std::fs::read_to_string(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => (None, None),
        Err(e) => (None, Some(format!("reading {}: {e}", path.display()))),
        Ok(t) => match serde_json::from_str(&t) {
            Ok(v) => (Some(v), None),
            Err(e) => (None, Some(format!("parsing {}: {e}", path.display()))),
        },
    }
}

/// The start-up refusal of one or both processes as the launcher's error: the refusing process's
/// reason, exit code 4 (or 2 for a config error), after stopping the other one.
pub(super) fn refusal(plant: &mut Proc, ctrl: &mut Proc, out: &Path) -> ExitError {
    let first = [plant.refused(out), ctrl.refused(out)];
    // The other one would wait for its peer until its start-up timeout.
    for p in [&mut *plant, &mut *ctrl] {
        if p.running() {
            p.stop(STOP_GRACE);
        }
    }
    let mut parts = Vec::new();
    let mut code = runtime::outcome::EXIT_STARTUP;
    for (p, refused) in [(plant, first[0]), (ctrl, first[1])] {
        match refused {
            Some(c) => {
                code = code.min(c);
                let what = if c == runtime::outcome::EXIT_CONFIG { "refused its config" } else { "refused to start" };
                let (name, reason) = (p.name, p.reason());
                parts.push(format!("{name} {what} (exit {c}): {reason}"));
            }
            None if !p.sent.is_empty() => {
                let said = match p.stderr_tail().pop() {
                    Some(l) => format!(" (it said: {l})"),
                    None => String::new(),
                };
                parts.push(format!("{} was stopped by the launcher{said}", p.name));
            }
            None => {
                let state = p.report(!out.join(p.result_file()).exists(), None).state();
                parts.push(format!("{} ended: {state}", p.name));
            }
        }
    }
    ExitError { code, message: parts.join("; ") }
}
