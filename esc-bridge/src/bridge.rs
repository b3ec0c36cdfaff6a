//! The bridge's loop: the plant's side of the lockstep contract, at real-time
//! pace, with two ESCs at the end of it.
//!
//! Start-up: open the plant's end of the instance, greet the controller
//! (`handshake`), then arm: motor-stop frames every h for `esc.arm_ms` before
//! tick 0. Tick k: sleep until t_k (absolute CLOCK_MONOTONIC deadline); take
//! the sample of the source and publish it; wait for `Command{k}` until
//! t_k + `lockstep.budget_us`; judge it exactly as the plant does
//! (`plant_proc::lockstep::judge`); map Ω₁, Ω₂ through the calibration, the
//! rate limit and the arming state into one frame and write it; let the source
//! act on the speeds the frame stands for. A miss holds the last valid
//! command; `failsafe.after_misses` consecutive misses, a dead controller,
//! the controller's STOP, a signal or the end of the run disarm (motor-stop
//! frames, latched). Every row goes to a preallocated buffer; files are
//! written after the loop.

use std::path::Path;
use std::time::Duration;

use common::config::{Config, WaitStrategy};
use common::rt::{now_ns, sleep_until, LatencyHistogram, Percentiles};
use common::run::{Rejections, EXIT_OTHER, EXIT_PEER_DEAD, EXIT_PEER_STOPPED, EXIT_SIGNAL};
use common::transport::{PeerLiveness, PlantLink, TransportError};
use common::wire::{Header, Sample, Truth, FLAG_FAILSAFE, FLAG_STOP};
use common::Actuator;
use plant_proc::lockstep::{judge, Verdict};
use serde::{Deserialize, Serialize};

use crate::calibration::Calibration;
use crate::config::EscConfig;
use crate::encoding::{Motor, MOTORS};
use crate::safety::{DisarmReason, EscWriter, Phase, Safety};
use crate::serial::ByteSink;
use crate::source::SensorSource;

/// How a bridge run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EscEnding {
    /// All ticks ran (or the replay ran out).
    Completed,
    /// SIGINT or SIGTERM.
    Signal,
    /// The controller died.
    PeerDead,
    /// The controller said it stops.
    PeerStopped,
    /// Writing to the serial line failed.
    SerialError,
}

impl EscEnding {
    /// The process exit code (the plant's codes; a serial failure is 1).
    pub fn exit_code(self) -> u8 {
        match self {
            Self::Completed => 0,
            Self::Signal => EXIT_SIGNAL,
            Self::PeerDead => EXIT_PEER_DEAD,
            Self::PeerStopped => EXIT_PEER_STOPPED,
            Self::SerialError => EXIT_OTHER,
        }
    }
}

/// Why the bridge could not run.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// Transport or start-up failure.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The serial line failed before the loop.
    #[error("serial write failed while arming: {0}")]
    Serial(std::io::Error),
}

/// Options of one bridge run beyond the configs.
#[derive(Debug, Clone)]
pub struct BridgeOptions {
    /// iceoryx2 instance.
    pub instance: String,
    /// Protocol version announced at start-up.
    pub version: u32,
}

/// One frame on the wire, as recorded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EscRow {
    /// Frame index on the line (0 = first arming frame).
    pub frame: u64,
    /// Tick k, or `None` for arming and final motor-stop frames.
    pub tick: Option<u64>,
    /// Safety phase when the frame was made (`None`: a final motor-stop frame).
    pub phase: Option<Phase>,
    /// Whether command k arrived in time (false: held or none).
    pub fresh: bool,
    /// Commanded (or held) Ω₁, Ω₂ (rad/s); NaN before the first command.
    pub omega: [f64; MOTORS],
    /// Throttle fraction sent (NaN: motor stop).
    pub throttle: [f64; MOTORS],
    /// Protocol values sent.
    pub value: [u32; MOTORS],
}

/// The CSV header of `esc.csv`.
pub const ESC_CSV_HEADER: &str = "frame,tick,phase,fresh,omega1,omega2,throttle1,throttle2,value1,value2";

impl EscRow {
    /// One CSV line (empty tick for arming and final frames).
    pub fn write_csv(&self, out: &mut impl std::io::Write) -> std::io::Result<()> {
        let tick = self.tick.map_or(String::new(), |k| k.to_string());
        let phase = self.phase.map_or("stop", Phase::name);
        writeln!(
            out,
            "{},{tick},{phase},{},{},{},{},{},{},{}",
            self.frame,
            self.fresh as u8,
            self.omega[0],
            self.omega[1],
            self.throttle[0],
            self.throttle[1],
            self.value[0],
            self.value[1]
        )
    }
}

/// What the bridge reports (`esc.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EscResult {
    /// How the run ended.
    pub ending: EscEnding,
    /// Protocol name.
    pub protocol: String,
    /// Sensor source name.
    pub source: String,
    /// Ticks run.
    pub ticks: u64,
    /// Ticks whose command arrived in time.
    pub on_time: u64,
    /// Ticks without a command in time.
    pub deadline_misses: u64,
    /// Commands for an earlier tick, dropped.
    pub stale_commands: u64,
    /// Commands refused, by reason.
    pub rejected: Rejections,
    /// Frames written (arming + ticks + final motor stop).
    pub frames: u64,
    /// Bytes written.
    pub bytes: u64,
    /// Arming frames before tick 0.
    pub arm_frames: u64,
    /// Index of the first throttle frame.
    pub first_throttle_frame: Option<u64>,
    /// Tick at which the bridge disarmed (inside the loop).
    pub disarmed_at_tick: Option<u64>,
    /// Why it disarmed.
    pub disarm_reason: Option<DisarmReason>,
    /// Motor-stop frames at the end.
    pub stop_frames: u32,
    /// Liveness scans that found the controller not alive.
    pub controller_seen_dead: u64,
    /// Sample published → command received (ns).
    pub round_trip: Percentiles,
    /// Actual wake − t_k (ns).
    pub wake_lateness: Percentiles,
    /// Real-time set-up granted.
    pub realtime: common::rt::Granted,
    /// Allocations inside the tick loop after the first 100 ticks.
    pub allocations_in_loop: u64,
    /// iceoryx2 loans in the same stretch (one allocation each in iceoryx2 0.10).
    pub loans_in_loop: u64,
}

/// Outputs of a bridge run.
pub struct BridgeRun {
    /// Counts and latencies.
    pub result: EscResult,
    /// One row per frame.
    pub rows: Vec<EscRow>,
}

impl BridgeRun {
    /// Writes `esc.json` and `esc.csv` into `dir`.
    pub fn write_outputs(&self, dir: &Path) -> std::io::Result<()> {
        common::run::write_json(&dir.join("esc.json"), &self.result)?;
        let mut w = std::io::BufWriter::new(std::fs::File::create(dir.join("esc.csv"))?);
        use std::io::Write;
        writeln!(w, "{ESC_CSV_HEADER}")?;
        for r in &self.rows {
            r.write_csv(&mut w)?;
        }
        w.flush()
    }
}

/// Liveness is checked at most this often while the controller is quiet (a scan costs ~0.3 ms).
const LIVENESS_CHECK_NS: u64 = 100_000_000;

/// Runs the bridge: handshake, arming, the ticks, disarm; the writer sends motor stop on every exit path.
pub fn run<S: ByteSink>(
    cfg: &Config,
    esc: &EscConfig,
    cal: &Calibration,
    opts: &BridgeOptions,
    source: &mut dyn SensorSource,
    mut writer: EscWriter<S>,
    granted: common::rt::Granted,
) -> Result<BridgeRun, BridgeError> {
    let stop = || common::signals::received().is_some();
    let link = PlantLink::open_plant(&opts.instance)?;
    link.handshake(opts.version, Duration::from_millis(cfg.lockstep.startup_timeout_ms), &stop)?;

    let h = cfg.sim.h;
    let period_ns = (h * 1e9).round() as u64;
    let ticks = source.ticks().map_or(cfg.sim.ticks(), |n| n.min(cfg.sim.ticks()));
    let budget_ns = cfg.lockstep.budget_us * 1000;
    let block = cfg.lockstep.plant_wait == WaitStrategy::Block;
    let act = Actuator::new(&cfg.plant);
    let arm_frames = esc.arm_frames(h);
    let mut safety = Safety::new(arm_frames, esc.max_step);
    let mut rows: Vec<EscRow> = Vec::with_capacity((arm_frames + ticks + esc.stop_frames as u64) as usize);
    let (mut rtt, mut wake) = (LatencyHistogram::new(), LatencyHistogram::new());
    let mut rej = Rejections::default();
    let (mut on_time, mut misses, mut stale, mut seen_dead) = (0u64, 0u64, 0u64, 0u64);
    let mut ending = EscEnding::Completed;
    let mut disarm: Option<(u64, DisarmReason)> = None;
    let mut first_throttle: Option<u64> = None;
    let nan2 = [f64::NAN; MOTORS];

    // Arming: motor stop every h before tick 0.
    let arm0 = now_ns() + period_ns;
    for i in 0..arm_frames {
        if stop() {
            ending = EscEnding::Signal;
            disarm = Some((0, DisarmReason::Signal));
            break;
        }
        sleep_until(arm0 + i * period_ns);
        let m = safety.arming_frame();
        let value = writer.send(m).map_err(BridgeError::Serial)?;
        rows.push(EscRow {
            frame: i,
            tick: None,
            phase: Some(Phase::Arming),
            fresh: false,
            omega: nan2,
            throttle: nan2,
            value,
        });
    }

    let mut held = nan2;
    let mut consecutive = 0u64;
    let mut last_liveness = 0u64;
    let mut ticks_run = 0u64;
    let mut alloc_mark = common::alloc_count::allocations();
    let mut loans = 0u64;
    let mark_at = 100.min(ticks.saturating_sub(1));
    let t0 = now_ns() + period_ns;
    'ticks: for k in 0..if disarm.is_some() { 0 } else { ticks } {
        if k == mark_at {
            alloc_mark = common::alloc_count::allocations();
            loans = 0;
        }
        if stop() {
            ending = EscEnding::Signal;
            disarm.get_or_insert((k, DisarmReason::Signal));
            break;
        }
        let t_k = t0 + k * period_ns;
        sleep_until(t_k);
        wake.record(now_ns().saturating_sub(t_k));
        let t = k as f64 * h;
        let y = source.sample(k, t);
        let sent = now_ns();
        let flags = if disarm.is_some() { FLAG_FAILSAFE } else { 0 };
        link.send(Sample::of(Header::new(k, flags, sent), &y))?;
        loans += 1;

        let deadline = t_k + budget_ns;
        let mut got = None;
        'wait: loop {
            while let Some(c) = link.try_receive()? {
                match judge(&c, k, &act) {
                    Verdict::Accept => {
                        got = Some(c);
                        rtt.record(now_ns() - sent);
                        break 'wait;
                    }
                    Verdict::PeerStop => {
                        ending = if stop() { EscEnding::Signal } else { EscEnding::PeerStopped };
                        let why = if stop() { DisarmReason::Signal } else { DisarmReason::ControllerStopped };
                        disarm.get_or_insert((k, why));
                        break 'ticks;
                    }
                    Verdict::Stale => stale += 1,
                    Verdict::NonFinite => rej.non_finite += 1,
                    Verdict::OutOfRange => rej.out_of_range += 1,
                    Verdict::FutureTick => rej.future_tick += 1,
                    Verdict::WrongVersion => rej.wrong_version += 1,
                }
            }
            let now = now_ns();
            if now >= deadline {
                break;
            }
            if block {
                link.wait_event(Duration::from_nanos(deadline - now));
            } else {
                std::hint::spin_loop();
            }
        }
        let mut peer_dead = false;
        match got {
            Some(c) => {
                on_time += 1;
                consecutive = 0;
                held = [c.omega1, c.omega2];
            }
            None => {
                misses += 1;
                consecutive += 1;
                let now = now_ns();
                if consecutive == 5 || (consecutive > 5 && now - last_liveness > LIVENESS_CHECK_NS) {
                    last_liveness = now;
                    if link.peer_liveness() != PeerLiveness::Alive {
                        seen_dead += 1;
                        peer_dead = true;
                    }
                }
                if consecutive >= cfg.failsafe.after_misses && disarm.is_none() {
                    disarm = Some((k, DisarmReason::Failsafe));
                    safety.disarm();
                }
                if peer_dead {
                    disarm.get_or_insert((k, DisarmReason::DeadController));
                    safety.disarm();
                }
            }
        }
        let phase = safety.phase();
        let target = [cal.throttle(held[0]), cal.throttle(held[1])];
        // No throttle before the first valid command, armed or not.
        let m = if held[0].is_nan() { [Motor::Stop; MOTORS] } else { safety.output(target) };
        let value = match writer.send(m) {
            Ok(v) => v,
            Err(_) => {
                ending = EscEnding::SerialError;
                break 'ticks;
            }
        };
        let throttle = m.map(|x| match x {
            Motor::Throttle(f) => f,
            Motor::Stop => f64::NAN,
        });
        if first_throttle.is_none() && matches!(m[0], Motor::Throttle(_)) {
            first_throttle = Some(writer.frames - 1);
        }
        rows.push(EscRow {
            frame: writer.frames - 1,
            tick: Some(k),
            phase: Some(phase),
            fresh: got.is_some(),
            omega: held,
            throttle,
            value,
        });
        ticks_run += 1;
        // The source feels what the ESCs were told: the inverse calibration, 0 for a stopped motor.
        let applied = m.map(|x| match x {
            Motor::Throttle(f) => cal.omega(f),
            Motor::Stop => 0.0,
        });
        if let Some(s) = source.truth() {
            // For loggers and monitors, as the plant publishes it; the controller never reads it.
            let w = act.wrench(applied[0], applied[1]);
            let flags = if safety.phase() == Phase::Disarmed { FLAG_FAILSAFE } else { 0 };
            link.send_truth(Truth {
                header: Header::new(k, flags, now_ns()),
                x: s.x,
                z: s.z,
                theta: s.theta,
                xdot: s.xdot,
                zdot: s.zdot,
                thetadot: s.thetadot,
                f: w.f,
                m: w.m,
                omega1: applied[0],
                omega2: applied[1],
                on_time,
                deadline_misses: misses,
            });
            loans += 1;
        }
        source.actuate(k, t, h, applied);
        if peer_dead {
            ending = EscEnding::PeerDead;
            break;
        }
    }
    let allocations_in_loop = if ticks_run > 100 { common::alloc_count::allocations() - alloc_mark } else { 0 };
    if disarm.is_none() {
        disarm = Some((ticks_run, DisarmReason::Exit));
    }
    safety.disarm();
    // Motor stop first (paced at h), then tell the controller the run is over.
    if ending != EscEnding::SerialError {
        let s0 = now_ns() + period_ns;
        let first = writer.frames;
        let res = writer.stop(|i| sleep_until(s0 + i as u64 * period_ns));
        for i in first..writer.frames {
            let value = [writer.encoder().value(Motor::Stop); MOTORS];
            rows.push(EscRow { frame: i, tick: None, phase: None, fresh: false, omega: nan2, throttle: nan2, value });
        }
        if res.is_err() {
            ending = EscEnding::SerialError;
        }
    }
    let _ = link.send(Sample::of(Header::new(ticks_run, FLAG_STOP, now_ns()), &Default::default()));
    let result = EscResult {
        ending,
        protocol: writer.encoder().protocol().name().to_string(),
        source: source.name().to_string(),
        ticks: ticks_run,
        on_time,
        deadline_misses: misses,
        stale_commands: stale,
        rejected: rej,
        frames: writer.frames,
        bytes: writer.bytes,
        arm_frames,
        first_throttle_frame: first_throttle,
        disarmed_at_tick: disarm.map(|d| d.0),
        disarm_reason: disarm.map(|d| d.1),
        stop_frames: esc.stop_frames,
        controller_seen_dead: seen_dead,
        round_trip: rtt.percentiles(),
        wake_lateness: wake.percentiles(),
        realtime: granted,
        allocations_in_loop,
        loans_in_loop: if ticks_run > 100 { loans } else { 0 },
    };
    Ok(BridgeRun { result, rows })
}
