//! `quadstep betaflight`: the adapter as a controller process.

use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicU16, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::wire::QuadState;
use runtime::outcome::{EXIT_CONFIG, EXIT_OTHER};
use serde::Serialize;

use crate::adapter::{
    feeder, idle_sticks, receiver, BetaflightLaw, Counters, Events, LawOptions, LawReport, Link, SetpointRow,
    SWITCH_OFF, SWITCH_ON,
};
use crate::position::{PositionLoop, StickMap};
use crate::sitl::{Sitl, SitlError, SitlLock, BOX_FAILSAFE, FDM_PORT, MSP_STATUS, RC_PORT, SERVO_PORT};

/// The Betaflight set-up the adapter loads over the non-interactive CLI at every boot.
pub const BETAFLIGHT_CLI: &str = include_str!("../betaflight.cli");

/// How long a tick waits for Betaflight's motor packet before it keeps the last motors.
pub const REPLY_WAIT: Duration = Duration::from_millis(5);

/// How long Betaflight has to arm after a boot (its boot grace time is 5 s).
pub const ARM_LIMIT: Duration = Duration::from_secs(15);

/// Boots before the adapter gives up arming.
pub const BOOTS: u32 = 3;

/// Feeds a level quad at rest and idle sticks until Betaflight's arming-disable flags clear, raises
/// the arming switch and waits until it says armed, for [`ARM_LIMIT`]; the last flags if it did not.
fn arm_it(msp: &mut crate::sitl::Msp, udp: &UdpSocket, level: &[u8], arm: &AtomicU16) -> Result<(), u32> {
    let to = SocketAddr::from(([127, 0, 0, 1], FDM_PORT));
    let t0 = Instant::now();
    let (mut last_status, mut flags) = (Instant::now() - Duration::from_secs(1), u32::MAX);
    let mut tick = 0u64;
    while t0.elapsed() < ARM_LIMIT {
        let _ = udp.send_to(level, to);
        let mut buf = [0u8; 64];
        // SAFETY: a valid descriptor and a buffer of its length (drains the answers, never blocks).
        while unsafe {
            libc::recv(std::os::fd::AsRawFd::as_raw_fd(udp), buf.as_mut_ptr().cast(), 64, libc::MSG_DONTWAIT)
        } > 0
        {}
        if tick.is_multiple_of(20) {
            idle_sticks(msp);
        }
        if last_status.elapsed() >= Duration::from_millis(100) {
            last_status = Instant::now();
            if let Ok(p) = msp.request(MSP_STATUS, &[], Duration::from_millis(300)) {
                if let Some(s) = esc_bridge::msp::parse_status(&p) {
                    if s.armed {
                        return Ok(());
                    }
                    flags = s.arming_disable_flags.unwrap_or(u32::MAX);
                    if flags == 0 {
                        arm.store(SWITCH_ON, Ordering::Release);
                    }
                }
            }
        }
        tick += 1;
        std::thread::sleep(Duration::from_millis(1));
    }
    Err(flags)
}

/// Arguments of `quadstep betaflight`.
#[derive(Debug, Clone, clap::Args)]
pub struct BetaflightArgs {
    /// iceoryx2 instance shared with the plant.
    #[arg(long, value_parser = common::wire::parse_instance)]
    pub instance: String,
    /// `--config FILE`, `--set KEY=VALUE`.
    #[command(flatten)]
    pub cfg: common::config::ConfigArgs,
    /// Folder for ctrl.json, betaflight.json and the SITL's folder `betaflight/` (its log, its
    /// eeprom.bin).
    #[arg(long)]
    pub out: PathBuf,
    /// The Betaflight 4.6.0 SITL binary (default: $QUADSTEP_SITL, else `.ci/betaflight-sitl`'s
    /// cache beside this binary, target/betaflight-sitl/betaflight_4.6.0_SITL).
    #[arg(long)]
    pub sitl: Option<PathBuf>,
    /// Betaflight CLI lines to load instead of the built-in set-up (flight-stack/betaflight.cli).
    #[arg(long, value_name = "FILE")]
    pub bf_config: Option<PathBuf>,
    /// Loses the receiver's link this many seconds into the flight (its failsafe flag, the
    /// FAILSAFE switch on AUX4): Betaflight's own failsafe then runs.
    #[arg(long, value_name = "SECONDS")]
    pub rc_lost_at: Option<f64>,
    /// How long to wait for another run's SITL to end (the firmware's ports are fixed: one SITL
    /// at a time per host) before giving up, naming it.
    #[arg(long, value_name = "SECONDS", default_value_t = 60.0)]
    pub lock_wait: f64,
}

/// What `betaflight.json` holds.
#[derive(Debug, Clone, Serialize)]
pub struct BetaflightReport {
    /// The SITL binary flown.
    pub sitl: String,
    /// Seconds from the firmware's first MSP answer (and its set-up) to armed.
    pub armed_after_s: f64,
    /// State packets sent in the flight.
    pub states: u64,
    /// Motor packets answering a state packet within the wait.
    pub replies: u64,
    /// State packets left unanswered within the wait (the last motors kept).
    pub no_reply: u64,
    /// Motor packets that came after their wait.
    pub late: u64,
    /// Stick frames (MSP_SET_RAW_RC) the position loop wrote in flight (whole, or begun with the
    /// rest sent next); the MSP_STATUS requests are not among them.
    pub stick_frames_sent: u64,
    /// Stick frames the line could not take at once (dropped).
    pub stick_frames_dropped: u64,
    /// Stick frames the line took only in part at first, finished before any other frame.
    pub stick_frames_partial: u64,
    /// Stick frames not sent while the last one was unanswered (the next carried newer sticks).
    pub stick_frames_superseded: u64,
    /// RC packets the receiver sent.
    pub rc_packets: u64,
    /// Whether the SITL was still running when the flight ended.
    pub sitl_alive_at_end: bool,
    /// Seconds into the flight at which the SITL's process was found gone, if it was: the
    /// adapter then answered every sample with NaN (refused by the plant, which entered its
    /// failsafe and flew on in it to the end), and exits 3.
    pub sitl_died_after_s: Option<f64>,
    /// The firmware's CPU share over the flight (CPU seconds of its process over wall seconds,
    /// every thread: its 8 kHz loop, its UDP and TCP threads), if it lived to the end.
    pub sitl_cpu_share: Option<f64>,
    /// The flight stack's latency: the plant's Sample published → Betaflight's motor packet
    /// received by the adapter, over the ticks answered within the wait (ns, as report.json's
    /// `latency_ns`; `flight_stack.hgrm`).
    pub flight_stack_ns: runtime::histogram::Percentiles,
    /// MSP_STATUS answers read in flight (asked at 2 Hz).
    pub status_answers: u64,
    /// Betaflight's PID loop period as those answers said it (its `cycleTime`, µs): the smallest,
    /// the largest and the last; absent without an answer. 125 µs is its 8 kHz.
    pub pid_cycle_us: Option<CycleTimes>,
    /// The flight's events, seconds into it: what the adapter did and what Betaflight said.
    pub events: EventTimes,
    /// Whether Betaflight said it was armed when the plant's flight ended (MSP_STATUS asked then,
    /// before the adapter disarms it); `None` if it did not answer.
    pub armed_when_flight_ended: Option<bool>,
}

/// Betaflight's PID loop period over the flight (µs).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct CycleTimes {
    /// The smallest said.
    pub min: u64,
    /// The largest said.
    pub max: u64,
    /// The last said.
    pub last: u64,
}

/// When each event of [`Events`] happened (s into the flight), if it did.
#[derive(Debug, Clone, Copy, Serialize, Default)]
pub struct EventTimes {
    /// The landing began: the reference on the ground, the quad down on it, the throttle low.
    pub touchdown_s: Option<f64>,
    /// The adapter turned the arming switch off, 0.5 s after the touchdown.
    pub disarm_switched_s: Option<f64>,
    /// The receiver's link was lost (`--rc-lost-at`).
    pub rc_lost_s: Option<f64>,
    /// Betaflight first said its failsafe runs.
    pub betaflight_failsafe_s: Option<f64>,
    /// Betaflight first said it is disarmed, in flight.
    pub betaflight_disarmed_s: Option<f64>,
}

/// Why the adapter stopped before or after its flight.
#[derive(Debug, thiserror::Error)]
pub enum FlightStackError {
    /// The config is refused.
    #[error(transparent)]
    Config(#[from] common::ConfigError),
    /// The SITL could not be used.
    #[error(transparent)]
    Sitl(#[from] SitlError),
    /// Betaflight did not arm.
    #[error("Betaflight did not arm within {secs} s (arming-disable flags 0x{flags:08x}, see Betaflight's runtime_config.h; its log: {log})")]
    NotArmed {
        /// Seconds waited.
        secs: f64,
        /// The last arming-disable flags.
        flags: u32,
        /// The SITL's log.
        log: String,
    },
    /// The controller loop failed to start.
    #[error(transparent)]
    Run(#[from] ctrl_proc::process::CtrlError),
    /// Writing the outputs failed.
    #[error("writing the outputs in {dir}: {source}")]
    Outputs {
        /// The folder.
        dir: PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

impl FlightStackError {
    /// 2 for a refused config (quadstep's, or a line of Betaflight's set-up file), else 1.
    pub fn exit_code(&self) -> u8 {
        match self {
            Self::Config(_) | Self::Sitl(SitlError::CliRefused { .. }) => EXIT_CONFIG,
            _ => EXIT_OTHER,
        }
    }
}

/// The default SITL binary.
pub fn default_sitl() -> PathBuf {
    if let Some(p) = std::env::var_os("QUADSTEP_SITL") {
        return PathBuf::from(p);
    }
    let exe = std::env::current_exe().unwrap_or_default();
    let target = exe.parent().and_then(|d| d.parent()).map(PathBuf::from).unwrap_or_default();
    target.join("betaflight-sitl/betaflight_4.6.0_SITL")
}

/// Runs the adapter; the exit code is the controller loop's ending's (0 when the plant ended the
/// flight), 1 or 2 for a failure before it.
pub fn main(a: BetaflightArgs) -> ExitCode {
    runtime::signals::install();
    match fly(&a) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("quadstep betaflight: {}", runtime::outcome::error_chain(&e));
            ExitCode::from(e.exit_code())
        }
    }
}

fn fly(a: &BetaflightArgs) -> Result<u8, FlightStackError> {
    let mut cfg = a.cfg.load()?;
    // The adapter sleeps on the sample's event between ticks: the firmware beside it needs the
    // core (its 8 kHz loop runs at the normal policy).
    cfg.lockstep.ctrl_wait = common::config::WaitStrategy::Block;
    // What the firmware can fly: the quad X (its mixer's), at real time (its clock is the wall clock).
    let refuse =
        |field: &str, message: &str| common::ConfigError::Field { field: field.into(), message: message.into() };
    if cfg.sim.vehicle != common::vehicle::Kind::Quad {
        return Err(refuse("sim.vehicle", "Betaflight flies the quad: set sim.vehicle = \"quad\"").into());
    }
    if cfg.quad.layout != common::quad::Layout::X {
        return Err(refuse("quad.layout", "Betaflight's mixer here is quad X: set quad.layout = \"x\"").into());
    }
    if cfg.lockstep.pace != common::config::Pace::Realtime {
        return Err(
            refuse("lockstep.pace", "Betaflight runs on the wall clock: set lockstep.pace = \"realtime\"").into()
        );
    }
    if let Some(t) = a.rc_lost_at {
        if !(t.is_finite() && t >= 0.0 && t < cfg.sim.duration) {
            return Err(refuse(
                "--rc-lost-at",
                &format!("must be a time in the flight, in [0, {}) s (sim.duration), got {t}", cfg.sim.duration),
            )
            .into());
        }
    }
    if !(a.lock_wait.is_finite() && a.lock_wait > 0.0 && a.lock_wait <= 86_400.0) {
        return Err(refuse("--lock-wait", &format!("must be in (0, 86400] s, got {}", a.lock_wait)).into());
    }
    runtime::outcome::write_config_once(&a.out, &cfg)
        .map_err(|source| FlightStackError::Outputs { dir: a.out.clone(), source })?;
    let script = match &a.bf_config {
        Some(p) => std::fs::read_to_string(p)
            .map_err(|source| SitlError::Io { what: format!("reading {}", p.display()), source })?,
        None => BETAFLIGHT_CLI.to_string(),
    };
    let binary = a.sitl.clone().unwrap_or_else(default_sitl);
    let place = placement(&cfg.realtime);
    let _lock = SitlLock::take(Duration::from_secs_f64(a.lock_wait))?;
    let local = |port: u16| SocketAddr::from(([127, 0, 0, 1], port));
    let io = |what: &str| {
        let what = what.to_string();
        move |source| SitlError::Io { what, source }
    };
    let udp = UdpSocket::bind(local(SERVO_PORT)).map_err(io("binding the motor port 9002"))?;
    udp.set_read_timeout(Some(REPLY_WAIT)).map_err(io("motor port: read time-out"))?;
    let arm = Arc::new(AtomicU16::new(SWITCH_OFF));
    let failsafe_switch = Arc::new(AtomicU16::new(SWITCH_OFF));
    // On the ground, level, at rest, until armed (the plant's quad does not exist yet).
    let ground = QuadState::default();
    let level = crate::frames::fdm_packet(&ground, cfg.quad.g);
    // A boot that does not arm in time (seen once under load: its boot grace flag never cleared) is
    // booted again, up to three boots.
    let mut attempt = 0;
    let (sitl, msp, t0, rc, stop_rc) = loop {
        attempt += 1;
        let (sitl, mut msp) = Sitl::boot(&binary, &a.out.join("betaflight"), Duration::from_secs(10), 3, place)?;
        msp.cli(&script, Duration::from_secs(5), &a.out.join("betaflight/cli-reply.txt"))?;
        // The receiver starts once the firmware answers MSP: its first RC packet switches the
        // firmware's receiver to the RC port, and one that came before its receiver was set up
        // is undone by that set-up (the firmware then never sees the arming switch).
        arm.store(SWITCH_OFF, Ordering::Release);
        let stop_rc = Arc::new(AtomicBool::new(false));
        let rc = receiver(
            udp.try_clone().map_err(io("RC socket"))?,
            local(RC_PORT),
            arm.clone(),
            failsafe_switch.clone(),
            stop_rc.clone(),
        );
        let t0 = Instant::now();
        let flags = match arm_it(&mut msp, &udp, &level, &arm) {
            Ok(()) => break (sitl, msp, t0, rc, stop_rc),
            Err(flags) => flags,
        };
        stop_rc.store(true, Ordering::Release);
        let _ = rc.join();
        if attempt < BOOTS {
            eprintln!(
                "quadstep betaflight: Betaflight did not arm within {} s (arming-disable flags 0x{flags:08x}); booting it again",
                ARM_LIMIT.as_secs()
            );
        } else {
            return Err(FlightStackError::NotArmed {
                secs: ARM_LIMIT.as_secs_f64(),
                flags,
                log: sitl.log().display().to_string(),
            });
        }
    };
    let armed_after_s = t0.elapsed().as_secs_f64();
    let mut msp = msp;
    let failsafe_bit = msp.mode_bit(BOX_FAILSAFE, Duration::from_secs(2))?;
    let mut msp_after = msp.try_clone()?;
    eprintln!(
        "quadstep betaflight: Betaflight armed after {armed_after_s:.1} s; waiting for the plant on instance `{}`",
        a.instance
    );
    let started = Arc::new(AtomicBool::new(false));
    let (dead, end) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicBool::new(false)));
    let watch = watcher(sitl, dead.clone(), end.clone(), started.clone());
    let feed =
        feeder(udp.try_clone().map_err(io("feeder socket"))?, local(FDM_PORT), ground, cfg.quad.g, started.clone());
    let counters = Arc::new(Counters::default());
    let link = Link { udp, fdm_to: local(FDM_PORT) };
    let opts =
        ctrl_proc::ServeOptions { instance: a.instance.clone(), config: cfg.clone(), transport: Default::default() };
    let events = Arc::new(Events::default());
    let shared = crate::adapter::Shared {
        started: started.clone(),
        counters: counters.clone(),
        dead: dead.clone(),
        arm: arm.clone(),
        failsafe_switch: failsafe_switch.clone(),
        events: events.clone(),
    };
    let (tx, rx) = std::sync::mpsc::sync_channel::<LawReport>(1);
    let (h, rc_lost_at) = (cfg.sim.h, a.rc_lost_at);
    let run = ctrl_proc::serve_quad(&opts, move |_vehicle, flown| {
        let position = PositionLoop::new(flown.quad, flown.position_loop.clone(), StickMap::default());
        let law_opts = LawOptions {
            ticks: flown.sim.ticks(),
            rc_lost_at: rc_lost_at.map(|t| (t / h).round() as u64),
            failsafe_bit,
            report: tx,
        };
        // Invariant: the plant checked its quad's geometry before it described it.
        let law = BetaflightLaw::new(link, msp, position, flown.quad, flown.sim.h, shared, law_opts)
            .expect("the plant's quad passed its checks");
        Box::new(law)
    });
    started.store(true, Ordering::Release);
    let _ = feed.join();
    // What Betaflight says at the flight's end (armed or not: after a landing it must not be).
    let armed_when_flight_ended = if dead.load(Ordering::Acquire) {
        None
    } else {
        msp_after
            .request(MSP_STATUS, &[], Duration::from_millis(500))
            .ok()
            .and_then(|p| esc_bridge::msp::parse_status(&p))
            .map(|s| s.armed)
    };
    let law = rx.try_recv().ok();
    // Disarm through the receiver, as a pilot would, then stop the firmware.
    arm.store(SWITCH_OFF, Ordering::Release);
    failsafe_switch.store(SWITCH_OFF, Ordering::Release);
    std::thread::sleep(Duration::from_millis(200));
    stop_rc.store(true, Ordering::Release);
    let rc_packets = rc.join().unwrap_or(0);
    end.store(true, Ordering::Release);
    let (sitl_alive_at_end, sitl_died_after_s, sitl_cpu_share) = watch.join().unwrap_or((false, None, None));
    let run = run?;
    let outputs = |source| FlightStackError::Outputs { dir: a.out.clone(), source };
    run.write_outputs(&a.out).map_err(outputs)?;
    let (flight_stack_ns, status_answers) = match &law {
        Some(l) => {
            l.flight_stack.write_hgrm(&a.out.join("flight_stack.hgrm")).map_err(outputs)?;
            write_setpoints(&a.out.join("setpoints.csv"), &l.setpoints, h).map_err(outputs)?;
            (l.flight_stack.percentiles(), counters.statuses.load(Ordering::Relaxed))
        }
        None => (Default::default(), 0),
    };
    let secs = |e: &crate::adapter::EventTick| e.get().map(|t| t as f64 * h);
    let ev = &events;
    let event_times = EventTimes {
        touchdown_s: secs(&ev.touchdown),
        disarm_switched_s: secs(&ev.disarm_switched),
        rc_lost_s: secs(&ev.rc_lost),
        betaflight_failsafe_s: secs(&ev.bf_failsafe),
        betaflight_disarmed_s: secs(&ev.bf_disarmed),
    };
    let c = &counters;
    let report = BetaflightReport {
        sitl: binary.display().to_string(),
        armed_after_s,
        states: c.states.load(Ordering::Relaxed),
        replies: c.replies.load(Ordering::Relaxed),
        no_reply: c.no_reply.load(Ordering::Relaxed),
        late: c.late.load(Ordering::Relaxed),
        stick_frames_sent: c.sticks_sent.load(Ordering::Relaxed),
        stick_frames_dropped: c.sticks_dropped.load(Ordering::Relaxed),
        stick_frames_partial: c.sticks_partial.load(Ordering::Relaxed),
        stick_frames_superseded: c.sticks_superseded.load(Ordering::Relaxed),
        rc_packets,
        sitl_alive_at_end,
        sitl_died_after_s,
        sitl_cpu_share,
        flight_stack_ns,
        status_answers,
        pid_cycle_us: (c.pid_cycle_us_last.load(Ordering::Relaxed) > 0).then(|| CycleTimes {
            min: c.pid_cycle_us_min.load(Ordering::Relaxed),
            max: c.pid_cycle_us_max.load(Ordering::Relaxed),
            last: c.pid_cycle_us_last.load(Ordering::Relaxed),
        }),
        events: event_times,
        armed_when_flight_ended,
    };
    let text = serde_json::to_string_pretty(&report).unwrap_or_default();
    std::fs::write(a.out.join("betaflight.json"), text)
        .map_err(|source| FlightStackError::Outputs { dir: a.out.clone(), source })?;
    if let Some(t) = sitl_died_after_s {
        eprintln!(
            "quadstep betaflight: Betaflight SITL died {t:.2} s into the flight (its log: {}); outputs written",
            a.out.join("betaflight/betaflight.log").display()
        );
        return Ok(runtime::outcome::EXIT_PEER_DEAD);
    }
    Ok(run.result.ending.exit_code())
}

/// Where the SITL runs: with the real-time set-up on (`realtime.pin` and `realtime.sched_fifo`),
/// on the adapter's core (`realtime.ctrl_core`) at SCHED_FIFO one below the adapter's priority, so
/// the adapter preempts it and it runs whenever the adapter waits for its answer, ahead of anything
/// at the normal policy; else at the normal policy on every core.
pub fn placement(rt: &common::config::RealtimeConfig) -> crate::sitl::Placement {
    if rt.pin && rt.sched_fifo {
        crate::sitl::Placement { core: Some(rt.ctrl_core), fifo: Some((rt.priority - 1).max(1)) }
    } else {
        crate::sitl::Placement::default()
    }
}

/// Writes `setpoints.csv`: per stick frame (100 Hz) the tick, its time, what the position loop
/// asked (roll and pitch in degrees, Betaflight's signs; the yaw rate in °/s, quadstep's sign;
/// the thrust in N), the four sticks (µs) and whether the frame went out.
fn write_setpoints(path: &std::path::Path, rows: &[SetpointRow], h: f64) -> std::io::Result<()> {
    use std::io::Write;
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(w, "tick,t,roll_sp_deg,pitch_sp_deg,yaw_rate_sp_dps,thrust_sp_n,stick_roll,stick_pitch,stick_throttle,stick_yaw,sent")?;
    for r in rows {
        let [a, e, t, y] = r.sticks;
        writeln!(
            w,
            "{},{:.3},{:.4},{:.4},{:.3},{:.4},{a},{e},{t},{y},{}",
            r.tick,
            r.tick as f64 * h,
            r.sp.roll.to_degrees(),
            r.sp.pitch.to_degrees(),
            r.sp.yaw_rate.to_degrees(),
            r.sp.thrust,
            u8::from(r.sent)
        )?;
    }
    w.flush()
}

/// Watches the SITL's process every 20 ms until `end`: when it is gone, sets `dead` (the law
/// answers NaN from then on, which the plant refuses: it enters its failsafe and flies the rest of
/// the flight in it, as with any controller that stops answering). Returns whether it was alive at
/// the end, and when it died (seconds after the flight started). Kills the SITL when done.
fn watcher(
    mut sitl: Sitl,
    dead: Arc<AtomicBool>,
    end: Arc<AtomicBool>,
    started: Arc<AtomicBool>,
) -> std::thread::JoinHandle<(bool, Option<f64>, Option<f64>)> {
    std::thread::spawn(move || {
        let mut flight_start = None;
        let mut cpu_at_start = None;
        while !end.load(Ordering::Acquire) {
            if flight_start.is_none() && started.load(Ordering::Acquire) {
                flight_start = Some(Instant::now());
                cpu_at_start = sitl.cpu_seconds();
            }
            if !sitl.alive() {
                let died = flight_start.map_or(0.0, |t| t.elapsed().as_secs_f64());
                dead.store(true, Ordering::Release);
                return (false, Some(died), None);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let share = match (flight_start, cpu_at_start, sitl.cpu_seconds()) {
            (Some(t), Some(a), Some(b)) => Some((b - a) / t.elapsed().as_secs_f64().max(1e-9)),
            _ => None,
        };
        (sitl.alive(), None, share)
    })
}
