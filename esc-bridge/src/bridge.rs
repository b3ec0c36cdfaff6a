//! The ESC line as the clock master's vehicle: the plant's side of the lockstep
//! contract, with two ESCs at the end of it.
//!
//! The loop is `common::clock_master::run`, the very loop of the simulated plant:
//! it takes the sample, publishes it, waits for `Command{k}` (real-time pace: until
//! t_k + `lockstep.budget_us`; free pace: for as long as it takes), judges it
//! (`common::judge::judge`), counts and records. What is the bridge's is the
//! [`EscVehicle`]: start = arming (`esc.arm_ms` of motor-stop frames before tick 0);
//! each tick maps Ω₁, Ω₂ through the calibration, the rate limit and the arming state
//! into one frame and writes it, and lets the source act on the speeds the frame
//! stands for; its failsafe is a latched disarm (after `failsafe.after_misses`
//! consecutive misses, or a dead controller, which also ends the run); stop = the
//! motor-stop frames, on every exit path (and the writer's `Drop`). esc.csv is derived
//! from the tick records plus the arming and stop frames.
//!
//! The pace is `lockstep.pace` of the config given to [`run`]: real time (the
//! default, what real ESCs need: one frame every h) or free (no sleeping, no
//! deadline: the same frames, as fast as the controller answers; for tests and
//! bench-top checks of the encoders). `cli` decides which one a process uses.

use common::wire::VehicleInfo;
use std::path::Path;
use std::time::Duration;

use common::clock_master::{self, Actuation, Applied, Cause, FailsafeKind, Params, Policy, Vehicle};
use common::config::{Config, Pace};
use common::link::PlantEnd;
use common::record::TickRecord;
use common::rt::{sleep_until, Percentiles};
use common::run::{Ending, Rejections, EXIT_OTHER, EXIT_PEER_DEAD, EXIT_PEER_STOPPED, EXIT_SIGNAL};
use common::transport::{PlantLink, TransportError};
use common::{Actuator, State};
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
    /// The bridge's name for how the loop ended.
    pub fn of(e: Ending) -> Self {
        match e {
            Ending::Completed | Ending::Diverged | Ending::PlantStopped => Self::Completed,
            Ending::Signal => Self::Signal,
            Ending::PeerDead => Self::PeerDead,
            Ending::PeerStopped => Self::PeerStopped,
            Ending::TransportFailed => Self::TransportFailed,
            Ending::CommandsRejected => Self::CommandsRejected,
            Ending::VehicleFailed => Self::SerialError,
        }
    }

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
    /// The serial line failed before the loop (while arming).
    #[error(transparent)]
    Serial(SerialFailed),
}

/// Options of one bridge run beyond the configs.
#[derive(Debug, Clone)]
pub struct BridgeOptions {
    /// iceoryx2 instance.
    pub instance: String,
    /// Protocol version announced at start-up.
    pub version: u32,
    /// The loop's transport (iceoryx2 on this host, or Zenoh to another).
    pub transport: common::transport::Transport,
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
    /// The serial-line error that ended the run, if one did (with its cause).
    #[serde(default)]
    pub serial_error: Option<String>,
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

/// What the bridge adds to a tick's record: the frame it wrote.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EscFrame {
    /// Frame index on the line.
    pub frame: u64,
    /// Safety phase when the frame was made.
    pub phase: Option<Phase>,
    /// Commanded (or held) Ω₁, Ω₂ (rad/s); NaN before the first command.
    pub omega: [f64; MOTORS],
    /// Throttle fraction sent (NaN: motor stop).
    pub throttle: [f64; MOTORS],
    /// Protocol values sent.
    pub value: [u32; MOTORS],
}

impl EscRow {
    /// The row of a tick's frame.
    pub fn of_tick(r: &TickRecord<EscFrame>) -> Self {
        let f = &r.vehicle;
        Self {
            frame: f.frame,
            tick: Some(r.sample.header.tick),
            phase: f.phase,
            fresh: r.fresh(),
            omega: f.omega,
            throttle: f.throttle,
            value: f.value,
        }
    }
}

/// Why the ESC line failed.
#[derive(Debug, thiserror::Error)]
#[error("serial write failed {when}")]
pub struct SerialFailed {
    /// While arming, mid-run or at motor stop.
    when: &'static str,
    /// The system's error.
    #[source]
    source: std::io::Error,
}

/// The ESC line as a vehicle: the source of samples, the calibration, the safety state and the writer.
pub struct EscVehicle<'a, S: ByteSink> {
    source: &'a mut dyn SensorSource,
    writer: EscWriter<S>,
    cal: &'a Calibration,
    safety: Safety,
    act: Actuator,
    arm_frames: u64,
    /// Arming and final motor-stop frames (the tick frames are in the tick records).
    arm_rows: Vec<EscRow>,
    stop_rows: Vec<EscRow>,
    disarm: Option<(u64, DisarmReason)>,
    first_throttle: Option<u64>,
    serial_failed: bool,
}

const NAN2: [f64; MOTORS] = [f64::NAN; MOTORS];

impl<'a, S: ByteSink> EscVehicle<'a, S> {
    /// A vehicle writing to `writer`, `esc.arm_ms` of arming first.
    pub fn new(
        cfg: &Config,
        esc: &EscConfig,
        cal: &'a Calibration,
        source: &'a mut dyn SensorSource,
        writer: EscWriter<S>,
    ) -> Self {
        let arm_frames = esc.arm_frames(cfg.sim.h);
        Self {
            source,
            writer,
            cal,
            safety: Safety::new(arm_frames, esc.max_step),
            act: Actuator::new(&cfg.plant),
            arm_frames,
            arm_rows: Vec::with_capacity(arm_frames as usize),
            stop_rows: Vec::with_capacity(esc.stop_frames as usize),
            disarm: None,
            first_throttle: None,
            serial_failed: false,
        }
    }

    fn disarm(&mut self, k: u64, why: DisarmReason) {
        self.disarm.get_or_insert((k, why));
        self.safety.disarm();
    }

    /// The frame of one tick, written: what the ESCs were told, as rotor speeds the source feels
    /// (the inverse calibration, 0 for a stopped motor).
    #[inline]
    fn write_tick(&mut self, held: [f64; MOTORS]) -> Result<(EscFrame, [f64; MOTORS]), SerialFailed> {
        let phase = self.safety.phase();
        let target = [self.cal.throttle(held[0]), self.cal.throttle(held[1])];
        // No throttle before the first valid command, armed or not.
        let m = if held[0].is_nan() { [Motor::Stop; MOTORS] } else { self.safety.output(target) };
        let value = self.writer.send(m).map_err(|source| {
            self.serial_failed = true;
            SerialFailed { when: "mid-run", source }
        })?;
        let frame = self.writer.frames - 1;
        if self.first_throttle.is_none() && matches!(m[0], Motor::Throttle(_)) {
            self.first_throttle = Some(frame);
        }
        let throttle = m.map(|x| match x {
            Motor::Throttle(f) => f,
            Motor::Stop => f64::NAN,
        });
        let applied = m.map(|x| match x {
            Motor::Throttle(f) => self.cal.omega(f),
            Motor::Stop => 0.0,
        });
        Ok((EscFrame { frame, phase: Some(phase), omega: held, throttle, value }, applied))
    }
}

impl<S: ByteSink> Vehicle for EscVehicle<'_, S> {
    type Frame = EscFrame;
    type Error = SerialFailed;

    fn policy(&self) -> Policy {
        Policy {
            failsafe: FailsafeKind::Latch,
            dead_peer_ends_run: true,
            stop_on_divergence: false,
            // Real ESCs hold their last frame; a stalled bridge catches up frame by frame.
            skip_when_behind: false,
        }
    }

    fn ticks(&self) -> Option<u64> {
        self.source.ticks()
    }

    /// Arming: motor stop before tick 0, one every h at real-time pace, back to back at free pace.
    fn start(&mut self, realtime: bool, period_ns: u64, stop: &dyn Fn() -> bool) -> Result<bool, SerialFailed> {
        let arm0 = common::rt::now_ns() + period_ns;
        for i in 0..self.arm_frames {
            if stop() {
                return Ok(false);
            }
            if realtime {
                sleep_until(arm0 + i * period_ns);
            }
            let m = self.safety.arming_frame();
            let value = self.writer.send(m).map_err(|source| SerialFailed { when: "while arming", source })?;
            let row = EscRow {
                frame: i,
                tick: None,
                phase: Some(Phase::Arming),
                fresh: false,
                omega: NAN2,
                throttle: NAN2,
                value,
            };
            self.arm_rows.push(row);
        }
        Ok(true)
    }

    #[inline]
    fn sample(&mut self, k: u64, t: f64) -> State {
        self.source.sample(k, t)
    }

    fn failsafe(&mut self, k: u64, cause: Cause) {
        let why = match cause {
            Cause::Misses => DisarmReason::Failsafe,
            Cause::PeerDead => DisarmReason::DeadController,
        };
        self.disarm(k, why);
    }

    #[inline]
    fn actuate(&mut self, k: u64, t: f64, h: f64, a: &Actuation) -> Result<Applied<EscFrame>, SerialFailed> {
        let (frame, applied) = self.write_tick(a.held.unwrap_or(NAN2))?;
        let truth = self.source.truth();
        let wrench = self.act.wrench(applied[0], applied[1]);
        self.source.actuate(k, t, h, applied);
        Ok(Applied { omega: applied, wrench, truth, frame })
    }

    /// Disarm, then motor stop (paced at h at real-time pace); none after a failed line.
    fn finish(&mut self, ticks: u64, ending: Ending, realtime: bool, period_ns: u64) -> Result<(), SerialFailed> {
        let why = match ending {
            Ending::Signal => DisarmReason::Signal,
            Ending::TransportFailed => DisarmReason::TransportFailed,
            Ending::CommandsRejected => DisarmReason::CommandsRejected,
            Ending::PeerStopped => DisarmReason::ControllerStopped,
            Ending::PeerDead => DisarmReason::DeadController,
            _ => DisarmReason::Exit,
        };
        self.disarm(ticks, why);
        if self.serial_failed {
            return Ok(());
        }
        let s0 = common::rt::now_ns() + period_ns;
        let first = self.writer.frames;
        let res = self.writer.stop(|i| {
            if realtime {
                sleep_until(s0 + i as u64 * period_ns)
            }
        });
        let value = [self.writer.encoder().value(Motor::Stop); MOTORS];
        for frame in first..self.writer.frames {
            self.stop_rows.push(EscRow {
                frame,
                tick: None,
                phase: None,
                fresh: false,
                omega: NAN2,
                throttle: NAN2,
                value,
            });
        }
        res.map_err(|source| {
            self.serial_failed = true;
            SerialFailed { when: "at motor stop", source }
        })
    }
}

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
    let vehicle = VehicleInfo::from_config(cfg);
    match &opts.transport {
        common::transport::Transport::Iceoryx2 => {
            let mut link = PlantLink::connect_plant(&opts.instance, opts.version, &vehicle, startup, &stop)?;
            run_on(&mut link, cfg, esc, cal, source, writer, granted)
        }
        common::transport::Transport::Zenoh(z) => {
            let mut link = common::link::zenoh_link::ZenohPlant::connect_plant(
                &opts.instance,
                z,
                opts.version,
                &vehicle,
                startup,
                &stop,
            )?;
            run_on(&mut link, cfg, esc, cal, source, writer, granted)
        }
    }
}

/// The loop of [`run`] on a connected link: arming, the ticks at `cfg.lockstep.pace`, disarm,
/// motor stop. Ends with outputs on every path but a serial failure while arming.
pub fn run_on<L: PlantEnd, S: ByteSink>(
    link: &mut L,
    cfg: &Config,
    esc: &EscConfig,
    cal: &Calibration,
    source: &mut dyn SensorSource,
    writer: EscWriter<S>,
    granted: common::rt::Granted,
) -> Result<BridgeRun, BridgeError> {
    let source_name = source.name();
    let mut v = EscVehicle::new(cfg, esc, cal, source, writer);
    // No `common::watch::Watcher` here: its thread's start-up allocation (std's stack-overflow
    // handler copies the thread name) can land inside the loop's allocation count when the
    // machine is loaded. The reasons of a rejected run are told on stderr at the end (`cli`).
    let gauges = common::watch::LoopGauges::default();
    let run = clock_master::run(link, &mut v, Params::from_config(cfg), cfg, &gauges, granted)
        .map_err(BridgeError::Serial)?;
    let p = &run.result;
    let mut rows = std::mem::take(&mut v.arm_rows);
    rows.extend(run.record.iter().map(EscRow::of_tick));
    rows.append(&mut v.stop_rows);
    let result = EscResult {
        ending: if v.serial_failed { EscEnding::SerialError } else { EscEnding::of(p.ending) },
        pace: cfg.lockstep.pace,
        protocol: v.writer.encoder().protocol().name().to_string(),
        source: source_name.to_string(),
        ticks: p.ticks,
        on_time: p.on_time,
        deadline_misses: p.deadline_misses,
        stale_commands: p.stale_commands,
        rejected: p.rejected,
        frames: v.writer.frames,
        bytes: v.writer.bytes,
        arm_frames: v.arm_frames,
        first_throttle_frame: v.first_throttle,
        disarmed_at_tick: v.disarm.map(|d| d.0),
        disarm_reason: v.disarm.map(|d| d.1),
        stop_frames: esc.stop_frames,
        controller_seen_dead: p.controller_seen_dead,
        transport_error: p.transport_error.clone(),
        serial_error: run.vehicle_error.clone(),
        round_trip: p.round_trip,
        wake_lateness: p.wake_lateness,
        realtime: p.realtime.clone(),
        allocations_in_loop: p.allocations_in_loop,
        loans_in_loop: p.loans_in_loop,
    };
    Ok(BridgeRun { result, rows })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encoding::{decode_stream, Protocol};
    use crate::source::PlantSource;
    use common::rt::now_ns;
    use common::wire::{Command, Header, Sample, Truth, FLAG_STOP};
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
        let source = Box::new(std::io::Error::other("injected failure"));
        TransportError::Iceoryx { what, service: "quadstep/fake/command".into(), why: None, source }
    }

    impl common::link::Link for FakeLink {
        type Out = Sample;
        type In = Command;
        fn send(&mut self, s: Sample) -> Result<(), TransportError> {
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
        fn try_receive(&mut self) -> Result<Option<Command>, TransportError> {
            if matches!((self.fail_receive_at, self.last_tick.get()), (Some(f), Some(k)) if k >= f) {
                return Err(injected("receive"));
            }
            Ok(self.pending.borrow_mut().pop_front())
        }
        fn wait(&mut self, _timeout: Duration) {}
    }

    impl PlantEnd for FakeLink {
        fn send_truth(&mut self, _t: Truth) -> bool {
            self.truths.set(self.truths.get() + 1);
            true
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
