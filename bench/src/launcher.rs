//! The launcher behind `quadstep fly`: resolves the config, starts the plant
//! and the controller as two processes (re-executing this binary in its
//! `plant` and `ctrl` roles, which call the same library entry points as the
//! `plant-proc` and `ctrl-proc` binaries), forwards their stderr, waits for
//! both under a watchdog, and merges what both wrote into one report.
//!
//! Whatever died, the report is written: a process killed by a signal or that
//! ended without its result is marked dead in `report.json`, its figures are
//! null, and the outputs of the side that lived are drawn. A process that
//! refused to start (exit 4, or 2 for its config) makes the launcher stop the
//! other and exit with the same code and the refusing process's reason.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Write};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStderr, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use common::config::{Config, ControllerKind, Pace, WaitStrategy};
use runtime::histogram::Percentiles;
use runtime::outcome::{CtrlResult, PlantResult, EXIT_OTHER, EXIT_PEER_DEAD, EXIT_SIGNAL};
use runtime::realtime::Granted;
use serde::Serialize;

use crate::outputs::RunOutputs;

/// What `quadstep fly` was asked to do.
#[derive(Debug, Clone, Default)]
pub struct FlyOptions {
    /// TOML config file.
    pub config: Option<PathBuf>,
    /// `--set KEY=VALUE` overrides.
    pub sets: Vec<String>,
    /// Controller, overriding the config.
    pub controller: Option<ControllerKind>,
    /// Pace, overriding the config.
    pub pace: Option<Pace>,
    /// Wait strategy of both processes, overriding the config.
    pub wait: Option<WaitStrategy>,
    /// Flight duration (s).
    pub duration: Option<f64>,
    /// Number of ticks (instead of a duration).
    pub ticks: Option<u64>,
    /// Output folder.
    pub out: Option<PathBuf>,
    /// iceoryx2 instance (default: a fresh one).
    pub instance: Option<String>,
    /// Watchdog: kill both processes after this long (s).
    pub timeout_s: Option<f64>,
    /// Show a progress bar (only when stderr is a terminal).
    pub progress: bool,
    /// Print a status line (ticks, misses, RSS) this often, and keep them in the report.
    pub report_every: Option<Duration>,
    /// The live view (`--live`), served by the launcher (never by the real-time processes).
    pub live: live::LiveArgs,
    /// The transport of the two processes. Zenoh's endpoints are the launcher's (over loopback on a
    /// free port); of its options only the config file both processes start from is taken.
    pub transport: transports::Transport,
    /// Your controller: a shell command started in place of quadstep's own (`--controller-cmd`).
    pub controller_cmd: Option<String>,
    /// Print events as they happen on stderr (failsafe entered/left, bursts of misses).
    pub events: bool,
}

impl FlyOptions {
    /// What is left of these options once the config is resolved ([`resolve_config`]).
    pub fn run_options(&self) -> RunOptions {
        RunOptions {
            out: self.out.clone(),
            instance: self.instance.clone(),
            timeout_s: self.timeout_s,
            progress: self.progress,
            report_every: self.report_every,
            live: self.live.clone(),
            transport: self.transport.clone(),
            controller_cmd: self.controller_cmd.clone(),
            events: self.events,
        }
    }
}

/// How a flight with a resolved config is run ([`launch_config`], [`fly_config`]).
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Output folder (default `runs/<UTC time>-<controller>`).
    pub out: Option<PathBuf>,
    /// iceoryx2 instance (default: a fresh one).
    pub instance: Option<String>,
    /// Watchdog: kill both processes after this long (s).
    pub timeout_s: Option<f64>,
    /// Show a progress bar (only when stderr is a terminal).
    pub progress: bool,
    /// Print a status line (ticks, misses, RSS) this often, and keep them in the report.
    pub report_every: Option<Duration>,
    /// The live view (`--live`), served by the launcher (never by the real-time processes).
    pub live: live::LiveArgs,
    /// The transport of the two processes. Zenoh's endpoints are the launcher's (over loopback on a
    /// free port); of its options only the config file both processes start from is taken.
    pub transport: transports::Transport,
    /// Your controller: a shell command started in place of quadstep's own (`--controller-cmd`).
    pub controller_cmd: Option<String>,
    /// Print events as they happen on stderr (failsafe entered/left, bursts of misses).
    pub events: bool,
}

/// The flags of each role for `transport`: over Zenoh the plant listens on a free loopback port the
/// launcher picked and the controller connects to it, both from the config file given, if any.
fn transport_flags(transport: &transports::Transport) -> Result<(Vec<String>, Vec<String>)> {
    match transport {
        transports::Transport::Iceoryx2 => Ok((vec![], vec![])),
        transports::Transport::Zenoh(given) => {
            let port = std::net::TcpListener::bind("127.0.0.1:0")
                .and_then(|l| l.local_addr())
                .context("picking a free loopback port for zenoh")?
                .port();
            let ep = format!("tcp/127.0.0.1:{port}");
            let z = |listen: bool| {
                transports::TransportArgs::to_flags(&transports::Transport::Zenoh(
                    transports::zenoh_link::ZenohOptions {
                        listen: if listen { vec![ep.clone()] } else { vec![] },
                        connect: if listen { vec![] } else { vec![ep.clone()] },
                        scout: false,
                        config_file: given.config_file.clone(),
                    },
                ))
            };
            Ok((z(true), z(false)))
        }
    }
}

/// The launcher's own refusals and failures (exit code 1, as any error that is neither a
/// [`ExitError`] nor a config error).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LaunchError {
    /// Both a duration and a tick count.
    #[error("give either --duration or --ticks, not both")]
    DurationAndTicks,
    /// A tick count out of range.
    #[error("--ticks {0}: allowed range is 2 (one step) to 1e9")]
    Ticks(u64),
    /// A watchdog that is not a positive number of seconds.
    #[error("--timeout {0}: must be a positive number of seconds")]
    Timeout(f64),
    /// The watchdog fired; `report.json` and what exists were written.
    #[error("{}", watchdog_message(*timeout_s, killed))]
    Watchdog {
        /// The watchdog (s).
        timeout_s: f64,
        /// The processes it killed ("plant", "ctrl").
        killed: Vec<String>,
    },
}

fn watchdog_message(timeout: f64, killed: &[String]) -> String {
    if killed.len() == 2 {
        return format!("watchdog: the run took longer than {timeout:.0} s; both processes were killed");
    }
    format!(
        "watchdog: the run took longer than {timeout:.0} s; the {} process was killed; report.json written",
        killed.join(", ")
    )
}

/// One periodic status line of a long run.
#[derive(Debug, Clone, Serialize)]
pub struct StatusLine {
    /// Seconds since the launch.
    pub t_s: f64,
    /// Ticks run so far.
    pub ticks: u64,
    /// Deadline misses so far.
    pub deadline_misses: u64,
    /// Resident set size of the plant (KiB).
    pub rss_plant_kib: Option<u64>,
    /// Resident set size of the controller (KiB).
    pub rss_ctrl_kib: Option<u64>,
}

/// VmRSS of a process (KiB).
pub fn rss_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines().find(|l| l.starts_with("VmRSS:"))?.split_whitespace().nth(1)?.parse().ok()
}

/// The latency histograms of a run, percentiles in ns (`T = Option<Percentiles>` in `report.json`,
/// where a histogram of a process that died is absent).
#[derive(Debug, Clone, Serialize)]
pub struct Latencies<T = Percentiles> {
    /// Controller: sample received → command published.
    pub compute: T,
    /// Plant: sample published → command received.
    pub round_trip: T,
    /// Controller: sample stamp → receipt.
    pub one_way: T,
    /// Plant: wake − t_k (real-time pace).
    pub wake_lateness: T,
    /// Plant: deadline − command arrival (real-time pace).
    pub slack: T,
}

/// The real-time set-up of both processes (`B = Option<bool>`, `G = Option<Granted>` in
/// `report.json`, where the set-up of a process that died is unknown).
#[derive(Debug, Clone, Serialize)]
pub struct RealtimeReport<B = bool, G = Granted> {
    /// Both processes pinned.
    pub pinned: B,
    /// Both granted SCHED_FIFO.
    pub sched_fifo: B,
    /// Both granted mlockall.
    pub mlockall: B,
    /// The plant's steps.
    pub plant: G,
    /// The controller's steps.
    pub ctrl: G,
}

/// One run in which both processes lived and wrote their results: what `compare` and `bench`
/// read ([`fly`]). `report.json` is a [`RunReport`], which also represents a side that died.
#[derive(Debug, Clone, Serialize)]
pub struct FlyReport {
    /// Controller name.
    pub controller: &'static str,
    /// free or realtime.
    pub pace: &'static str,
    /// Wait strategy (plant/ctrl when they differ, else one word).
    pub wait: String,
    /// The iceoryx2 instance.
    pub instance: String,
    /// Ticks run.
    pub ticks: u64,
    /// x-RMSE of the true flight (m).
    pub rmse_x: f64,
    /// z-RMSE (m).
    pub rmse_z: f64,
    /// Commands that arrived in time.
    pub on_time: u64,
    /// Deadline misses (command held).
    pub deadline_misses: u64,
    /// Stale commands dropped.
    pub stale_commands: u64,
    /// Latency percentiles (ns).
    pub latency_ns: Latencies,
    /// Real-time set-up.
    pub realtime: RealtimeReport,
    /// Ticks per second of the loop.
    pub ticks_per_s: f64,
    /// Simulated time over wall time.
    pub realtime_factor: f64,
    /// The plant's full result.
    pub plant: PlantResult,
    /// The controller's full result.
    pub ctrl: CtrlResult,
    /// Exit code of the plant.
    pub plant_exit: Option<i32>,
    /// Exit code of the controller.
    pub ctrl_exit: Option<i32>,
    /// The run folder.
    pub out: PathBuf,
    /// The launcher was stopped by SIGINT/SIGTERM (and told both processes).
    pub interrupted: bool,
    /// Periodic status lines (`report_every`).
    pub status: Vec<StatusLine>,
}

/// How one child process ended, as the launcher saw it.
#[derive(Debug, Clone, Serialize)]
pub struct ProcessReport {
    /// Its pid.
    pub pid: u32,
    /// Its exit code, when it exited (rather than being killed by a signal).
    pub exit_code: Option<i32>,
    /// The signal that killed it, by name (e.g. "SIGKILL"), when one did.
    pub signal: Option<String>,
    /// That signal was sent by the launcher (its watchdog, forwarding SIGINT/SIGTERM, or stopping
    /// the peer of a process that refused to start).
    pub killed_by_launcher: bool,
    /// Its result file (`plant.json` or `ctrl.json`).
    pub result_file: String,
    /// It left no readable result file.
    pub result_missing: bool,
    /// Why its result file could not be read, when it exists but did not read back.
    pub result_error: Option<String>,
    /// It died: killed by a signal the launcher did not send, or ended without its result.
    pub died: bool,
    /// Its last lines on stderr (forwarded to the launcher's stderr as they came).
    pub stderr_tail: Vec<String>,
}

impl ProcessReport {
    /// "DIED (SIGKILL)", "KILLED by the launcher (SIGKILL)", "DIED (exit 1)", or "exit 0".
    pub fn state(&self) -> String {
        match (&self.signal, self.exit_code) {
            (Some(s), _) if self.killed_by_launcher => format!("KILLED by the launcher ({s})"),
            (Some(s), _) => format!("DIED ({s})"),
            (None, Some(c)) if self.died => format!("DIED (exit {c})"),
            (None, Some(c)) => format!("exit {c}"),
            (None, None) => "DIED".to_string(),
        }
    }

    fn killed_by_foreign_signal(&self) -> bool {
        self.signal.is_some() && !self.killed_by_launcher
    }
}

/// Both children of a run.
#[derive(Debug, Clone, Serialize)]
pub struct Processes {
    /// The plant process.
    pub plant: ProcessReport,
    /// The controller process.
    pub ctrl: ProcessReport,
}

/// `report.json`: one run of both processes. A process that died without its results has
/// `null` results (`plant`/`ctrl`) and `null` in every figure that only it measured: the flight
/// metrics and tick accounting come from what the plant applied and measured, never from the
/// controller's telemetry. `processes` says how each process ended.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    /// Controller name.
    pub controller: &'static str,
    /// free or realtime.
    pub pace: &'static str,
    /// Wait strategy (plant/ctrl when they differ, else one word).
    pub wait: String,
    /// The iceoryx2 instance.
    pub instance: String,
    /// The host the run was taken on (what `quadstep doctor` reads), to compare two runs' figures.
    pub host: crate::doctor::host::HostProfile,
    /// Ticks run (plant).
    pub ticks: Option<u64>,
    /// x-RMSE of the true flight (m) (plant).
    pub rmse_x: Option<f64>,
    /// z-RMSE (m) (plant).
    pub rmse_z: Option<f64>,
    /// Commands that arrived in time (plant).
    pub on_time: Option<u64>,
    /// Deadline misses, command held (plant).
    pub deadline_misses: Option<u64>,
    /// Stale commands dropped (plant).
    pub stale_commands: Option<u64>,
    /// Latency percentiles (ns), each from the process that measured it.
    pub latency_ns: Latencies<Option<Percentiles>>,
    /// Real-time set-up (`pinned` etc. are null when unknown).
    pub realtime: RealtimeReport<Option<bool>, Option<Granted>>,
    /// Ticks per second of the loop (plant).
    pub ticks_per_s: Option<f64>,
    /// Simulated time over wall time (plant).
    pub realtime_factor: Option<f64>,
    /// The plant's full result; null when it left none.
    pub plant: Option<PlantResult>,
    /// The controller's full result; null when it left none.
    pub ctrl: Option<CtrlResult>,
    /// Exit code of the plant (null when a signal killed it).
    pub plant_exit: Option<i32>,
    /// Exit code of the controller (null when a signal killed it).
    pub ctrl_exit: Option<i32>,
    /// How each process ended.
    pub processes: Processes,
    /// What the launcher drew from the records (null until written).
    pub outputs: Option<RunOutputs>,
    /// The run folder.
    pub out: PathBuf,
    /// The launcher was stopped by SIGINT/SIGTERM (and told both processes).
    pub interrupted: bool,
    /// Your controller's command (`--controller-cmd`), as it was run; null for quadstep's own.
    pub controller_cmd: Option<String>,
    /// Periodic status lines (`report_every`).
    pub status: Vec<StatusLine>,
}

/// Both of a three-valued "and": false when either is known false, unknown when one is unknown.
fn and3(a: Option<bool>, b: Option<bool>) -> Option<bool> {
    match (a, b) {
        (Some(false), _) | (_, Some(false)) => Some(false),
        (Some(true), Some(true)) => Some(true),
        _ => None,
    }
}

impl RunReport {
    /// The exit code of `quadstep fly` for this run: 5 when the launcher was interrupted, 3 when a
    /// process died by a signal the launcher did not send, else the worst exit code of the two
    /// (0 done, 3 peer died, 5 signal, 6 peer stopped; 1 for an unknown code or a missing result).
    pub fn exit_code(&self) -> u8 {
        if self.interrupted {
            return EXIT_SIGNAL;
        }
        let procs = [&self.processes.plant, &self.processes.ctrl];
        if procs.iter().any(|p| p.killed_by_foreign_signal()) {
            return EXIT_PEER_DEAD;
        }
        procs
            .iter()
            .map(|p| {
                let c = match p.exit_code {
                    Some(c) if (0..=6).contains(&c) => c as u8,
                    _ => EXIT_OTHER,
                };
                if p.result_missing {
                    c.max(EXIT_OTHER)
                } else {
                    c
                }
            })
            .max()
            .unwrap_or(EXIT_OTHER)
    }

    /// "the plant DIED (SIGKILL), no results" for each process without results; empty when both wrote theirs.
    pub fn dead_sides(&self) -> Vec<String> {
        let mut v = Vec::new();
        for (name, p) in [("the plant", &self.processes.plant), ("the controller", &self.processes.ctrl)] {
            if p.died {
                let what = if p.result_missing { "no results" } else { "after writing its results" };
                v.push(format!("{name} {}, {what}", p.state()));
            }
        }
        v
    }

    /// The run as a [`FlyReport`] when both processes wrote their results; otherwise an
    /// [`ExitError`] with this run's exit code (3 when a process died by a signal) naming the dead side.
    pub fn complete(self) -> Result<FlyReport, ExitError> {
        let code = self.exit_code().max(EXIT_OTHER);
        let dead = self.dead_sides();
        let RunReport {
            controller,
            pace,
            wait,
            instance,
            ticks_per_s,
            realtime_factor,
            plant,
            ctrl,
            plant_exit,
            ctrl_exit,
            out,
            interrupted,
            status,
            ..
        } = self;
        let (Some(p), Some(c)) = (plant, ctrl) else {
            return Err(ExitError {
                code,
                message: format!(
                    "{controller} flight in {}: {}; report.json and what the other side wrote are there",
                    out.display(),
                    if dead.is_empty() { "a process left no results".to_string() } else { dead.join("; ") }
                ),
            });
        };
        Ok(FlyReport {
            controller,
            pace,
            wait,
            instance,
            ticks: p.ticks,
            rmse_x: p.metrics.rmse_x,
            rmse_z: p.metrics.rmse_z,
            on_time: p.on_time,
            deadline_misses: p.deadline_misses,
            stale_commands: p.stale_commands,
            latency_ns: Latencies {
                compute: c.compute,
                round_trip: p.round_trip,
                one_way: c.one_way,
                wake_lateness: p.wake_lateness,
                slack: p.slack,
            },
            realtime: RealtimeReport {
                pinned: p.realtime.pinned && c.realtime.pinned,
                sched_fifo: p.realtime.sched_fifo && c.realtime.sched_fifo,
                mlockall: p.realtime.mlockall && c.realtime.mlockall,
                plant: p.realtime.clone(),
                ctrl: c.realtime.clone(),
            },
            ticks_per_s: ticks_per_s.unwrap_or(0.0),
            realtime_factor: realtime_factor.unwrap_or(0.0),
            plant: p,
            ctrl: c,
            plant_exit,
            ctrl_exit,
            out,
            interrupted,
            status,
        })
    }
}

/// An error that ends `quadstep` with its own exit code: a process refused to start (4, with its
/// reason), a process refused its config (2), a process died (3).
#[derive(Debug, Clone)]
pub struct ExitError {
    /// The exit code.
    pub code: u8,
    /// What happened.
    pub message: String,
}

impl std::fmt::Display for ExitError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for ExitError {}

/// Resolves the config of a `fly` once: the file, the `--set`s, then the flags (which win, as
/// `--set`s given last), then `--duration` or `--ticks`; the result is checked like a file.
pub fn resolve_config(o: &FlyOptions) -> Result<Config> {
    let mut sets = o.sets.clone();
    if let Some(k) = o.controller {
        sets.push(format!("controller.kind={}", k.name()));
    }
    if let Some(p) = o.pace {
        sets.push(format!("lockstep.pace={}", p.name()));
    }
    if let Some(w) = o.wait {
        sets.push(format!("lockstep.plant_wait={}", w.name()));
        sets.push(format!("lockstep.ctrl_wait={}", w.name()));
    }
    let mut cfg = Config::load(o.config.as_deref(), &sets)?;
    let duration = match (o.duration, o.ticks) {
        (Some(_), Some(_)) => return Err(LaunchError::DurationAndTicks.into()),
        (Some(d), None) => Some(d),
        (None, Some(n)) if !(2..=1_000_000_000).contains(&n) => return Err(LaunchError::Ticks(n).into()),
        (None, Some(n)) => Some((n - 1) as f64 * cfg.sim.h),
        (None, None) => None,
    };
    if let Some(d) = duration {
        // Checked as `--set sim.duration=…` would be: only the `[sim]` ranges depend on it.
        cfg.sim.duration = d;
        cfg.sim.validate()?;
    }
    Ok(cfg)
}

/// `runs/<UTC timestamp>-<controller>`.
pub fn default_out_dir(kind: ControllerKind) -> PathBuf {
    stamped_dir(kind.name())
}

/// `runs/<UTC timestamp>-<suffix>`.
pub fn stamped_dir(suffix: &str) -> PathBuf {
    runtime::outcome::stamped_dir(suffix)
}

/// Lines of each child's stderr kept for the report and for a refusal's reason.
const STDERR_TAIL: usize = 20;

/// How long a process is given to stop on SIGTERM (when its peer refused to start) before SIGKILL.
const STOP_GRACE: Duration = Duration::from_secs(5);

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
struct Proc {
    role: &'static str,
    /// "the plant" / "the controller".
    name: &'static str,
    child: Child,
    status: Option<ExitStatus>,
    sent: Vec<i32>,
    tail: Arc<Mutex<VecDeque<String>>>,
    reader: Option<std::thread::JoinHandle<()>>,
    /// Your controller (`--controller-cmd`): it writes no result file, and none is missed.
    foreign: bool,
}

/// Copies a child's stderr to ours line by line and keeps its last [`STDERR_TAIL`] lines.
fn forward_stderr(pipe: ChildStderr, tail: &Mutex<VecDeque<String>>) {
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
    fn spawn_command(cmd: &str, instance: &str, config: &Path, out: &Path, cfg: &Config) -> Result<Self> {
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

    fn spawn(role: &'static str, instance: &str, config: &Path, out: &Path, extra: &[String]) -> Result<Self> {
        let exe = std::env::current_exe().context("locating the quadstep binary")?;
        let child = Command::new(exe)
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
        Self::with_child(role, child, false)
    }

    /// A started child: its stderr forwarded (and its tail kept) by a thread of its own.
    fn with_child(role: &'static str, mut child: std::process::Child, foreign: bool) -> Result<Self> {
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

    fn pid(&self) -> u32 {
        self.child.id()
    }

    fn result_file(&self) -> String {
        format!("{}.json", self.role)
    }

    fn poll(&mut self) -> Result<Option<ExitStatus>> {
        if self.status.is_none() {
            self.status = self.child.try_wait().with_context(|| format!("waiting for the {} process", self.role))?;
        }
        Ok(self.status)
    }

    fn running(&self) -> bool {
        self.status.is_none()
    }

    /// Sends `sig` unless the process was already reaped (so its pid cannot have been reused).
    fn signal(&mut self, sig: i32) {
        if self.running() {
            // SAFETY: signalling our own child by pid; it is not reaped yet, so the pid is still ours.
            unsafe { libc::kill(self.child.id() as libc::pid_t, sig) };
            self.sent.push(sig);
        }
    }

    fn kill(&mut self) {
        self.signal(libc::SIGKILL);
        if self.running() {
            self.status = self.child.wait().ok();
        }
    }

    /// SIGTERM, then SIGKILL when it has not stopped within `grace`.
    fn stop(&mut self, grace: Duration) {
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
    fn refused(&self, out: &Path) -> Option<u8> {
        let code = self.status?.code()?;
        let startup = [runtime::outcome::EXIT_CONFIG, runtime::outcome::EXIT_STARTUP];
        let c = startup.into_iter().find(|&c| i32::from(c) == code)?;
        (self.sent.is_empty() && !out.join(self.result_file()).exists()).then_some(c)
    }

    fn died_by_foreign_signal(&self) -> bool {
        self.status.and_then(|s| s.signal()).is_some_and(|sig| !self.sent.contains(&sig))
    }

    /// Its last lines on stderr (waits for the forwarding thread, which ends with the process).
    fn stderr_tail(&mut self) -> Vec<String> {
        if !self.running() {
            if let Some(h) = self.reader.take() {
                let _ = h.join();
            }
        }
        self.tail.lock().unwrap_or_else(|e| e.into_inner()).iter().cloned().collect()
    }

    /// Its last line on stderr, or what it did without one.
    fn reason(&mut self) -> String {
        let code = self.status.and_then(|s| s.code()).map_or("?".to_string(), |c| c.to_string());
        match self.stderr_tail().pop() {
            Some(line) => line,
            None => format!("{} exited {code} at start-up and said nothing on stderr", self.name),
        }
    }

    fn report(&mut self, result_missing: bool, result_error: Option<String>) -> ProcessReport {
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
fn read_result<T: serde::de::DeserializeOwned>(path: &Path) -> (Option<T>, Option<String>) {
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
fn refusal(plant: &mut Proc, ctrl: &mut Proc, out: &Path) -> ExitError {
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

/// Launches both processes for one flight and returns the run, whatever died: `report.json` and
/// every output that can honestly be drawn from what exists are written first. Errors: a
/// start-up refusal (an [`ExitError`] with exit code 4, or 2 for a config error, and the refusing
/// process's reason), the watchdog (after writing what exists), or the launcher's own failures.
pub fn launch(o: &FlyOptions) -> Result<RunReport> {
    launch_config(&resolve_config(o)?, &o.run_options())
}

/// Refuses a free-pace flight over Zenoh where both loops spin on a host without a core to spare:
/// the two spinning SCHED_FIFO loops then hold every core, Zenoh's receive threads (normal policy)
/// get none, and the flight never ends (seen on this 2-core VM: the watchdog fired).
fn check_zenoh_spin(cfg: &Config, transport: &transports::Transport) -> Result<()> {
    use common::config::{Pace, WaitStrategy};
    let spin = cfg.lockstep.plant_wait == WaitStrategy::Spin && cfg.lockstep.ctrl_wait == WaitStrategy::Spin;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if transport.is_zenoh() && cfg.lockstep.pace == Pace::Free && spin && cfg.realtime.sched_fifo && cores < 3 {
        return Err(ExitError {
            code: runtime::outcome::EXIT_CONFIG,
            message: format!(
                "--wait spin at free pace over --transport zenoh on a host of {cores} cores: both loops would spin \
                 SCHED_FIFO on their cores and Zenoh's receive threads would get none; use --wait block or deadline \
                 (or realtime.sched_fifo = false)"
            ),
        }
        .into());
    }
    Ok(())
}

/// [`launch`] with the config already resolved (see [`resolve_config`]).
pub fn launch_config(cfg: &Config, o: &RunOptions) -> Result<RunReport> {
    let out = o.out.clone().unwrap_or_else(|| default_out_dir(cfg.controller.kind));
    // Your controller may build before it joins (a `cargo run`): the plant waits as long as the
    // config allows, 600 s, and the launcher says every few seconds what it waits for.
    let own;
    let cfg = if o.controller_cmd.is_some() {
        let mut c = cfg.clone();
        c.lockstep.startup_timeout_ms = c.lockstep.startup_timeout_ms.max(CONTROLLER_CMD_STARTUP_MS);
        own = c;
        &own
    } else {
        cfg
    };
    let cfg_path = prepare_run_folder(&out, cfg)?;
    let instance = o.instance.clone().unwrap_or_else(transports::iox::fresh_instance);
    let timeout = watchdog_timeout(cfg, o.timeout_s)?;
    runtime::signals::install();
    // The launcher serves the live view: it is not real-time, so the plant and the controller
    // run as they do without it. Subscribed before either starts (no connection set up mid-loop).
    if o.transport.is_zenoh() && o.live.live.is_some() {
        return Err(ExitError {
            code: runtime::outcome::EXIT_CONFIG,
            message: "--live reads the truth stream over iceoryx2: it needs --transport iceoryx2".into(),
        }
        .into());
    }
    check_zenoh_spin(cfg, &o.transport)?;
    let live = o.live.start("quadstep", &instance, cfg)?;
    let (plant_flags, ctrl_flags) = transport_flags(&o.transport)?;
    if o.controller_cmd.is_some() && o.transport.is_zenoh() {
        return Err(ExitError {
            code: runtime::outcome::EXIT_CONFIG,
            message: "--controller-cmd: your controller joins over iceoryx2; drop --transport zenoh".into(),
        }
        .into());
    }
    // Subscribed to the controllers' greetings before either process starts: a greeting reaches a
    // subscriber only while its sender waits in its handshake, which may be over before the
    // launcher's supervision starts (on a loaded machine it was).
    let greetings = if o.events && !o.transport.is_zenoh() {
        transports::iox::GreetingMonitor::open(&instance, runtime::link::Role::Ctrl).ok()
    } else {
        None
    };
    let mut ctrl = match &o.controller_cmd {
        Some(cmd) => Proc::spawn_command(cmd, &instance, &cfg_path, &out, cfg)?,
        None => Proc::spawn("ctrl", &instance, &cfg_path, &out, &ctrl_flags)?,
    };
    let mut plant = match Proc::spawn("plant", &instance, &cfg_path, &out, &plant_flags) {
        Ok(p) => p,
        Err(e) => {
            ctrl.kill();
            return Err(e);
        }
    };
    let watch = Supervisor { instance: &instance, out: &out, ticks: cfg.sim.ticks(), timeout, o };
    let seen = supervise(&mut plant, &mut ctrl, &watch, greetings)?;
    drop(live);
    let watchdog = seen.watchdog;
    if !seen.forwarded && !watchdog && start_refused(&plant, &ctrl, &out) {
        return Err(refusal(&mut plant, &mut ctrl, &out).into());
    }
    let quit_early = seen.yours_quit_early.clone();
    let mut report = run_report(cfg, instance.clone(), &out, &mut plant, &mut ctrl, seen);
    report.controller_cmd = o.controller_cmd.as_ref().map(|c| expand_controller_cmd(c, &instance, &out, &cfg_path));
    if quit_early.is_some() {
        // The launcher stopped the plant in its start-up: it did not die.
        report.processes.plant.died = false;
    }
    write_report(&mut report, cfg)?;
    if let Some(how) = quit_early {
        return Err(ExitError {
            code: runtime::outcome::EXIT_STARTUP,
            message: format!(
                "your controller ended ({how}) before it joined instance `{instance}`: its own messages are above; \
                 the plant was stopped and report.json written in {}",
                out.display()
            ),
        }
        .into());
    }
    if watchdog {
        let killed = [&report.processes.plant, &report.processes.ctrl]
            .iter()
            .filter(|p| p.killed_by_launcher)
            .map(|p| p.result_file.trim_end_matches(".json").to_string())
            .collect();
        return Err(LaunchError::Watchdog { timeout_s: timeout, killed }.into());
    }
    Ok(report)
}

/// Creates the run folder, removes the files of an earlier run in it, writes `config.toml`;
/// returns its path.
fn prepare_run_folder(out: &Path, cfg: &Config) -> Result<PathBuf> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    // A file of an earlier run in this folder must never pass for one of this run.
    for f in crate::outputs::run_files() {
        let _ = std::fs::remove_file(out.join(f));
    }
    let cfg_path = out.join("config.toml");
    std::fs::write(&cfg_path, cfg.to_toml()).with_context(|| format!("writing {}", cfg_path.display()))?;
    Ok(cfg_path)
}

/// The watchdog (s): the one asked for, or a minute plus 1.5 × the flight at real-time pace, a
/// margin per tick and the start-up timeout.
fn watchdog_timeout(cfg: &Config, asked: Option<f64>) -> Result<f64, LaunchError> {
    let ticks = cfg.sim.ticks();
    let timeout = asked.unwrap_or_else(|| {
        let flight =
            if cfg.lockstep.pace == Pace::Realtime { ticks as f64 * cfg.sim.h / cfg.lockstep.speed } else { 0.0 };
        60.0 + flight * 1.5 + ticks as f64 / 5_000.0 + cfg.lockstep.startup_timeout_ms as f64 / 1000.0
    });
    if !(timeout.is_finite() && timeout > 0.0) {
        return Err(LaunchError::Timeout(timeout));
    }
    Ok(timeout)
}

/// What [`supervise`] watches for.
struct Supervisor<'a> {
    instance: &'a str,
    out: &'a Path,
    ticks: u64,
    timeout: f64,
    o: &'a RunOptions,
}

/// What the launcher saw while both processes ran.
#[derive(Default)]
struct Seen {
    /// A SIGINT/SIGTERM reached the launcher and was forwarded to both.
    forwarded: bool,
    /// The watchdog killed what still ran.
    watchdog: bool,
    /// The periodic status lines.
    status: Vec<StatusLine>,
    /// Your controller (`--controller-cmd`) ended before it joined: how (the plant was stopped).
    yours_quit_early: Option<String>,
}

/// One side refused to start (exit 2 or 4 by itself, without its result), and neither was killed
/// by a signal the launcher did not send.
fn start_refused(plant: &Proc, ctrl: &Proc, out: &Path) -> bool {
    let refused = plant.refused(out).is_some() || ctrl.refused(out).is_some();
    refused && !plant.died_by_foreign_signal() && !ctrl.died_by_foreign_signal()
}

/// What the launcher says as it happens, from the truth stream it watches beside the loop (never
/// from the tick): failsafe entered and left, and a second with more than 1 % of its ticks missed.
#[derive(Debug, Default)]
pub struct Events {
    failsafe: bool,
    window: Option<(Instant, u64, u64)>,
    controller: Option<u32>,
    /// A truth message flagged SKIPPED was seen in the current window.
    skipped: bool,
}

impl Events {
    /// The lines for a controller's greeting (its pid), seen at `tick`: joined, or replaced.
    pub fn greeted(&mut self, pid: Option<u32>, tick: u64) -> Vec<String> {
        let Some(pid) = pid else { return Vec::new() };
        let line = match self.controller.replace(pid) {
            None => format!("event: tick {tick}: a controller joined (pid {pid})"),
            Some(old) if old != pid => {
                format!("event: tick {tick}: a new controller (pid {pid}) replaced the one of pid {old}")
            }
            Some(_) => return Vec::new(),
        };
        vec![line]
    }

    /// The line for a controller that greeted and whose process is gone now (seen at `tick`);
    /// the next greeting is then a controller joining.
    pub fn lost(&mut self, tick: u64) -> Vec<String> {
        let Some(pid) = self.controller else { return Vec::new() };
        if process_alive(pid) {
            return Vec::new();
        }
        self.controller = None;
        vec![format!("event: tick {tick}: the controller (pid {pid}) is gone")]
    }

    /// The lines to print for the newest truth message `t`, seen at `now`.
    pub fn see(&mut self, t: &common::wire::Truth, now: Instant) -> Vec<String> {
        let mut v = Vec::new();
        let fs = t.header.flags & common::wire::FLAG_FAILSAFE != 0;
        if fs != self.failsafe {
            self.failsafe = fs;
            v.push(if fs {
                format!(
                    "event: tick {}: failsafe entered ({} deadline misses so far): the controller is late or gone",
                    t.header.tick, t.deadline_misses
                )
            } else {
                format!("event: tick {}: failsafe left, a controller answers again", t.header.tick)
            });
        }
        self.skipped |= t.header.flags & common::wire::FLAG_SKIPPED != 0;
        match self.window {
            None => self.window = Some((now, t.header.tick, t.deadline_misses)),
            Some((t0, k0, m0)) if now.duration_since(t0) >= Duration::from_secs(1) => {
                if std::mem::take(&mut self.skipped) {
                    v.push(format!(
                        "event: tick {}: the plant fell behind wall time and skipped ticks (no sample for them)",
                        t.header.tick
                    ));
                }
                let (ticks, misses) = (t.header.tick.saturating_sub(k0), t.deadline_misses.saturating_sub(m0));
                if ticks > 0 && misses * 100 > ticks {
                    v.push(format!(
                        "event: tick {}: {misses} of the last {ticks} ticks missed their deadline",
                        t.header.tick
                    ));
                }
                self.window = Some((now, t.header.tick, t.deadline_misses));
            }
            Some(_) => {}
        }
        v
    }
}

/// Whether a process of this pid exists (a zombie counts until it is reaped).
fn process_alive(pid: u32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else { return false };
    // SAFETY: signal 0 only checks that the process exists and may be signalled.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// How often the launcher says it still waits for your controller to join.
const WAIT_LINE: Duration = Duration::from_secs(5);

/// The longest wait for the first status line of a run with `report_every`.
pub const FIRST_STATUS: Duration = Duration::from_secs(10);

/// Waits for both processes under the watchdog, forwarding SIGINT/SIGTERM, showing progress and
/// status lines; stops waiting when both ended, one refused to start, or the watchdog fired.
fn supervise(
    plant: &mut Proc,
    ctrl: &mut Proc,
    s: &Supervisor,
    mut greetings: Option<transports::iox::GreetingMonitor>,
) -> Result<Seen> {
    let start = Instant::now();
    let mut seen = Seen::default();
    let bar = progress_bar(s.o.progress, s.ticks);
    // The monitor is a third iceoryx2 node reading the truth stream; it never touches the loop.
    let waiting_for_yours = s.o.controller_cmd.is_some();
    // Events as they happen (failsafe entered and left, bursts of misses) need the truth stream
    // whenever anyone reads stderr: always but for --json.
    let mut monitor = if bar.is_some() || s.o.report_every.is_some() || waiting_for_yours || s.o.events {
        transports::iox::TruthMonitor::open(s.instance).ok()
    } else {
        None
    };
    // The first status line comes after at most FIRST_STATUS, then one every `report_every`: a
    // soak of a minute or less says how it goes before it ends.
    let mut next_status = s.o.report_every.map(|d| start + d.min(FIRST_STATUS));
    let mut joined = !waiting_for_yours;
    let mut events = Events::default();
    let mut next_wait_line = start + WAIT_LINE;
    if waiting_for_yours {
        eprintln!(
            "quadstep fly: started your controller (pid {}); waiting for it to join instance `{}` (the plant waits up \
             to {:.0} s)",
            ctrl.pid(),
            s.instance,
            CONTROLLER_CMD_STARTUP_MS as f64 / 1e3
        );
    }
    loop {
        if let Some(m) = monitor.as_mut() {
            let latest = m.latest();
            // Your controller may take minutes to start (a build): say what we wait for until
            // the first tick is on the truth stream.
            joined |= latest.is_some();
            if s.o.events {
                let hello = greetings.as_mut().and_then(|g| g.next_greeting());
                let tick = latest.map_or(0, |t| t.header.tick);
                let mut lines = events.greeted(hello.map(|h| h.pid), tick);
                // Our controller (or your command) that ended with exit 0 stopped as told: not lost.
                if !ctrl.status.is_some_and(|st| st.success()) {
                    lines.extend(events.lost(tick));
                }
                if let Some(t) = latest {
                    lines.extend(events.see(&t, Instant::now()));
                }
                {
                    for line in lines {
                        match &bar {
                            Some(b) => b.println(&line),
                            None => eprintln!("{line}"),
                        }
                    }
                }
            }
            if !joined && !ctrl.running() && plant.running() && seen.yours_quit_early.is_none() {
                // It will never join: stop the plant now rather than after its 600 s wait.
                let how = ctrl.status.map_or("ended".to_string(), |st| match st.code() {
                    Some(c) => format!("exit {c}"),
                    None => "killed by a signal".to_string(),
                });
                seen.yours_quit_early = Some(how);
                plant.signal(libc::SIGTERM);
            }
            if !joined && ctrl.running() && Instant::now() >= next_wait_line {
                next_wait_line += WAIT_LINE;
                eprintln!(
                    "quadstep fly: still waiting for your controller (pid {}) to join instance `{}`: {:.0} s so far, \
                     the plant waits up to {:.0} s",
                    ctrl.pid(),
                    s.instance,
                    start.elapsed().as_secs_f64(),
                    CONTROLLER_CMD_STARTUP_MS as f64 / 1e3
                );
            }
            if let (Some(b), Some(t)) = (&bar, latest) {
                b.set_position(t.header.tick + 1);
                b.set_message(format!("misses {}", t.deadline_misses));
            }
            if let (Some(due), Some(every)) = (next_status, s.o.report_every) {
                if Instant::now() >= due {
                    next_status = Some(due + every);
                    seen.status.push(status_line(start, latest, plant, ctrl));
                }
            }
        }
        plant.poll()?;
        ctrl.poll()?;
        if let (Some(_), false) = (runtime::signals::received(), seen.forwarded) {
            // Ask both to stop cleanly; they write what they recorded. (Checked before a refusal:
            // a Ctrl-C in a terminal also reaches both processes, which may end during start-up.)
            plant.signal(libc::SIGTERM);
            ctrl.signal(libc::SIGTERM);
            seen.forwarded = true;
        }
        if !plant.running() && !ctrl.running() {
            break;
        }
        // One side refused to start: do not let the other wait for it until its start-up timeout.
        if !seen.forwarded && start_refused(plant, ctrl, s.out) {
            break;
        }
        if start.elapsed().as_secs_f64() > s.timeout {
            plant.kill();
            ctrl.kill();
            seen.watchdog = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    drop(monitor);
    Ok(seen)
}

/// A progress bar of `ticks`, when asked for and stderr is a terminal.
fn progress_bar(asked: bool, ticks: u64) -> Option<indicatif::ProgressBar> {
    use std::io::IsTerminal;
    (asked && std::io::stderr().is_terminal()).then(|| {
        let b = indicatif::ProgressBar::new(ticks);
        if let Ok(style) = indicatif::ProgressStyle::with_template("{spinner} {bar:40} {pos}/{len} ticks {msg}") {
            b.set_style(style);
        }
        b
    })
}

/// The status line of now, printed to stdout.
fn status_line(start: Instant, latest: Option<common::wire::Truth>, plant: &Proc, ctrl: &Proc) -> StatusLine {
    let line = StatusLine {
        t_s: start.elapsed().as_secs_f64(),
        ticks: latest.map_or(0, |t| t.header.tick + 1),
        deadline_misses: latest.map_or(0, |t| t.deadline_misses),
        rss_plant_kib: plant.running().then(|| rss_kib(plant.pid())).flatten(),
        rss_ctrl_kib: ctrl.running().then(|| rss_kib(ctrl.pid())).flatten(),
    };
    let kib = |k: Option<u64>| k.map_or("-".to_string(), |k| k.to_string());
    println!(
        "[{:>7.0} s] ticks {:>10}  misses {:>6}  RSS plant {:>7} KiB  ctrl {:>7} KiB",
        line.t_s,
        line.ticks,
        line.deadline_misses,
        kib(line.rss_plant_kib),
        kib(line.rss_ctrl_kib)
    );
    line
}

/// The run as both processes left it: their result files read back, how each ended.
fn run_report(cfg: &Config, instance: String, out: &Path, plant: &mut Proc, ctrl: &mut Proc, seen: Seen) -> RunReport {
    let (p, p_err) = read_result::<PlantResult>(&out.join("plant.json"));
    let (c, c_err) = read_result::<CtrlResult>(&out.join("ctrl.json"));
    let ctrl_missing = c.is_none() && !ctrl.foreign;
    let processes = Processes { plant: plant.report(p.is_none(), p_err), ctrl: ctrl.report(ctrl_missing, c_err) };
    let (pw, cw) = (cfg.lockstep.plant_wait.name(), cfg.lockstep.ctrl_wait.name());
    let secs = p.as_ref().map(|p| p.loop_ns as f64 / 1e9);
    let per_s = |x: f64| secs.map(|s| if s > 0.0 { x / s } else { 0.0 });
    RunReport {
        controller: cfg.controller.kind.name(),
        pace: cfg.lockstep.pace.name(),
        wait: if pw == cw { pw.to_string() } else { format!("plant {pw}, ctrl {cw}") },
        instance,
        host: crate::doctor::host_profile(),
        ticks: p.as_ref().map(|p| p.ticks),
        rmse_x: p.as_ref().map(|p| p.metrics.rmse_x),
        rmse_z: p.as_ref().map(|p| p.metrics.rmse_z),
        on_time: p.as_ref().map(|p| p.on_time),
        deadline_misses: p.as_ref().map(|p| p.deadline_misses),
        stale_commands: p.as_ref().map(|p| p.stale_commands),
        latency_ns: Latencies {
            compute: c.as_ref().map(|c| c.compute),
            round_trip: p.as_ref().map(|p| p.round_trip),
            one_way: c.as_ref().map(|c| c.one_way),
            wake_lateness: p.as_ref().map(|p| p.wake_lateness),
            slack: p.as_ref().map(|p| p.slack),
        },
        realtime: RealtimeReport {
            pinned: and3(p.as_ref().map(|p| p.realtime.pinned), c.as_ref().map(|c| c.realtime.pinned)),
            sched_fifo: and3(p.as_ref().map(|p| p.realtime.sched_fifo), c.as_ref().map(|c| c.realtime.sched_fifo)),
            mlockall: and3(p.as_ref().map(|p| p.realtime.mlockall), c.as_ref().map(|c| c.realtime.mlockall)),
            plant: p.as_ref().map(|p| p.realtime.clone()),
            ctrl: c.as_ref().map(|c| c.realtime.clone()),
        },
        ticks_per_s: p.as_ref().and_then(|p| per_s(p.ticks as f64)),
        realtime_factor: p.as_ref().and_then(|p| per_s(p.ticks as f64 * cfg.sim.h)),
        plant: p,
        ctrl: c,
        plant_exit: plant.status.and_then(|s| s.code()),
        ctrl_exit: ctrl.status.and_then(|s| s.code()),
        processes,
        outputs: None,
        out: out.to_path_buf(),
        interrupted: seen.forwarded,
        controller_cmd: None,
        status: seen.status,
    }
}

/// Writes `report.json`, names the dead sides, then draws the outputs (slow, and never on the
/// tick path) and writes `report.json` again with what was drawn.
fn write_report(report: &mut RunReport, cfg: &Config) -> Result<()> {
    let out = report.out.clone();
    runtime::outcome::write_json(&out.join("report.json"), report)?;
    for d in report.dead_sides() {
        eprintln!("quadstep: {d}; report.json marks it and holds what the other side wrote");
    }
    let outputs = crate::outputs::write_run_outputs(&out, cfg);
    for f in &outputs.failed {
        eprintln!("quadstep: warning: {} not written: {}", f.what, f.reason);
    }
    report.outputs = Some(outputs);
    runtime::outcome::write_json(&out.join("report.json"), report)?;
    Ok(())
}

/// Launches both processes for one flight and returns the merged report of a run in which both
/// wrote their results; a run in which one died is an [`ExitError`] (exit code 3 when a signal
/// killed it) after `report.json` and the outputs of the other side are written (see [`launch`]).
pub fn fly(o: &FlyOptions) -> Result<FlyReport> {
    Ok(launch(o)?.complete()?)
}

/// [`fly`] with the config already resolved (see [`resolve_config`]).
pub fn fly_config(cfg: &Config, o: &RunOptions) -> Result<FlyReport> {
    Ok(launch_config(cfg, o)?.complete()?)
}

fn pct_row(name: &str, p: &Percentiles) -> String {
    let us = |v: u64| v as f64 / 1000.0;
    if p.count == 0 {
        return format!("  {name:<14} (not measured at this pace)\n");
    }
    format!(
        "  {name:<14} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>10.2} {:>8}\n",
        us(p.p50),
        us(p.p90),
        us(p.p99),
        us(p.p999),
        us(p.max),
        p.count
    )
}

fn pct_row_of(name: &str, p: &Option<Percentiles>, side: &ProcessReport, who: &str) -> String {
    match p {
        Some(p) => pct_row(name, p),
        None => format!("  {name:<14} (no results: {who} {})\n", side.state()),
    }
}

/// The human summary of a `fly` (a side that died is named, never given numbers).
pub fn summary_text(r: &RunReport) -> String {
    summary_text_of("fly", r)
}

/// [`summary_text`] headed by the command that flew it (`fly`, `soak`).
pub fn summary_text_of(command: &str, r: &RunReport) -> String {
    let controller = if r.controller_cmd.is_some() { "your controller" } else { r.controller };
    let mut s =
        format!("quadstep {command}: {controller} | pace {} | wait {} | instance {}\n", r.pace, r.wait, r.instance);
    s.push_str(&flight_line(r));
    s.push_str(&ticks_line(r));
    s.push_str(&miss_warning(r));
    match (&r.ctrl, &r.controller_cmd) {
        (None, Some(cmd)) => s.push_str(&format!(
            "controller: your command `{cmd}` (pid {}), {}; it writes no ctrl.json, so compute and one-way latencies \
             are its own to measure\n",
            r.processes.ctrl.pid,
            r.processes.ctrl.state()
        )),
        (None, None) => {
            s.push_str(&format!("ctrl: {}, no results (no compute or one-way latencies)\n", r.processes.ctrl.state()))
        }
        _ => {}
    }
    match (r.ticks_per_s, r.realtime_factor) {
        (Some(t), Some(f)) => {
            s.push_str(&format!("throughput: {t:.0} ticks/s, real-time factor {f:.2}\n"));
        }
        _ => s.push_str("throughput: unknown (the plant left no results)\n"),
    }
    s.push_str(&latency_table(r));
    s.push_str(&realtime_lines(r));
    let rss = |v: Option<Option<u64>>| match v {
        Some(k) => k.unwrap_or(0).to_string(),
        None => "-".to_string(),
    };
    s.push_str(&format!(
        "peak RSS: plant {} KiB, ctrl {} KiB\n",
        rss(r.plant.as_ref().map(|p| p.peak_rss_kib)),
        rss(r.ctrl.as_ref().map(|c| c.peak_rss_kib))
    ));
    s.push_str(&format!(
        "outputs: {}/{{report.json, config.toml, trace.csv, trace.mcap, *.hgrm, fig*.png|svg, latency_*.png|svg}}\n",
        r.out.display()
    ));
    if let Some(o) = &r.outputs {
        s.push_str(&outputs_lines(o));
    }
    s
}

/// "flight: …" with the plant's metrics, or why there are none.
fn flight_line(r: &RunReport) -> String {
    let Some(p) = &r.plant else {
        return format!(
            "plant: {}, no results (no flight metrics, no tick accounting, no trace)\n",
            r.processes.plant.state()
        );
    };
    let m = &p.metrics;
    format!(
        "flight: {} ticks, rmse_x {:.5} m, rmse_z {:.5} m, saturation share {:.4}, torque roughness {:.1} N·m/s, max |θ| {:.2}°{}\n",
        p.ticks,
        m.rmse_x,
        m.rmse_z,
        m.saturation_share,
        m.torque_roughness,
        m.max_abs_theta_deg,
        match m.diverged {
            Some(d) => format!(", DIVERGED ({d}) at tick {}", m.diverged_at_tick.unwrap_or(0)),
            None => String::new(),
        }
    )
}

/// A warning when more than 1 % of the ticks missed their deadline, with what the report knows
/// of why; empty otherwise.
pub fn miss_warning(r: &RunReport) -> String {
    let Some(p) = &r.plant else { return String::new() };
    if p.ticks == 0 || p.deadline_misses * 100 <= p.ticks {
        return String::new();
    }
    let mut why = Vec::new();
    for (side, g) in [("plant", &r.realtime.plant), ("controller", &r.realtime.ctrl)] {
        if let Some(g) = g {
            if !g.sched_fifo {
                why.push(format!("the {side} ran without SCHED_FIFO"));
            }
            if g.core.is_some() && !g.pinned {
                why.push(format!("the {side} was not pinned"));
            }
        }
    }
    if p.failsafe_entries > 0 {
        why.push(format!("failsafe was entered {} time(s): the controller was late or gone", p.failsafe_entries));
    }
    if why.is_empty() {
        why.push("nothing in the set-up explains it: this host's wake-ups (run `quadstep doctor`)".to_string());
    }
    format!(
        "WARNING: {} of {} ticks ({:.1} %) missed their deadline; {}\n",
        p.deadline_misses,
        p.ticks,
        p.deadline_misses as f64 * 100.0 / p.ticks as f64,
        why.join("; ")
    )
}

/// "exit 0", or "killed by a signal" when there is no exit code.
fn exit_words(code: Option<i32>) -> String {
    code.map_or("killed by a signal".to_string(), |c| format!("exit {c}"))
}

/// "ticks: …": the plant's tick accounting and how both ended.
fn ticks_line(r: &RunReport) -> String {
    let ctrl_end = match &r.ctrl {
        Some(c) => format!("{} ({})", c.ending, exit_words(r.ctrl_exit)),
        None if r.controller_cmd.is_some() => format!("your command, {}", r.processes.ctrl.state()),
        None => format!("{}, no results", r.processes.ctrl.state()),
    };
    match &r.plant {
        Some(p) => format!(
            "ticks: {} on time + {} missed = {}; stale commands {}; rejected {}\nending: plant: {} ({}); controller: {}\n",
            p.on_time,
            p.deadline_misses,
            p.on_time + p.deadline_misses,
            p.stale_commands,
            p.rejected,
            p.ending,
            exit_words(r.plant_exit),
            ctrl_end
        ),
        None => format!("ticks: unknown (the plant left no results)\nending: controller: {ctrl_end}\n"),
    }
}

/// The latency table, each row from the process that measured it.
fn latency_table(r: &RunReport) -> String {
    let (pp, cp) = (&r.processes.plant, &r.processes.ctrl);
    let l = &r.latency_ns;
    let mut s = String::from("latency [µs]         p50       p90       p99     p99.9        max    count\n");
    s.push_str(&pct_row_of("compute", &l.compute, cp, "ctrl"));
    s.push_str(&pct_row_of("round_trip", &l.round_trip, pp, "plant"));
    s.push_str(&pct_row_of("one_way", &l.one_way, cp, "ctrl"));
    s.push_str(&pct_row_of("wake_lateness", &l.wake_lateness, pp, "plant"));
    s.push_str(&pct_row_of("slack", &l.slack, pp, "plant"));
    s
}

/// "real-time plant: …" and "real-time ctrl: …".
fn realtime_lines(r: &RunReport) -> String {
    let g = |x: &Option<Granted>, side: &ProcessReport| match x {
        Some(x) => {
            let yes = |b: bool| if b { "granted" } else { "refused" };
            format!(
                "{}, SCHED_FIFO {}, mlockall {}, timer slack {}",
                match (x.core, x.pinned) {
                    (Some(c), true) => format!("pinned to core {c}"),
                    (Some(c), false) => format!("pinning to core {c} refused"),
                    (None, _) => "not pinned".to_string(),
                },
                yes(x.sched_fifo),
                yes(x.mlockall),
                yes(x.timer_slack)
            )
        }
        None => format!("unknown ({}, no results)", side.state()),
    };
    format!(
        "real-time plant:      {}\nreal-time controller: {}\n",
        g(&r.realtime.plant, &r.processes.plant),
        g(&r.realtime.ctrl, &r.processes.ctrl)
    )
}

/// The outputs skipped or failed, grouped by reason, and the stand-in MCAP when one was written.
fn outputs_lines(o: &RunOutputs) -> String {
    let mut s = String::new();
    for (label, list) in [("skipped", &o.skipped), ("failed", &o.failed)] {
        if !list.is_empty() {
            // One group per reason, in order: "fig5_x, fig6_z (needs the true flight: …)".
            let mut groups: Vec<(&str, Vec<&str>)> = Vec::new();
            for x in list {
                match groups.iter_mut().find(|(r, _)| *r == x.reason) {
                    Some((_, w)) => w.push(&x.what),
                    None => groups.push((&x.reason, vec![&x.what])),
                }
            }
            let items: Vec<String> = groups.iter().map(|(r, w)| format!("{} ({r})", w.join(", "))).collect();
            s.push_str(&format!("{label}: {}\n", items.join("; ")));
        }
    }
    if o.written.iter().any(|f| f == crate::outputs::CTRL_VIEW_MCAP) {
        s.push_str(&format!(
            "written instead: {} (the controller's /sample and /command; no /truth)\n",
            crate::outputs::CTRL_VIEW_MCAP
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    #[test]
    fn events_say_when_failsafe_is_entered_and_left_and_when_a_second_misses_over_1_percent() {
        let mut e = Events::default();
        let t0 = Instant::now();
        let truth = |tick, flags, misses| {
            let mut t = common::wire::Truth::default();
            t.header.tick = tick;
            t.header.flags = flags;
            t.deadline_misses = misses;
            t
        };
        assert!(e.see(&truth(0, 0, 0), t0).is_empty());
        let v = e.see(&truth(500, common::wire::FLAG_FAILSAFE, 20), t0 + Duration::from_millis(500));
        assert_eq!(v.len(), 1, "{v:?}");
        assert!(v[0].starts_with("event: tick 500: failsafe entered (20 deadline misses so far)"), "{v:?}");
        assert!(e.see(&truth(600, common::wire::FLAG_FAILSAFE, 30), t0 + Duration::from_millis(600)).is_empty());
        // One second after the window opened: 40 of 1000 ticks missed, and failsafe left.
        let v = e.see(&truth(1000, 0, 40), t0 + Duration::from_millis(1000));
        assert_eq!(v.len(), 2, "{v:?}");
        assert!(v[0].contains("failsafe left") && v[1].contains("40 of the last 1000 ticks missed"), "{v:?}");
        assert_eq!(e.greeted(Some(41), 0), ["event: tick 0: a controller joined (pid 41)"]);
        assert!(e.greeted(Some(41), 5).is_empty(), "the same greeting again says nothing");
        assert!(e.greeted(None, 6).is_empty());
        assert_eq!(e.greeted(Some(52), 900), ["event: tick 900: a new controller (pid 52) replaced the one of pid 41"]);
        // 10 of 1000 is 1 %: not more than 1 %, no line.
        assert!(e.see(&truth(2000, 0, 50), t0 + Duration::from_millis(2000)).is_empty());
    }

    #[test]
    fn events_say_when_the_plant_fell_behind_wall_time() {
        let mut e = Events::default();
        let t0 = Instant::now();
        let truth = |tick, flags| {
            let mut t = common::wire::Truth::default();
            t.header.tick = tick;
            t.header.flags = flags;
            t
        };
        assert!(e.see(&truth(0, 0), t0).is_empty());
        assert!(e.see(&truth(400, common::wire::FLAG_SKIPPED), t0 + Duration::from_millis(400)).is_empty());
        let v = e.see(&truth(1000, 0), t0 + Duration::from_millis(1000));
        assert_eq!(v, ["event: tick 1000: the plant fell behind wall time and skipped ticks (no sample for them)"]);
        assert!(e.see(&truth(2000, 0), t0 + Duration::from_millis(2000)).is_empty(), "once per window it was seen in");
    }

    #[test]
    fn events_say_when_a_controller_that_greeted_is_gone() {
        let mut e = Events::default();
        assert!(e.lost(3).is_empty(), "no controller yet, none lost");
        e.greeted(Some(std::process::id()), 0);
        assert!(e.lost(10).is_empty(), "this process lives");
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        child.wait().unwrap();
        e.greeted(Some(pid), 20);
        assert_eq!(e.lost(30), [format!("event: tick 30: the controller (pid {pid}) is gone")]);
        assert!(e.lost(31).is_empty(), "said once");
        assert_eq!(
            e.greeted(Some(std::process::id()), 40),
            [format!("event: tick 40: a controller joined (pid {})", std::process::id())]
        );
    }

    use super::*;

    /// The config as the launcher once built it: a second load with `sim.duration` as one more `--set`.
    fn loaded_twice(o: &FlyOptions, duration: impl Fn(&Config) -> f64) -> Config {
        let mut sets = o.sets.clone();
        let once = resolve_config(&FlyOptions { duration: None, ticks: None, ..o.clone() }).unwrap();
        sets.extend(o.controller.map(|k| format!("controller.kind={}", k.name())));
        sets.extend(o.pace.map(|p| format!("lockstep.pace={}", p.name())));
        if let Some(w) = o.wait {
            sets.push(format!("lockstep.plant_wait={}", w.name()));
            sets.push(format!("lockstep.ctrl_wait={}", w.name()));
        }
        sets.push(format!("sim.duration={:?}", duration(&once)));
        Config::load(None, &sets).unwrap()
    }

    #[test]
    fn the_config_is_resolved_once_and_as_a_set_of_the_duration_would_be() {
        for n in [2, 1500, 2000, 10_001, 86_400_001] {
            let o = FlyOptions { ticks: Some(n), sets: vec!["sim.h=0.0005".into()], ..Default::default() };
            let c = resolve_config(&o).unwrap();
            assert_eq!(c, loaded_twice(&o, |c| (n - 1) as f64 * c.sim.h), "{n}");
            assert_eq!(c.sim.ticks(), n);
        }
        for d in [0.999, 3.0, 1e-3, 86_400.0] {
            let o = FlyOptions { duration: Some(d), pace: Some(Pace::Free), ..Default::default() };
            assert_eq!(resolve_config(&o).unwrap(), loaded_twice(&o, |_| d), "{d}");
        }
        // The flags win over the `--set`s, as `--set`s given after them.
        let o = FlyOptions {
            sets: vec!["controller.kind=cpid".into(), "lockstep.pace=realtime".into()],
            controller: Some(ControllerKind::Ibc),
            pace: Some(Pace::Free),
            wait: Some(WaitStrategy::Spin),
            ..Default::default()
        };
        let c = resolve_config(&o).unwrap();
        assert_eq!((c.controller.kind, c.lockstep.pace), (ControllerKind::Ibc, Pace::Free));
        assert_eq!((c.lockstep.plant_wait, c.lockstep.ctrl_wait), (WaitStrategy::Spin, WaitStrategy::Spin));
    }

    #[test]
    fn a_bad_duration_or_tick_count_is_refused_by_type() {
        let err = |o: FlyOptions| resolve_config(&o).unwrap_err();
        let e = err(FlyOptions { duration: Some(1e6), ..Default::default() });
        let c = e.downcast_ref::<common::ConfigError>().unwrap().to_string();
        assert!(c.contains("`sim.duration`") && c.contains("[0.001, 86400]"), "{c}");
        // A flight of no step: refused (it would report all-zero metrics as a pass).
        for o in [
            FlyOptions { duration: Some(0.0), ..Default::default() },
            FlyOptions { ticks: Some(1), ..Default::default() },
        ] {
            let e = err(o).to_string();
            assert!(e.contains("one step"), "{e}");
        }
        let e = err(FlyOptions { duration: Some(f64::NAN), ..Default::default() });
        assert!(e.downcast_ref::<common::ConfigError>().unwrap().to_string().contains("`sim.duration`"));
        // More than 1e9 ticks of h = 1e-5 s.
        let e = err(FlyOptions {
            duration: Some(20_000.0),
            sets: vec!["sim.h=1e-5".into(), "lockstep.budget_us=5".into()],
            ..Default::default()
        });
        assert!(e.to_string().contains("at most 1e9 ticks"), "{e}");
        let e = err(FlyOptions { ticks: Some(0), ..Default::default() });
        assert_eq!(e.downcast_ref::<LaunchError>(), Some(&LaunchError::Ticks(0)));
        assert_eq!(e.to_string(), "--ticks 0: allowed range is 2 (one step) to 1e9");
        let e = err(FlyOptions { ticks: Some(5), duration: Some(1.0), ..Default::default() });
        assert_eq!(e.downcast_ref::<LaunchError>(), Some(&LaunchError::DurationAndTicks));
        // A bad config is reported before a bad flag, as the file is read first.
        let e = err(FlyOptions { ticks: Some(0), sets: vec!["plant.m=-1".into()], ..Default::default() });
        assert!(e.downcast_ref::<common::ConfigError>().is_some(), "{e}");
    }

    #[test]
    fn the_watchdog_is_the_one_asked_for_or_grows_with_the_flight() {
        let mut cfg = Config::default();
        assert_eq!(watchdog_timeout(&cfg, Some(3.0)), Ok(3.0));
        assert_eq!(watchdog_timeout(&cfg, Some(0.0)), Err(LaunchError::Timeout(0.0)));
        assert!(watchdog_timeout(&cfg, Some(f64::NAN)).is_err());
        let rt = watchdog_timeout(&cfg, None).unwrap();
        cfg.lockstep.pace = Pace::Free;
        let free = watchdog_timeout(&cfg, None).unwrap();
        assert!((rt - free - 1.5 * 10_001.0 * 0.001).abs() < 1e-9, "{rt} {free}");
        let w = |killed: &[&str]| {
            LaunchError::Watchdog { timeout_s: 12.4, killed: killed.iter().map(|s| s.to_string()).collect() }
                .to_string()
        };
        assert_eq!(w(&["plant", "ctrl"]), "watchdog: the run took longer than 12 s; both processes were killed");
        assert_eq!(
            w(&["ctrl"]),
            "watchdog: the run took longer than 12 s; the ctrl process was killed; report.json written"
        );
    }
}
