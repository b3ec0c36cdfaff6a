//! The launcher behind `quadstep fly`: resolves the config, starts the plant
//! and the controller as two processes (re-executing this binary in its
//! `plant` and `ctrl` roles, which call the same library entry points as the
//! `plant-proc` and `ctrl-proc` binaries), waits for both under a watchdog,
//! and merges what both wrote into one report.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use common::config::{Config, ControllerKind, Pace, WaitStrategy};
use common::rt::{Granted, Percentiles};
use common::run::{CtrlResult, PlantResult};
use serde::Serialize;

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

/// The latency histograms of a run, percentiles in ns.
#[derive(Debug, Clone, Serialize)]
pub struct Latencies {
    /// Controller: sample received → command published.
    pub compute: Percentiles,
    /// Plant: sample published → command received.
    pub round_trip: Percentiles,
    /// Controller: sample stamp → receipt.
    pub one_way: Percentiles,
    /// Plant: wake − t_k (real-time pace).
    pub wake_lateness: Percentiles,
    /// Plant: deadline − command arrival (real-time pace).
    pub slack: Percentiles,
}

/// The real-time set-up of both processes.
#[derive(Debug, Clone, Serialize)]
pub struct RealtimeReport {
    /// Both processes pinned.
    pub pinned: bool,
    /// Both granted SCHED_FIFO.
    pub sched_fifo: bool,
    /// Both granted mlockall.
    pub mlockall: bool,
    /// The plant's steps.
    pub plant: Granted,
    /// The controller's steps.
    pub ctrl: Granted,
}

/// `report.json`: one run of both processes.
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

/// Resolves the config of a `fly`: file, `--set`s, then the flags.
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
    let base = Config::load(o.config.as_deref(), &sets)?;
    let mut extra = Vec::new();
    match (o.duration, o.ticks) {
        (Some(_), Some(_)) => bail!("give either --duration or --ticks, not both"),
        (Some(d), None) => extra.push(format!("sim.duration={d:?}")),
        (None, Some(n)) => {
            if !(1..=1_000_000_000).contains(&n) {
                bail!("--ticks {n}: allowed range is 1 to 1e9");
            }
            extra.push(format!("sim.duration={:?}", (n - 1) as f64 * base.sim.h));
        }
        (None, None) => {}
    }
    if extra.is_empty() {
        return Ok(base);
    }
    sets.extend(extra);
    Ok(Config::load(o.config.as_deref(), &sets)?)
}

/// `runs/<UTC timestamp>-<controller>`.
pub fn default_out_dir(kind: ControllerKind) -> PathBuf {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    PathBuf::from(format!(
        "runs/{y:04}{m:02}{d:02}-{:02}{:02}{:02}-{}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60,
        kind.name()
    ))
}

fn spawn_role(role: &str, instance: &str, config: &Path, out: &Path) -> Result<Child> {
    let exe = std::env::current_exe().context("locating the quadstep binary")?;
    Command::new(exe)
        .arg(role)
        .args(["--instance", instance])
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(out)
        .spawn()
        .with_context(|| format!("starting the {role} process"))
}

fn kill(child: &mut Child) {
    let _ = child.kill();
    let _ = child.wait();
}

/// Launches both processes for one flight and returns the merged report.
pub fn fly(o: &FlyOptions) -> Result<FlyReport> {
    let cfg = resolve_config(o)?;
    let kind = cfg.controller.kind;
    let out = o.out.clone().unwrap_or_else(|| default_out_dir(kind));
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let cfg_path = out.join("config.toml");
    std::fs::write(&cfg_path, cfg.to_toml()).with_context(|| format!("writing {}", cfg_path.display()))?;
    for f in ["plant.json", "ctrl.json"] {
        let _ = std::fs::remove_file(out.join(f));
    }
    let instance = o.instance.clone().unwrap_or_else(common::transport::fresh_instance);
    let ticks = cfg.sim.ticks();
    let realtime = cfg.lockstep.pace == Pace::Realtime;
    let timeout = o.timeout_s.unwrap_or_else(|| {
        let flight = if realtime { ticks as f64 * cfg.sim.h } else { 0.0 };
        60.0 + flight * 1.5 + ticks as f64 / 5_000.0 + cfg.lockstep.startup_timeout_ms as f64 / 1000.0
    });
    if !(timeout.is_finite() && timeout > 0.0) {
        bail!("--timeout {timeout}: must be a positive number of seconds");
    }
    common::signals::install();
    let mut ctrl = spawn_role("ctrl", &instance, &cfg_path, &out)?;
    let mut plant = match spawn_role("plant", &instance, &cfg_path, &out) {
        Ok(p) => p,
        Err(e) => {
            kill(&mut ctrl);
            return Err(e);
        }
    };
    let start = Instant::now();
    let (mut ps, mut cs): (Option<ExitStatus>, Option<ExitStatus>) = (None, None);
    let mut forwarded = false;
    use std::io::IsTerminal;
    let bar = (o.progress && std::io::stderr().is_terminal()).then(|| {
        let b = indicatif::ProgressBar::new(ticks);
        if let Ok(style) = indicatif::ProgressStyle::with_template("{spinner} {bar:40} {pos}/{len} ticks {msg}") {
            b.set_style(style);
        }
        b
    });
    // The monitor is a third iceoryx2 node reading the truth stream; it never touches the loop.
    let mut monitor = if bar.is_some() || o.report_every.is_some() {
        common::transport::TruthMonitor::open(&instance).ok()
    } else {
        None
    };
    let mut status: Vec<StatusLine> = Vec::new();
    let mut next_status = o.report_every.map(|d| start + d);
    while ps.is_none() || cs.is_none() {
        if let Some(m) = monitor.as_mut() {
            let latest = m.latest();
            if let (Some(b), Some(t)) = (&bar, latest) {
                b.set_position(t.header.tick + 1);
                b.set_message(format!("misses {}", t.deadline_misses));
            }
            if let (Some(due), Some(every)) = (next_status, o.report_every) {
                if Instant::now() >= due {
                    next_status = Some(due + every);
                    let line = StatusLine {
                        t_s: start.elapsed().as_secs_f64(),
                        ticks: latest.map_or(0, |t| t.header.tick + 1),
                        deadline_misses: latest.map_or(0, |t| t.deadline_misses),
                        rss_plant_kib: rss_kib(plant.id()),
                        rss_ctrl_kib: rss_kib(ctrl.id()),
                    };
                    println!(
                        "[{:>7.0} s] ticks {:>10}  misses {:>6}  RSS plant {:>7} KiB  ctrl {:>7} KiB",
                        line.t_s,
                        line.ticks,
                        line.deadline_misses,
                        line.rss_plant_kib.unwrap_or(0),
                        line.rss_ctrl_kib.unwrap_or(0)
                    );
                    status.push(line);
                }
            }
        }
        if ps.is_none() {
            ps = plant.try_wait()?;
        }
        if cs.is_none() {
            cs = ctrl.try_wait()?;
        }
        if let (Some(_), false) = (common::signals::received(), forwarded) {
            // Ask both to stop cleanly; they write what they recorded.
            for c in [&plant, &ctrl] {
                // SAFETY: sending SIGTERM to our own child's pid.
                unsafe { libc::kill(c.id() as libc::pid_t, libc::SIGTERM) };
            }
            forwarded = true;
        }
        if start.elapsed().as_secs_f64() > timeout {
            kill(&mut plant);
            kill(&mut ctrl);
            bail!("watchdog: the run took longer than {timeout:.0} s; both processes were killed");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let (ps, cs) = (ps.map(|s| s.code()).unwrap_or(None), cs.map(|s| s.code()).unwrap_or(None));
    let read = |name: &str| -> Result<String> {
        std::fs::read_to_string(out.join(name)).with_context(|| {
            format!("reading {name} from {} (plant exit {ps:?}, controller exit {cs:?})", out.display())
        })
    };
    let p: PlantResult = serde_json::from_str(&read("plant.json")?)?;
    let c: CtrlResult = serde_json::from_str(&read("ctrl.json")?)?;
    let (pw, cw) = (cfg.lockstep.plant_wait.name(), cfg.lockstep.ctrl_wait.name());
    let secs = p.loop_ns as f64 / 1e9;
    let report = FlyReport {
        controller: kind.name(),
        pace: cfg.lockstep.pace.name(),
        wait: if pw == cw { pw.to_string() } else { format!("plant {pw}, ctrl {cw}") },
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
        ticks_per_s: if secs > 0.0 { p.ticks as f64 / secs } else { 0.0 },
        realtime_factor: if secs > 0.0 { p.ticks as f64 * cfg.sim.h / secs } else { 0.0 },
        plant: p,
        ctrl: c,
        plant_exit: ps,
        ctrl_exit: cs,
        out: out.clone(),
        interrupted: forwarded,
        status,
    };
    common::run::write_json(&out.join("report.json"), &report)?;
    // After the report is safe on disk: MCAP and plots (slow, and never on the tick path).
    if let Err(e) = crate::outputs::write_run_outputs(&out, &cfg) {
        eprintln!("quadstep: warning: trace.mcap/plots not written: {e:#}");
    }
    Ok(report)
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

/// The human summary of a `fly`.
pub fn summary_text(r: &FlyReport) -> String {
    let m = &r.plant.metrics;
    let mut s =
        format!("quadstep fly: {} | pace {} | wait {} | instance {}\n", r.controller, r.pace, r.wait, r.instance);
    s.push_str(&format!(
        "flight: {} ticks, rmse_x {:.5} m, rmse_z {:.5} m, saturation share {:.4}, torque roughness {:.1} N·m/s, max |θ| {:.2}°{}\n",
        r.ticks,
        r.rmse_x,
        r.rmse_z,
        m.saturation_share,
        m.torque_roughness,
        m.max_abs_theta_deg,
        match m.diverged {
            Some(d) => format!(", DIVERGED ({d:?}) at tick {}", m.diverged_at_tick.unwrap_or(0)),
            None => String::new(),
        }
    ));
    s.push_str(&format!(
        "ticks: {} on time + {} missed = {}; stale commands {}; rejected {:?}; ending plant {:?} (exit {:?}), ctrl {:?} (exit {:?})\n",
        r.on_time,
        r.deadline_misses,
        r.on_time + r.deadline_misses,
        r.stale_commands,
        r.plant.rejected,
        r.plant.ending,
        r.plant_exit,
        r.ctrl.ending,
        r.ctrl_exit
    ));
    s.push_str(&format!("throughput: {:.0} ticks/s, real-time factor {:.2}\n", r.ticks_per_s, r.realtime_factor));
    s.push_str("latency [µs]         p50       p90       p99     p99.9        max    count\n");
    let l = &r.latency_ns;
    s.push_str(&pct_row("compute", &l.compute));
    s.push_str(&pct_row("round_trip", &l.round_trip));
    s.push_str(&pct_row("one_way", &l.one_way));
    s.push_str(&pct_row("wake_lateness", &l.wake_lateness));
    s.push_str(&pct_row("slack", &l.slack));
    let g = |x: &Granted| {
        format!(
            "core {} pinned {}, SCHED_FIFO {}, mlockall {}, timer slack {}",
            x.core.map_or("-".to_string(), |c| c.to_string()),
            x.pinned,
            x.sched_fifo,
            x.mlockall,
            x.timer_slack
        )
    };
    s.push_str(&format!("real-time plant: {}\n", g(&r.realtime.plant)));
    s.push_str(&format!("real-time ctrl:  {}\n", g(&r.realtime.ctrl)));
    s.push_str(&format!(
        "peak RSS: plant {} KiB, ctrl {} KiB\n",
        r.plant.peak_rss_kib.unwrap_or(0),
        r.ctrl.peak_rss_kib.unwrap_or(0)
    ));
    s.push_str(&format!(
        "outputs: {}/{{report.json, config.toml, trace.csv, trace.mcap, *.hgrm, fig*.png|svg, latency_*.png|svg}}\n",
        r.out.display()
    ));
    s
}
