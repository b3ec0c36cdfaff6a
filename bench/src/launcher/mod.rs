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

mod child;
mod report;
mod summary;

pub use child::*;
pub use report::*;
pub use summary::*;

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
    /// The controller's name in the report when `controller_cmd` runs one of quadstep's own
    /// (`betaflight`: the flight stack's adapter); `None`: the config's `controller.kind`, or
    /// "your controller" for a command of yours.
    pub controller_name: Option<&'static str>,
    /// Print events as they happen on stderr (failsafe entered/left, bursts of misses).
    pub events: bool,
    /// Over Zenoh: the controller runs in this network namespace, the plant in the launcher's
    /// (the bench's stand-in for a companion computer on a second host).
    pub ctrl_netns: Option<CtrlNetns>,
}

/// A network namespace for the controller and the plant's address the controller reaches it at
/// (one end of a veth pair whose other end is in the namespace).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CtrlNetns {
    /// The namespace's file (`/run/netns/NAME`, as `ip netns add` makes it).
    pub path: PathBuf,
    /// The plant's address on the veth pair, which it listens on.
    pub plant_addr: std::net::Ipv4Addr,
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
            controller_name: self.controller_name,
            events: self.events,
            ctrl_netns: self.ctrl_netns.clone(),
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
    /// The controller's name in the report for a `controller_cmd` of quadstep's own ([`FlyOptions`]).
    pub controller_name: Option<&'static str>,
    /// Print events as they happen on stderr (failsafe entered/left, bursts of misses).
    pub events: bool,
    /// Over Zenoh: the controller's network namespace ([`FlyOptions::ctrl_netns`]).
    pub ctrl_netns: Option<CtrlNetns>,
}

/// The flags of each role for `transport`: over Zenoh the plant listens on a free loopback port the
/// launcher picked and the controller connects to it, both from the config file given, if any.
/// With `at`, the plant listens on that address instead (the controller in another namespace).
fn transport_flags(
    transport: &transports::Transport,
    at: Option<std::net::Ipv4Addr>,
) -> Result<(Vec<String>, Vec<String>)> {
    match transport {
        transports::Transport::Iceoryx2 => Ok((vec![], vec![])),
        transports::Transport::Zenoh(given) => {
            let addr = at.unwrap_or(std::net::Ipv4Addr::LOCALHOST);
            let port = std::net::TcpListener::bind((addr, 0))
                .and_then(|l| l.local_addr())
                .with_context(|| format!("picking a free port on {addr} for zenoh"))?
                .port();
            let ep = format!("tcp/{addr}:{port}");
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
    // Whole seconds, but a timeout under 10 s as given (0.001 s is not "0 s").
    let timeout = if timeout >= 10.0 { format!("{timeout:.0}") } else { format!("{timeout}") };
    if killed.len() == 2 {
        return format!("watchdog: the run took longer than {timeout} s; both processes were killed");
    }
    format!(
        "watchdog: the run took longer than {timeout} s; the {} process was killed; report.json written",
        killed.join(", ")
    )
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
    // A named controller (`betaflight`) names the folder, not the config's law it does not fly.
    let out = o.out.clone().unwrap_or_else(|| match o.controller_name {
        Some(name) => stamped_dir(name),
        None => default_out_dir(cfg.controller.kind),
    });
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
    // Everything that can be refused is, before the run folder is touched: a typo in a flag must
    // never cost the results of the run already in it.
    let instance = o.instance.clone().unwrap_or_else(transports::iox::fresh_instance);
    if !common::wire::valid_instance(&instance) {
        let why = runtime::link::TransportError::BadInstance(instance.clone());
        return Err(ExitError { code: runtime::outcome::EXIT_CONFIG, message: format!("--{why}") }.into());
    }
    if o.controller_cmd.is_none() && o.controller_name.is_none() && cfg.sim.vehicle == common::vehicle::Kind::Quad {
        // quadstep's own controller for the quad: a law it has no 6-DoF form of is refused here,
        // not by the controller in the handshake.
        ctrl_proc::quad::of_kind(cfg, cfg.controller.kind)?;
    }
    if let transports::Transport::Zenoh(z) = &o.transport {
        // The Zenoh config file both processes would read, refused here rather than by both.
        transports::check_zenoh_config(z.config_file.as_deref())?;
    }
    // Faults this transport cannot fly (a stall over Zenoh at real time), as the plant refuses them.
    transports::check_faults(cfg, &o.transport)?;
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
    if o.ctrl_netns.is_some() && (!o.transport.is_zenoh() || o.controller_cmd.is_some()) {
        return Err(ExitError {
            code: runtime::outcome::EXIT_CONFIG,
            message: "a controller in a network namespace of its own is quadstep's, over Zenoh".into(),
        }
        .into());
    }
    let (plant_flags, ctrl_flags) = transport_flags(&o.transport, o.ctrl_netns.as_ref().map(|n| n.plant_addr))?;
    if o.controller_cmd.is_some() && o.transport.is_zenoh() {
        return Err(ExitError {
            code: runtime::outcome::EXIT_CONFIG,
            message: "--controller-cmd: your controller joins over iceoryx2; drop --transport zenoh".into(),
        }
        .into());
    }
    let live = o.live.start("quadstep", &instance, cfg)?;
    let rt = &cfg.realtime;
    if o.events && rt.pin && rt.plant_core == rt.ctrl_core && o.controller_cmd.is_none() {
        // Allowed (a one-core host), but rarely meant: said, as `quadstep doctor` says it.
        eprintln!(
            "quadstep: both loops are pinned to core {} (realtime.plant_core = realtime.ctrl_core): they take \
             turns on one core, each waiting while the other runs; give each a core of its own",
            rt.plant_core
        );
    }
    let cfg_path = prepare_run_folder(&out, cfg)?;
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
        None => Proc::spawn("ctrl", &instance, &cfg_path, &out, &ctrl_flags, o.ctrl_netns.as_ref().map(|n| &*n.path))?,
    };
    let mut plant = match Proc::spawn("plant", &instance, &cfg_path, &out, &plant_flags, None) {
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
    if let Some(name) = o.controller_name {
        report.controller = name;
        report.controller_named = true;
    }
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
        crate::say!(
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
                            None => crate::say!("{line}"),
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
                crate::say!(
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
    crate::tell!(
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
        controller_named: false,
        vehicle: cfg.sim.vehicle.name(),
        pace: cfg.lockstep.pace.name(),
        wait: if pw == cw { pw.to_string() } else { format!("plant {pw}, ctrl {cw}") },
        instance,
        host: crate::doctor::host_profile(),
        ticks: p.as_ref().map(|p| p.ticks),
        rmse_x: p.as_ref().map(|p| p.metrics.rmse_x),
        rmse_y: p.as_ref().and_then(|p| p.metrics.rmse_y),
        rmse_z: p.as_ref().map(|p| p.metrics.rmse_z),
        on_time: p.as_ref().map(|p| p.on_time),
        deadline_misses: p.as_ref().map(|p| p.deadline_misses),
        stale_commands: p.as_ref().map(|p| p.stale_commands),
        flight_stack_ns: std::fs::read_to_string(out.join("betaflight.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .and_then(|v| serde_json::from_value(v.get("flight_stack_ns")?.clone()).ok()),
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
        crate::say!("quadstep: {d}; report.json marks it and holds what the other side wrote");
    }
    let outputs = crate::outputs::write_run_outputs(&out, cfg);
    for f in &outputs.failed {
        crate::say!("quadstep: warning: {} not written: {}", f.what, f.reason);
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
