//! The bridge's loop: the plant's side of the lockstep contract, with two ESCs
//! at the end of it.
//!
//! Start-up: connect the plant's end of the instance (`PlantLink::connect_plant`:
//! greeting, version check, data services), then arm: `esc.arm_ms` of
//! motor-stop frames before tick 0. Tick k: (real-time pace) sleep until t_k on
//! an absolute CLOCK_MONOTONIC deadline; take the sample of the source and
//! publish it; wait for `Command{k}` (real-time pace: until t_k +
//! `lockstep.budget_us`; free pace: for as long as it takes, watching signals
//! and the controller's liveness); judge it exactly as the plant does
//! (`common::judge::judge`); map Ω₁, Ω₂ through the calibration, the rate limit
//! and the arming state into one frame and write it; let the source act on the
//! speeds the frame stands for. A miss holds the last valid command;
//! `failsafe.after_misses` consecutive misses, a dead controller, the
//! controller's STOP, a signal, a transport failure or the end of the run disarm
//! (motor-stop frames, latched). Every row goes to a preallocated buffer; files
//! are written after the loop.
//!
//! The pace is `lockstep.pace` of the config given to [`run`]: real time (the
//! default, what real ESCs need: one frame every h) or free (no sleeping, no
//! deadline: the same frames, as fast as the controller answers; for tests and
//! bench-top checks of the encoders). `cli` decides which one a process uses.

use std::path::Path;
use std::time::Duration;

use common::config::{Config, Pace, WaitStrategy};
use common::judge::{judge, Verdict};
use common::rt::{now_ns, sleep_until, LatencyHistogram, Percentiles};
use common::run::{Rejections, EXIT_OTHER, EXIT_PEER_DEAD, EXIT_PEER_STOPPED, EXIT_SIGNAL};
use common::transport::{PeerLiveness, PlantLink, TransportError};
use common::wire::{Command, Header, Sample, Truth, FLAG_FAILSAFE, FLAG_STOP};
use common::Actuator;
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
    /// iceoryx2 failed mid-run (`transport_error` says how); motors stopped, everything recorded written.
    TransportFailed,
    /// Free pace: the controller answered, but no command was valid for
    /// `lockstep.startup_timeout_ms` (every one rejected, counted by reason).
    CommandsRejected,
}

impl EscEnding {
    /// The process exit code (the plant's codes; a serial or transport failure is 1).
    pub fn exit_code(self) -> u8 {
        match self {
            Self::Completed => 0,
            Self::Signal => EXIT_SIGNAL,
            Self::PeerDead => EXIT_PEER_DEAD,
            Self::PeerStopped => EXIT_PEER_STOPPED,
            Self::SerialError | Self::TransportFailed | Self::CommandsRejected => EXIT_OTHER,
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
    /// The pace the loop ran at (`realtime` or `free`).
    pub pace: Pace,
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
    /// Tick at which the bridge disarmed (inside the loop; the ticks run when it disarmed at the end).
    pub disarmed_at_tick: Option<u64>,
    /// Why it disarmed.
    pub disarm_reason: Option<DisarmReason>,
    /// Motor-stop frames at the end.
    pub stop_frames: u32,
    /// Liveness checks that found the controller not alive (once per controller).
    pub controller_seen_dead: u64,
    /// The transport error that ended the run, if one did.
    pub transport_error: Option<String>,
    /// Sample published → command received (ns).
    pub round_trip: Percentiles,
    /// Actual wake − t_k (ns); real-time pace only (count 0 at free pace).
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

/// The plant's end of the loop as the bridge uses it: [`PlantLink`] in the process, a stand-in in
/// the unit tests (which is how a transport failure mid-run is provoked there). Every method is
/// called on the tick path and must not allocate beyond the loan of a send.
pub trait BridgeLink {
    /// Publishes a sample and notifies the controller.
    fn send(&self, s: Sample) -> Result<(), TransportError>;
    /// The next command, if one is pending.
    fn try_receive(&self) -> Result<Option<Command>, TransportError>;
    /// Sleeps on the command event until a notification or `timeout`.
    fn wait_event(&self, timeout: Duration);
    /// Whether the controller's process is alive (one system call).
    fn peer_liveness(&self) -> PeerLiveness;
    /// Takes a restarted controller's greeting; true when a new one was accepted.
    fn accept_new_peer(&mut self) -> bool;
    /// Publishes the truth of a tick (for loggers and monitors).
    fn send_truth(&self, t: Truth);
}

impl BridgeLink for PlantLink {
    #[inline]
    fn send(&self, s: Sample) -> Result<(), TransportError> {
        PlantLink::send(self, s)
    }
    #[inline]
    fn try_receive(&self) -> Result<Option<Command>, TransportError> {
        PlantLink::try_receive(self)
    }
    #[inline]
    fn wait_event(&self, timeout: Duration) {
        PlantLink::wait_event(self, timeout)
    }
    #[inline]
    fn peer_liveness(&self) -> PeerLiveness {
        PlantLink::peer_liveness(self)
    }
    #[inline]
    fn accept_new_peer(&mut self) -> bool {
        PlantLink::accept_new_peer(self).is_some()
    }
    #[inline]
    fn send_truth(&self, t: Truth) {
        PlantLink::send_truth(self, t)
    }
}

/// Free pace: the longest single wait on the command event, and how often the controller's
/// liveness is asked while the bridge waits (one system call each).
const FREE_WAIT_SLICE_NS: u64 = 1_000_000;

/// Runs the bridge: handshake, arming, the ticks, disarm; the writer sends motor stop on every exit path.
pub fn run<S: ByteSink>(
    cfg: &Config,
    esc: &EscConfig,
    cal: &Calibration,
    opts: &BridgeOptions,
    source: &mut dyn SensorSource,
    writer: EscWriter<S>,
    granted: common::rt::Granted,
) -> Result<BridgeRun, BridgeError> {
    let stop = || common::signals::received().is_some();
    let startup = Duration::from_millis(cfg.lockstep.startup_timeout_ms);
    let mut link = PlantLink::connect_plant(&opts.instance, opts.version, startup, &stop)?;
    run_on(&mut link, cfg, esc, cal, source, writer, granted)
}

/// The loop of [`run`] on a connected link: arming, the ticks at `cfg.lockstep.pace`, disarm,
/// motor stop. Ends with outputs on every path but a serial failure while arming.
pub fn run_on<L: BridgeLink, S: ByteSink>(
    link: &mut L,
    cfg: &Config,
    esc: &EscConfig,
    cal: &Calibration,
    source: &mut dyn SensorSource,
    mut writer: EscWriter<S>,
    granted: common::rt::Granted,
) -> Result<BridgeRun, BridgeError> {
    let stop = || common::signals::received().is_some();
    let pace = cfg.lockstep.pace;
    let realtime = pace == Pace::Realtime;
    let h = cfg.sim.h;
    let period_ns = (h * 1e9).round() as u64;
    let ticks = source.ticks().map_or(cfg.sim.ticks(), |n| n.min(cfg.sim.ticks()));
    let budget_ns = cfg.lockstep.budget_us * 1000;
    let block = cfg.lockstep.plant_wait == WaitStrategy::Block;
    let rejected_timeout_ns = cfg.lockstep.startup_timeout_ms * 1_000_000;
    let act = Actuator::new(&cfg.plant);
    let arm_frames = esc.arm_frames(h);
    let mut safety = Safety::new(arm_frames, esc.max_step);
    let mut rows: Vec<EscRow> = Vec::with_capacity((arm_frames + ticks + esc.stop_frames as u64) as usize);
    let (mut rtt, mut wake) = (LatencyHistogram::new(), LatencyHistogram::new());
    let mut rej = Rejections::default();
    let (mut on_time, mut misses, mut stale, mut seen_dead) = (0u64, 0u64, 0u64, 0u64);
    let mut ending = EscEnding::Completed;
    let mut transport_error: Option<String> = None;
    let mut disarm: Option<(u64, DisarmReason)> = None;
    let mut first_throttle: Option<u64> = None;
    let nan2 = [f64::NAN; MOTORS];
    // Arming: motor stop before tick 0, one every h at real-time pace, back to back at free pace.
    let arm0 = now_ns() + period_ns;
    for i in 0..arm_frames {
        if stop() {
            ending = EscEnding::Signal;
            disarm = Some((0, DisarmReason::Signal));
            break;
        }
        if realtime {
            sleep_until(arm0 + i * period_ns);
        }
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
    let mut peer_dead_noted = false;
    let mut ticks_run = 0u64;
    let mut alloc_mark = common::alloc_count::allocations();
    let mut loans = 0u64;
    let mark_at = 100.min(ticks.saturating_sub(1));
    // Free pace: the last accepted command and the rejections since, to end a run in which the
    // controller answers but nothing it sends can be applied (it would otherwise wait forever).
    // The reasons are told on stderr at the end (`cli`). No `common::watch::Watcher` meanwhile:
    // its thread's start-up allocation (std's stack-overflow handler copies the thread name)
    // can land inside the loop's allocation count when the machine is loaded.
    let mut last_valid = now_ns();
    let mut rejected_since_valid = 0u64;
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
        if realtime {
            sleep_until(t_k);
            wake.record(now_ns().saturating_sub(t_k));
        }
        let t = k as f64 * h;
        let y = source.sample(k, t);
        let sent = now_ns();
        let flags = if disarm.is_some() { FLAG_FAILSAFE } else { 0 };
        if let Err(e) = link.send(Sample::of(Header::new(k, flags, sent), &y)) {
            transport_error = Some(e.to_string());
            ending = EscEnding::TransportFailed;
            disarm.get_or_insert((k, DisarmReason::TransportFailed));
            break;
        }
        loans += 1;

        // Wait for command k: until the deadline at real-time pace, for as long as it takes at free pace.
        let deadline = if realtime { t_k + budget_ns } else { u64::MAX };
        let mut got = None;
        let mut last_check = sent;
        'wait: loop {
            loop {
                let c = match link.try_receive() {
                    Ok(Some(c)) => c,
                    Ok(None) => break,
                    Err(e) => {
                        transport_error = Some(e.to_string());
                        ending = EscEnding::TransportFailed;
                        disarm.get_or_insert((k, DisarmReason::TransportFailed));
                        break 'ticks;
                    }
                };
                let v = judge(&c, k, sent, &act);
                match v {
                    Verdict::Accept => {
                        let at = now_ns();
                        got = Some(c);
                        rtt.record(at - sent);
                        last_valid = at;
                        rejected_since_valid = 0;
                        break 'wait;
                    }
                    Verdict::PeerStop => {
                        ending = if stop() { EscEnding::Signal } else { EscEnding::PeerStopped };
                        let why = if stop() { DisarmReason::Signal } else { DisarmReason::ControllerStopped };
                        disarm.get_or_insert((k, why));
                        break 'ticks;
                    }
                    Verdict::Stale => stale += 1,
                    _ => {
                        rej.count(v);
                        rejected_since_valid += 1;
                    }
                }
            }
            let now = now_ns();
            if now >= deadline {
                break;
            }
            if !realtime {
                // No deadline, but a signal, a dead controller, or a controller whose every answer
                // is refused ends the run (the ticks run so far are all on time).
                if stop() {
                    ending = EscEnding::Signal;
                    disarm.get_or_insert((k, DisarmReason::Signal));
                    break 'ticks;
                }
                if now - last_check >= FREE_WAIT_SLICE_NS {
                    last_check = now;
                    if link.peer_liveness() != PeerLiveness::Alive {
                        seen_dead += 1;
                        ending = EscEnding::PeerDead;
                        disarm.get_or_insert((k, DisarmReason::DeadController));
                        break 'ticks;
                    }
                }
                if rejected_since_valid > 0 && now - last_valid > rejected_timeout_ns {
                    ending = EscEnding::CommandsRejected;
                    disarm.get_or_insert((k, DisarmReason::CommandsRejected));
                    break 'ticks;
                }
            }
            if block {
                let slice = if realtime { deadline - now } else { FREE_WAIT_SLICE_NS };
                link.wait_event(Duration::from_nanos(slice));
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
                // The controller's process, by the pid of its greeting: one system call, no scan.
                if link.accept_new_peer() {
                    peer_dead_noted = false;
                }
                if link.peer_liveness() != PeerLiveness::Alive {
                    if !peer_dead_noted {
                        seen_dead += 1;
                        peer_dead_noted = true;
                    }
                    peer_dead = true;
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
    // Motor stop first (paced at h at real-time pace), then tell the controller the run is over.
    if ending != EscEnding::SerialError {
        let s0 = now_ns() + period_ns;
        let first = writer.frames;
        let res = writer.stop(|i| {
            if realtime {
                sleep_until(s0 + i as u64 * period_ns)
            }
        });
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
        pace,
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
        transport_error,
        round_trip: rtt.percentiles(),
        wake_lateness: wake.percentiles(),
        realtime: granted,
        allocations_in_loop,
        loans_in_loop: if ticks_run > 100 { loans } else { 0 },
    };
    Ok(BridgeRun { result, rows })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encoding::{decode_stream, Protocol};
    use crate::source::PlantSource;
    use std::cell::{Cell, RefCell};
    use std::collections::VecDeque;
    use std::rc::Rc;

    /// The frames as they reach the line.
    struct Line(Rc<RefCell<Vec<u8>>>);
    impl ByteSink for Line {
        fn write_frame(&mut self, bytes: &[u8]) -> std::io::Result<()> {
            self.0.borrow_mut().extend_from_slice(bytes);
            Ok(())
        }
    }

    /// An in-process stand-in for the controller's side: every sample is answered at once with
    /// the same command; from tick `fail_*_at` on, the receive (or the send) of the link fails as an
    /// iceoryx2 call would.
    #[derive(Default)]
    struct FakeLink {
        omega: f64,
        fail_receive_at: Option<u64>,
        fail_send_at: Option<u64>,
        pending: RefCell<VecDeque<Command>>,
        last_tick: Cell<Option<u64>>,
        stop_samples: Cell<u64>,
        truths: Cell<u64>,
    }

    fn injected(what: &'static str) -> TransportError {
        TransportError::Iceoryx { what, service: "quadstep/fake/command".into(), detail: "injected failure".into() }
    }

    impl BridgeLink for FakeLink {
        fn send(&self, s: Sample) -> Result<(), TransportError> {
            if s.header.flags & FLAG_STOP != 0 {
                self.stop_samples.set(self.stop_samples.get() + 1);
                return Ok(());
            }
            let k = s.header.tick;
            if self.fail_send_at == Some(k) {
                return Err(injected("send"));
            }
            self.last_tick.set(Some(k));
            let c = Command {
                header: Header::new(k, 0, now_ns()),
                omega1: self.omega,
                omega2: self.omega,
                ..Default::default()
            };
            self.pending.borrow_mut().push_back(c);
            Ok(())
        }
        fn try_receive(&self) -> Result<Option<Command>, TransportError> {
            if matches!((self.fail_receive_at, self.last_tick.get()), (Some(f), Some(k)) if k >= f) {
                return Err(injected("receive"));
            }
            Ok(self.pending.borrow_mut().pop_front())
        }
        fn wait_event(&self, _timeout: Duration) {}
        fn peer_liveness(&self) -> PeerLiveness {
            PeerLiveness::Alive
        }
        fn accept_new_peer(&mut self) -> bool {
            false
        }
        fn send_truth(&self, _t: Truth) {
            self.truths.set(self.truths.get() + 1);
        }
    }

    fn config(sets: &[&str]) -> Config {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Config::from_toml_str_with("", &sets).unwrap()
    }

    fn esc(arm_ms: u64, stop_frames: u32) -> EscConfig {
        EscConfig { arm_ms, stop_frames, max_step: 1.0, ..EscConfig::default() }
    }

    /// One bridge loop on `link`: the result and the bytes on the line.
    fn fly(link: &mut FakeLink, cfg: &Config, esc: &EscConfig) -> (BridgeRun, Vec<u8>) {
        let cal = esc.calibration(&cfg.plant).unwrap();
        let bytes = Rc::new(RefCell::new(Vec::new()));
        let writer = EscWriter::new(esc.protocol.encoder(false), Line(bytes.clone()), esc.stop_frames);
        let mut source = PlantSource::new(cfg);
        let run = run_on(link, cfg, esc, &cal, &mut source, writer, Default::default()).unwrap();
        let b = bytes.borrow().clone();
        (run, b)
    }

    fn frames(bytes: &[u8]) -> Vec<[u32; 2]> {
        decode_stream(&*Protocol::Dshot600.encoder(false), bytes).unwrap()
    }

    #[test]
    fn free_pace_answers_every_tick_and_sleeps_nowhere() {
        let cfg = config(&["lockstep.pace=free", "sim.duration=0.5"]);
        let mut link = FakeLink { omega: 1500.0, ..Default::default() };
        let (run, bytes) = fly(&mut link, &cfg, &esc(100, 10));
        let r = &run.result;
        assert_eq!((r.ending, r.pace), (EscEnding::Completed, Pace::Free));
        assert_eq!((r.ticks, r.on_time, r.deadline_misses, r.stale_commands), (501, 501, 0, 0));
        assert_eq!((r.arm_frames, r.frames), (100, 100 + 501 + 10));
        assert_eq!(r.wake_lateness.count, 0, "no sleep until t_k at free pace");
        assert_eq!(r.round_trip.count, 501);
        assert_eq!((r.disarmed_at_tick, r.disarm_reason), (Some(501), Some(DisarmReason::Exit)));
        assert_eq!(r.first_throttle_frame, Some(100));
        assert_eq!((link.stop_samples.get(), link.truths.get()), (1, 501));
        let f = frames(&bytes);
        assert_eq!(f.len() as u64, r.frames);
        assert_eq!(f, run.rows.iter().map(|row| row.value).collect::<Vec<_>>());
        let want = Protocol::Dshot600.encoder(false).value(Motor::Throttle(run.rows[100].throttle[0]));
        assert!(f[..100].iter().chain(&f[601..]).all(|v| *v == [0, 0]), "arming and final frames are motor stop");
        assert!(f[100..601].iter().all(|v| *v == [want, want]), "every tick the one command, calibrated");
    }

    #[test]
    fn a_transport_error_mid_run_stops_the_motors_and_keeps_the_outputs() {
        let dir = std::env::temp_dir().join(format!("esc-transport-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for (pace, receive) in [("free", true), ("free", false), ("realtime", true)] {
            let cfg = config(&[&format!("lockstep.pace={pace}"), "sim.duration=1.0"]);
            let mut link = FakeLink { omega: 1500.0, ..Default::default() };
            if receive {
                link.fail_receive_at = Some(150);
            } else {
                link.fail_send_at = Some(150);
            }
            let (run, bytes) = fly(&mut link, &cfg, &esc(20, 8));
            let r = &run.result;
            assert_eq!(r.ending, EscEnding::TransportFailed, "{pace}");
            assert_eq!(r.ending.exit_code(), EXIT_OTHER);
            let e = r.transport_error.as_deref().unwrap();
            assert!(e.contains(if receive { "receive" } else { "send" }) && e.contains("injected failure"), "{e}");
            assert_eq!(r.ticks, 150, "{pace}: ticks 0–149 ran, tick 150 failed");
            assert_eq!(r.on_time + r.deadline_misses, 150);
            assert_eq!((r.disarmed_at_tick, r.disarm_reason), (Some(150), Some(DisarmReason::TransportFailed)));
            assert_eq!(r.frames, 20 + 150 + 8);
            let f = frames(&bytes);
            assert_eq!(f.len() as u64, r.frames);
            assert!(f[f.len() - 8..].iter().all(|v| *v == [0, 0]), "{pace}: motor stop after the failure");
            assert!(run.rows[run.rows.len() - 8..].iter().all(|row| row.phase.is_none()));
            assert_eq!(link.stop_samples.get(), 1, "the controller is told the run is over");
            run.write_outputs(&dir).unwrap();
            let j: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(dir.join("esc.json")).unwrap()).unwrap();
            assert_eq!(j["ending"], "transport_failed");
            assert_eq!(j["disarm_reason"], "transport_failed");
            assert!(j["transport_error"].as_str().unwrap().contains("injected failure"), "{j}");
            let csv = std::fs::read_to_string(dir.join("esc.csv")).unwrap();
            assert_eq!(csv.lines().count() as u64, 1 + r.frames);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn free_pace_ends_when_every_answer_is_refused() {
        let cfg = config(&["lockstep.pace=free", "lockstep.startup_timeout_ms=30"]);
        let mut link = FakeLink { omega: 1e5, ..Default::default() };
        let (run, bytes) = fly(&mut link, &cfg, &esc(5, 3));
        let r = &run.result;
        assert_eq!(r.ending, EscEnding::CommandsRejected);
        assert_eq!(r.ending.exit_code(), EXIT_OTHER);
        assert_eq!((r.ticks, r.on_time, r.rejected.out_of_range), (0, 0, 1));
        assert_eq!((r.disarmed_at_tick, r.disarm_reason), (Some(0), Some(DisarmReason::CommandsRejected)));
        assert_eq!(r.first_throttle_frame, None);
        assert!(frames(&bytes).iter().all(|v| *v == [0, 0]), "nothing but motor stop on the line");
    }
}
