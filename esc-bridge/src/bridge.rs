//! The ESC line as the clock master's vehicle: the plant's side of the lockstep
//! contract, with the vehicle's ESCs at the end of it (the planar vehicle's two, the
//! quad's four: `sim.vehicle`).
//!
//! The loop is `runtime::clock_master::run`, the very loop of the simulated plant:
//! it takes the sample, publishes it, waits for `Command{k}` (real-time pace: until
//! t_k + `lockstep.budget_us`; free pace: for as long as it takes), judges it
//! (`common::judge::judge`), counts and records. What is the bridge's is the
//! [`EscVehicle`]: start = arming (`esc.arm_ms` of motor-stop frames before tick 0);
//! each tick maps Ω₁, Ω₂ (the quad: Ω₁…Ω₄) through the calibration, the rate limit and the arming state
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

use std::path::Path;
use std::time::Duration;

use common::config::{Config, Pace};
use common::Actuator;
use runtime::clock_master::{self, Actuation, Applied, Cause, FailsafeKind, Params, Policy, Vehicle};
use runtime::histogram::Percentiles;
use runtime::link::PlantEnd;
use runtime::link::TransportError;
use runtime::outcome::{Ending, Rejections, EXIT_OTHER, EXIT_PEER_DEAD, EXIT_PEER_STOPPED, EXIT_SIGNAL};
use runtime::realtime::sleep_until;
use runtime::record::TickRecord;
use serde::{Deserialize, Serialize};
use transports::Joining;

use crate::calibration::Calibration;
use crate::config::EscConfig;
use crate::encoding::{Encoder, Motor, Msp, MOTORS};
use crate::flight_controller::{LineEvents, MspCounts, MspFailure, MspLine, StopOutcome};
use crate::safety::{DisarmReason, EscWriter, Phase, Safety};
use crate::serial::ByteSink;
use crate::source::SensorSource;
use runtime::histogram::LatencyHistogram;
use runtime::realtime::now_ns;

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
    /// The controller's process lives but closed its ports: it left the run.
    PeerLeft,
    /// The controller said it stops.
    PeerStopped,
    /// Writing to or reading from the line failed, or the flight controller closed it.
    SerialError,
    /// The flight controller stopped answering for `esc.msp.timeout_ms`.
    DeviceSilent,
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
            Ending::PeerLeft => Self::PeerLeft,
            Ending::PeerStopped => Self::PeerStopped,
            Ending::TransportFailed => Self::TransportFailed,
            Ending::CommandsRejected => Self::CommandsRejected,
            Ending::VehicleFailed => Self::SerialError,
        }
    }

    /// What a person reads: how the run ended.
    pub fn name(self) -> &'static str {
        match self {
            Self::Completed => "completed",
            Self::Signal => "stopped by a signal",
            Self::PeerDead => "the controller died",
            Self::PeerLeft => "the controller left (its process lives, its ports closed)",
            Self::PeerStopped => "the controller stopped",
            Self::SerialError => "the line failed",
            Self::DeviceSilent => "the flight controller stopped answering",
            Self::TransportFailed => "the transport failed",
            Self::CommandsRejected => "every command rejected",
        }
    }

    /// The process exit code (the plant's codes; a serial or transport failure is 1).
    pub fn exit_code(self) -> u8 {
        match self {
            Self::Completed => 0,
            Self::Signal => EXIT_SIGNAL,
            Self::PeerDead | Self::PeerLeft => EXIT_PEER_DEAD,
            Self::PeerStopped => EXIT_PEER_STOPPED,
            Self::SerialError | Self::DeviceSilent | Self::TransportFailed | Self::CommandsRejected => EXIT_OTHER,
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
    /// The vehicle's parameters are refused.
    #[error(transparent)]
    Config(common::ConfigError),
}

/// Options of one bridge run beyond the configs.
#[derive(Debug, Clone)]
pub struct BridgeOptions {
    /// iceoryx2 instance.
    pub instance: String,
    /// Protocol version announced at start-up.
    pub version: u32,
    /// The loop's transport (iceoryx2 on this host, or Zenoh to another).
    pub transport: transports::Transport,
}

/// One row of `esc.csv`: a tick, an arming period or a final motor stop, and the frame it wrote.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EscRow {
    /// Frame index on the line (0 = first arming frame); `None`: nothing written (MSP: the
    /// window was full, the values wait or were superseded).
    pub frame: Option<u64>,
    /// Tick k, or `None` for arming and final motor-stop frames.
    pub tick: Option<u64>,
    /// Safety phase when the frame was made (`None`: a final motor-stop frame).
    pub phase: Option<Phase>,
    /// Whether command k arrived in time (false: held or none).
    pub fresh: bool,
    /// Commanded (or held) Ω₁…Ω₄ (rad/s; the planar vehicle's two first); NaN before the first
    /// command and for a motor the vehicle does not have.
    pub omega: [f64; MOTORS],
    /// Throttle fraction sent (NaN: motor stop).
    pub throttle: [f64; MOTORS],
    /// Protocol values of this row's motor commands (MSP: what was offered).
    pub value: [u32; MOTORS],
    /// MSP: whether this row's frame was acknowledged; `None` for the framings nothing answers.
    pub acked: Option<bool>,
    /// MSP: motor values read back (`MSP_MOTOR`) in this row.
    pub readback: Option<[u16; MOTORS]>,
    /// Rotor speeds the sensor source flew on after this row (rad/s): MSP: what the firmware
    /// said it drives; the framings: what was written.
    pub applied: [f64; MOTORS],
    /// Rotor speeds the board measured (`MSP_MOTOR_TELEMETRY`, rad/s) in this row; NaN where absent.
    pub speed: [f64; MOTORS],
}

/// The CSV header of the planar vehicle's `esc.csv` ([`esc_csv_header`] of 2 motors).
pub const ESC_CSV_HEADER: &str =
    "frame,tick,phase,fresh,omega1,omega2,throttle1,throttle2,value1,value2,acked,readback1,readback2,applied1,applied2,speed1,speed2";

/// The CSV header of `esc.csv` for a vehicle of `rotors` motors: each per-motor column once per
/// motor, in motor order.
pub fn esc_csv_header(rotors: usize) -> String {
    let each = |name: &str| (1..=rotors).map(|i| format!("{name}{i}")).collect::<Vec<_>>().join(",");
    format!(
        "frame,tick,phase,fresh,{},{},{},acked,{},{},{}",
        each("omega"),
        each("throttle"),
        each("value"),
        each("readback"),
        each("applied"),
        each("speed")
    )
}

impl EscRow {
    /// One CSV line of a vehicle of `rotors` motors (empty tick for arming and final frames,
    /// empty frame when none was written).
    pub fn write_csv(&self, out: &mut impl std::io::Write, rotors: usize) -> std::io::Result<()> {
        let opt = |v: Option<u64>| v.map_or(String::new(), |k| k.to_string());
        let phase = self.phase.map_or("stop", Phase::name);
        let acked = self.acked.map_or("", |a| if a { "1" } else { "0" });
        let n = rotors.min(MOTORS);
        let join = |v: &[String]| v[..n].join(",");
        let readback: Vec<String> = match self.readback {
            Some(r) => r.iter().map(u16::to_string).collect(),
            None => vec![String::new(); MOTORS],
        };
        writeln!(
            out,
            "{},{},{phase},{},{},{},{},{acked},{},{},{}",
            opt(self.frame),
            opt(self.tick),
            self.fresh as u8,
            join(&self.omega.map(|v| v.to_string())),
            join(&self.throttle.map(|v| v.to_string())),
            join(&self.value.map(|v| v.to_string())),
            join(&readback),
            join(&self.applied.map(|v| v.to_string())),
            join(&self.speed.map(|v| v.to_string())),
        )
    }
}

/// What the flight controller took, for `esc.json` (MSP only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MspReport {
    /// The framing (1 or 2).
    pub version: u8,
    /// Requests outstanding at most.
    pub window: usize,
    /// Ticks whose motor values were offered to the line (`offered` counts arming and stop too).
    pub offered_in_ticks: u64,
    /// Tick offers per second of the run's wall time (the sending rate).
    pub sending_rate_hz: f64,
    /// Acknowledged `MSP_SET_MOTOR` per second of the run's wall time: the rate at which the
    /// motors were really updated.
    pub effective_rate_hz: f64,
    /// Wall time from the first tick to the last (s).
    pub wall_s: f64,
    /// What the flight controller did with the requests.
    #[serde(flatten)]
    pub counts: MspCounts,
    /// `MSP_SET_MOTOR` written → acknowledgement seen (ns; tick resolution: the line is looked at once a tick).
    pub ack_round_trip: Percentiles,
    /// Whether the final motor stop was acknowledged.
    pub stop_acknowledged: bool,
}

/// What the bridge reports (`esc.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EscResult {
    /// How the run ended.
    pub ending: EscEnding,
    /// The vehicle the motors are (`planar` or `quad`).
    #[serde(default)]
    pub vehicle: String,
    /// How many motors it drove (motor order, 1 first).
    #[serde(default)]
    pub rotors: usize,
    /// The pace the loop ran at (`realtime` or `free`).
    pub pace: Pace,
    /// Protocol name.
    pub protocol: String,
    /// The line: a device path or `tcp:HOST:PORT`.
    #[serde(default)]
    pub endpoint: String,
    /// What the line is (a flight controller that answers, or a framing for your own MCU).
    #[serde(default)]
    pub line: String,
    /// What the flight controller said at start-up (MSP).
    #[serde(default)]
    pub board: Option<crate::board::BoardInfo>,
    /// MSP: what the flight controller took.
    #[serde(default)]
    pub msp: Option<MspReport>,
    /// Sensor source name.
    pub source: String,
    /// `--source plant`: the simulated vehicle's flight on what the board drives, measured on its
    /// truth as the plant measures a flight (Table 3 metrics; a flight more than 1 m off its path
    /// is stopped as diverged); none for a replayed source, which flies nothing.
    #[serde(default)]
    pub flight: Option<common::metrics::FlightMetrics>,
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
    /// Frames written (arming + ticks + final motor stop; MSP: every request).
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
    /// Motor-stop frames at the end (the framings; MSP sends one and waits for its acknowledgement).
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
    pub realtime: runtime::realtime::Granted,
    /// Allocations inside the tick loop after the first 100 ticks.
    pub allocations_in_loop: u64,
    /// iceoryx2 loans in the same stretch (one allocation each in iceoryx2 0.10).
    pub loans_in_loop: u64,
}

/// Outputs of a bridge run.
pub struct BridgeRun {
    /// Counts and latencies.
    pub result: EscResult,
    /// One row per arming period, tick and final stop frame.
    pub rows: Vec<EscRow>,
    /// MSP: the acknowledgement round trips.
    pub ack_rtt: Option<LatencyHistogram>,
    /// Motors of the vehicle (the columns of `esc.csv`).
    pub rotors: usize,
}

impl BridgeRun {
    /// Writes `esc.json`, `esc.csv` and (MSP) `esc_ack.hgrm` into `dir`.
    pub fn write_outputs(&self, dir: &Path) -> std::io::Result<()> {
        runtime::outcome::write_json(&dir.join("esc.json"), &self.result)?;
        if let Some(h) = &self.ack_rtt {
            h.write_hgrm(&dir.join("esc_ack.hgrm"))?;
        }
        let mut w = std::io::BufWriter::new(std::fs::File::create(dir.join("esc.csv"))?);
        use std::io::Write;
        writeln!(w, "{}", esc_csv_header(self.rotors))?;
        for r in &self.rows {
            r.write_csv(&mut w, self.rotors)?;
        }
        w.flush()
    }
}

/// What the bridge adds to a tick's record: the frame it wrote, and what the line said.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EscFrame {
    /// Frame index on the line (`None`: nothing written this tick).
    pub frame: Option<u64>,
    /// Safety phase when the frame was made.
    pub phase: Option<Phase>,
    /// Commanded (or held) Ω₁…Ω₄ (rad/s; the planar vehicle's two first); NaN before the first
    /// command and for a motor the vehicle does not have.
    pub omega: [f64; MOTORS],
    /// Throttle fraction sent (NaN: motor stop).
    pub throttle: [f64; MOTORS],
    /// Protocol values of the motor commands.
    pub value: [u32; MOTORS],
    /// MSP: the frames acknowledged during this tick.
    pub acked: crate::flight_controller::Acked,
    /// MSP: motor values read back during this tick.
    pub readback: Option<[u16; MOTORS]>,
    /// Rotor speeds the source flew on (rad/s).
    pub applied: [f64; MOTORS],
    /// Rotor speeds the board measured this tick (rad/s), NaN where absent.
    pub speed: [f64; MOTORS],
}

impl EscRow {
    /// The row of a tick's frame (`acked` is filled in once the run is over).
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
            acked: None,
            readback: f.readback,
            applied: f.applied,
            speed: f.speed,
        }
    }
}

/// Why the ESC line failed.
#[derive(Debug, thiserror::Error)]
#[error("the line failed {when}")]
pub struct SerialFailed {
    /// While arming, mid-run or at motor stop.
    when: &'static str,
    /// The system's error, or the flight controller's silence.
    #[source]
    source: MspFailure,
}

impl SerialFailed {
    fn io(when: &'static str, e: std::io::Error) -> Self {
        Self { when, source: MspFailure::Line(e) }
    }
}

/// The line the frames go on: written only (the 'D'/'P' framings for your own MCU), or
/// request and answer with a flight controller (MSP).
pub enum EscOut<S: ByteSink> {
    /// Fire and forget: one frame per tick, nothing answers.
    Framed(EscWriter<S>),
    /// MSP: flow-controlled, acknowledged, read back.
    Msp {
        /// The line (boxed: its parser's buffers make it large).
        line: Box<MspLine<S>>,
        /// The throttle range.
        enc: Msp,
        /// Offer every this many ticks.
        send_every: u32,
    },
}

impl<S: ByteSink> EscOut<S> {
    /// Frames written.
    pub fn frames(&self) -> u64 {
        match self {
            Self::Framed(w) => w.frames,
            Self::Msp { line, .. } => line.frames,
        }
    }
    /// Bytes written.
    pub fn bytes(&self) -> u64 {
        match self {
            Self::Framed(w) => w.bytes,
            Self::Msp { line, .. } => line.bytes,
        }
    }
    /// The encoder (protocol values).
    pub fn encoder(&self) -> &dyn Encoder {
        match self {
            Self::Framed(w) => w.encoder(),
            Self::Msp { enc, .. } => enc,
        }
    }
}

/// The ESC line as a vehicle: the source of samples, the calibration, the safety state and the writer.
pub struct EscVehicle<'a, S: ByteSink> {
    source: &'a mut dyn SensorSource,
    out: EscOut<S>,
    cal: &'a Calibration,
    safety: Safety,
    act: Actuator,
    /// Which vehicle the motors are (`sim.vehicle`), its motors, reference and limits.
    kind: common::vehicle::Kind,
    rotors: usize,
    path: common::vehicle::Path,
    limits: common::judge::Limits,
    /// The quad's wrench map (the wrench its four applied speeds give).
    quad: Option<common::quad::Geometry>,
    arm_frames: u64,
    /// Arming and final motor-stop frames (the tick frames are in the tick records).
    arm_rows: Vec<EscRow>,
    stop_rows: Vec<EscRow>,
    disarm: Option<(u64, DisarmReason)>,
    first_throttle: Option<u64>,
    /// MSP: frames acknowledged outside the ticks (while arming and stopping).
    arm_acked: Vec<u64>,
    serial_failed: bool,
    silent: bool,
    /// The line's failure outside a tick (while arming, at the final stop), named.
    line_error: Option<String>,
    offered: u64,
    first_tick_ns: Option<u64>,
    last_tick_ns: u64,
    stop_acked: bool,
}

const NANS: [f64; MOTORS] = [f64::NAN; MOTORS];

impl<'a, S: ByteSink> EscVehicle<'a, S> {
    /// A vehicle writing to `writer`, `esc.arm_ms` of arming first, for the vehicle of
    /// `sim.vehicle`; refused when the quad's `[quad]` fails its checks.
    pub fn new(
        cfg: &Config,
        esc: &EscConfig,
        cal: &'a Calibration,
        source: &'a mut dyn SensorSource,
        out: EscOut<S>,
    ) -> Result<Self, common::ConfigError> {
        let arm_frames = esc.arm_frames(cfg.sim.h);
        let act = Actuator::new(&cfg.plant);
        let kind = cfg.sim.vehicle;
        let (rotors, limits, quad) = match kind {
            common::vehicle::Kind::Planar => (2, common::judge::Limits::planar(&act), None),
            common::vehicle::Kind::Quad => {
                (4, common::judge::Limits::quad(&cfg.quad), Some(common::quad::Geometry::new(&cfg.quad)?))
            }
        };
        let path = common::vehicle::Path::of_config(cfg);
        Ok(Self {
            source,
            out,
            cal,
            safety: Safety::new(arm_frames, esc.max_step, rotors),
            act,
            kind,
            rotors,
            path,
            limits,
            quad,
            arm_frames,
            arm_rows: Vec::with_capacity(arm_frames as usize),
            stop_rows: Vec::with_capacity(esc.stop_frames as usize),
            disarm: None,
            first_throttle: None,
            arm_acked: Vec::with_capacity(arm_frames as usize + 2 * crate::flight_controller::MAX_WINDOW + 2),
            serial_failed: false,
            silent: false,
            line_error: None,
            offered: 0,
            first_tick_ns: None,
            last_tick_ns: 0,
            stop_acked: false,
        })
    }

    fn line_failed(&mut self, when: &'static str, e: MspFailure) -> SerialFailed {
        self.serial_failed = true;
        self.silent = matches!(e, MspFailure::Silent { .. });
        SerialFailed { when, source: e }
    }

    /// The rotor speed a protocol value stands for: 0 for a stopped motor, else the inverse calibration.
    fn omega_of_value(&self, v: u32) -> f64 {
        match &self.out {
            EscOut::Msp { enc, .. } if v > enc.lo as u32 => {
                self.cal.omega((v - enc.lo as u32) as f64 / (enc.hi - enc.lo) as f64)
            }
            _ => 0.0,
        }
    }

    /// MSP: looks at the line and offers `value` (when `offer`); what the device drives now on
    /// the vehicle's motors (0 for the others).
    #[inline]
    fn msp_step(&mut self, value: [u32; MOTORS], offer: bool) -> Result<(LineEvents, [f64; MOTORS]), MspFailure> {
        let EscOut::Msp { line, .. } = &mut self.out else {
            return Ok((LineEvents::default(), [0.0; MOTORS]));
        };
        let now = now_ns();
        let mut ev = line.poll(now)?;
        // Protocol values of MSP are 1000–2000: they fit a u16 (`Msp::value`).
        ev = ev.merge(if offer { line.offer(value.map(|v| v as u16), now)? } else { line.flush(now)? });
        let device = line.device();
        let n = self.rotors;
        let applied = device.map_or([0.0; MOTORS], |d| {
            std::array::from_fn(|i| if i < n { self.omega_of_value(d[i] as u32) } else { 0.0 })
        });
        Ok((ev, applied))
    }

    fn disarm(&mut self, k: u64, why: DisarmReason) {
        self.disarm.get_or_insert((k, why));
        self.safety.disarm();
    }

    /// The frame of one tick, written: what the ESCs were told, and the rotor speeds the source
    /// feels (the framings: the inverse calibration of what was written, 0 for a stopped motor;
    /// MSP: of what the flight controller said it drives).
    #[inline]
    fn write_tick(&mut self, k: u64, held: [f64; MOTORS]) -> Result<EscFrame, SerialFailed> {
        let phase = self.safety.phase();
        let n = self.rotors;
        let target: [f64; MOTORS] = std::array::from_fn(|i| if i < n { self.cal.throttle(held[i]) } else { f64::NAN });
        // No throttle before the first valid command, armed or not.
        let m = if held[0].is_nan() { [Motor::Stop; MOTORS] } else { self.safety.output(target) };
        let throttle = m.map(|x| match x {
            Motor::Throttle(f) => f,
            Motor::Stop => f64::NAN,
        });
        let is_throttle = matches!(m[0], Motor::Throttle(_));
        let mut f = EscFrame { phase: Some(phase), omega: held, throttle, speed: NANS, ..Default::default() };
        match &mut self.out {
            EscOut::Framed(w) => {
                f.value = w.send(m).map_err(|e| {
                    self.serial_failed = true;
                    SerialFailed::io("mid-run", e)
                })?;
                f.frame = Some(w.frames - 1);
                f.applied = m.map(|x| match x {
                    Motor::Throttle(t) => self.cal.omega(t),
                    Motor::Stop => 0.0,
                });
            }
            EscOut::Msp { enc, send_every, .. } => {
                f.value = m.map(|x| enc.value(x));
                let offer = k.is_multiple_of(*send_every as u64);
                self.offered += offer as u64;
                let (ev, applied) = self.msp_step(f.value, offer).map_err(|e| self.line_failed("mid-run", e))?;
                f.frame = ev.wrote;
                f.acked = ev.acked;
                f.readback = ev.readback;
                f.applied = applied;
                f.speed = rad_per_s(ev.rpm);
            }
        }
        if self.first_throttle.is_none() && is_throttle {
            self.first_throttle = f.frame;
        }
        Ok(f)
    }

    /// The row of one arming period (MSP: offered through the window like a tick).
    fn arming_period(&mut self, i: u64) -> Result<EscRow, SerialFailed> {
        let m = self.safety.arming_frame();
        let mut row = arming_row([0; MOTORS]);
        match &mut self.out {
            EscOut::Framed(w) => {
                row.value = w.send(m).map_err(|e| SerialFailed::io("while arming", e))?;
                row.frame = Some(i);
            }
            EscOut::Msp { enc, .. } => {
                row.value = m.map(|x| enc.value(x));
                let (ev, applied) = self.msp_step(row.value, true).map_err(|e| self.line_failed("while arming", e))?;
                row.frame = ev.wrote;
                row.readback = ev.readback;
                row.applied = applied;
                row.speed = rad_per_s(ev.rpm);
                // Which arming frames were acknowledged is known once the run is over.
                self.arm_acked.extend(ev.acked.iter());
            }
        }
        Ok(row)
    }
}

impl<S: ByteSink> EscVehicle<'_, S> {
    /// Arming: motor stop before tick 0, one every h at real-time pace, back to back at free
    /// pace; MSP: then wait until the flight controller has answered them all (up to
    /// `esc.msp.timeout_ms`), so tick 0 starts on an acknowledged motor stop.
    fn arm(&mut self, realtime: bool, period_ns: u64, stop: &dyn Fn() -> bool) -> Result<bool, SerialFailed> {
        let arm0 = runtime::realtime::now_ns() + period_ns;
        for i in 0..self.arm_frames {
            if stop() {
                return Ok(false);
            }
            if realtime {
                sleep_until(arm0 + i * period_ns);
            }
            let row = self.arming_period(i)?;
            self.arm_rows.push(row);
        }
        if let EscOut::Msp { line, enc, .. } = &mut self.out {
            let (acked, rows) = (&mut self.arm_acked, &mut self.arm_rows);
            let value = [enc.value(Motor::Stop); MOTORS];
            // The arming values that waited are written now: each write gets its row.
            let seen = |ev: LineEvents| {
                acked.extend(ev.acked.iter());
                if let Some(frame) = ev.wrote {
                    rows.push(EscRow { frame: Some(frame), ..arming_row(value) });
                }
            };
            let answered = line.settle(now_ns, seen).map_err(|e| SerialFailed { when: "while arming", source: e })?;
            if !answered {
                let ms = line.settings().timeout_ns / 1_000_000;
                return Err(SerialFailed { when: "while arming", source: MspFailure::Silent { ms } });
            }
        }
        Ok(true)
    }
}

/// A row of the arming phase with nothing written yet.
fn arming_row(value: [u32; MOTORS]) -> EscRow {
    EscRow {
        frame: None,
        tick: None,
        phase: Some(Phase::Arming),
        fresh: false,
        omega: NANS,
        throttle: NANS,
        value,
        acked: None,
        readback: None,
        applied: [0.0; MOTORS],
        speed: NANS,
    }
}

/// Rotor speeds (rad/s) of the board's rpm telemetry; NaN where absent.
#[inline]
fn rad_per_s(rpm: Option<[Option<u32>; MOTORS]>) -> [f64; MOTORS] {
    let w = |r: Option<u32>| r.map_or(f64::NAN, |r| r as f64 * std::f64::consts::PI / 30.0);
    rpm.map_or(NANS, |r| r.map(w))
}

impl<S: ByteSink> Vehicle for EscVehicle<'_, S> {
    fn kind(&self) -> common::vehicle::Kind {
        self.kind
    }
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

    /// Arming ([`EscVehicle::arm`]); a line that fails while arming ends the run before tick 0.
    fn start(&mut self, realtime: bool, period_ns: u64, stop: &dyn Fn() -> bool) -> Result<bool, SerialFailed> {
        // A line that fails while arming ends the run before tick 0, but as a run: the loop's
        // finish (motor stop where the line still takes it, STOP to the controller) and every
        // output follow, with the error named (`line_error`).
        match self.arm(realtime, period_ns, stop) {
            Ok(started) => Ok(started),
            Err(e) => {
                self.serial_failed = true;
                self.silent = matches!(e.source, MspFailure::Silent { .. });
                self.line_error = Some(runtime::outcome::error_chain(&e));
                Ok(false)
            }
        }
    }

    #[inline]
    fn sample(&mut self, k: u64, t: f64) -> common::wire::Slots {
        self.source.sample(k, t)
    }

    #[inline]
    fn reference(&self, _k: u64, t: f64) -> runtime::clock_master::Rows {
        self.path.rows(t)
    }

    fn limits(&self) -> common::judge::Limits {
        self.limits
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
        let now = now_ns();
        self.first_tick_ns.get_or_insert(now);
        self.last_tick_ns = now;
        let held = a.held.map_or(NANS, |w| std::array::from_fn(|i| if i < self.rotors { w[i] } else { f64::NAN }));
        let frame = self.write_tick(k, held)?;
        let truth = self.source.truth();
        let applied = frame.applied;
        // The wrench of the speeds the board drives, as the vehicle's own map gives it.
        let (f, torque) = match &self.quad {
            Some(g) => {
                let w = g.wrench(&applied);
                (w[0], [w[1], w[2], w[3]])
            }
            None => {
                let w = self.act.wrench(applied[0], applied[1]);
                (w.f, [0.0, w.m, 0.0])
            }
        };
        self.source.actuate(k, t, h, applied);
        let mut omega = [0.0; common::wire::MAX_ROTORS];
        omega[..MOTORS].copy_from_slice(&applied);
        Ok(Applied { omega, f, torque, truth, frame })
    }

    /// Disarm, then motor stop (the framings: `stop_frames`, paced at h at real-time pace;
    /// MSP: one stop frame, waited for); none after a failed line.
    fn finish(&mut self, ticks: u64, ending: Ending, realtime: bool, period_ns: u64) -> Result<(), SerialFailed> {
        let why = match ending {
            _ if self.serial_failed && self.silent => DisarmReason::DeviceSilent,
            _ if self.serial_failed => DisarmReason::LineFailed,
            Ending::Signal => DisarmReason::Signal,
            Ending::TransportFailed => DisarmReason::TransportFailed,
            Ending::CommandsRejected => DisarmReason::CommandsRejected,
            Ending::PeerStopped => DisarmReason::ControllerStopped,
            Ending::PeerDead | Ending::PeerLeft => DisarmReason::DeadController,
            Ending::VehicleFailed if self.silent => DisarmReason::DeviceSilent,
            Ending::VehicleFailed => DisarmReason::LineFailed,
            _ => DisarmReason::Exit,
        };
        self.disarm(ticks, why);
        if self.serial_failed {
            // A dead line takes nothing more; a silent flight controller gets one motor-stop frame
            // from the line's Drop, without waiting for an answer that does not come.
            return Ok(());
        }
        let stop_value = [self.out.encoder().value(Motor::Stop); MOTORS];
        let stop_row = |frame, acked| EscRow {
            frame: Some(frame),
            tick: None,
            phase: None,
            fresh: false,
            omega: NANS,
            throttle: NANS,
            value: stop_value,
            acked,
            readback: None,
            applied: [0.0; MOTORS],
            speed: NANS,
        };
        match &mut self.out {
            EscOut::Framed(w) => {
                let first = w.frames;
                let s0 = runtime::realtime::now_ns() + period_ns;
                let res = w.stop(|i| {
                    if realtime {
                        sleep_until(s0 + i as u64 * period_ns)
                    }
                });
                for frame in first..w.frames {
                    self.stop_rows.push(stop_row(frame, None));
                }
                res.map_err(|e| {
                    self.serial_failed = true;
                    SerialFailed::io("at motor stop", e)
                })
            }
            EscOut::Msp { line, .. } => {
                let (acked, rows) = (&mut self.arm_acked, &mut self.stop_rows);
                // Each write of the stop values gets its row, marked acknowledged (or not) with the
                // others once the run is over.
                let res = line.stop(now_ns, |ev| {
                    acked.extend(ev.acked.iter());
                    if let Some(frame) = ev.wrote {
                        rows.push(stop_row(frame, None));
                    }
                });
                // The run is over, but a board that did not take the motor stop is said by name
                // and ends the bridge with exit code 1.
                let failure = match res {
                    Ok(StopOutcome::Acknowledged) => {
                        self.stop_acked = true;
                        return Ok(());
                    }
                    Ok(StopOutcome::Silent) => MspFailure::Silent { ms: line.settings().timeout_ns / 1_000_000 },
                    Ok(StopOutcome::NotAcknowledged { tries }) => MspFailure::StopNotTaken { tries },
                    Err(e) => return Err(self.line_failed("at motor stop", e)),
                };
                self.silent = matches!(failure, MspFailure::Silent { .. });
                let e = SerialFailed { when: "at motor stop", source: failure };
                self.line_error = Some(runtime::outcome::error_chain(&e));
                self.serial_failed = true;
                Ok(())
            }
        }
    }
}

/// Runs the bridge: handshake, arming, the ticks, disarm; the writer sends motor stop on every exit path.
pub fn run<S: ByteSink>(
    cfg: &Config,
    esc: &EscConfig,
    cal: &Calibration,
    opts: &BridgeOptions,
    source: &mut dyn SensorSource,
    out: EscOut<S>,
    granted: runtime::realtime::Granted,
) -> Result<BridgeRun, BridgeError> {
    let stop = || runtime::signals::received().is_some();
    let startup = Duration::from_millis(cfg.lockstep.startup_timeout_ms);
    let j = Joining { instance: &opts.instance, version: opts.version, startup, stop: &stop };
    let vehicle = match cfg.sim.vehicle {
        common::vehicle::Kind::Planar => cfg.vehicle_info(),
        common::vehicle::Kind::Quad => cfg.quad_vehicle_info().map_err(BridgeError::Config)?,
    };
    opts.transport.connect_plant(&j, &vehicle, RunOn { cfg, esc, cal, source, out, granted })?
}

/// [`run_on`] as the loop of a connected link, whichever transport it is.
struct RunOn<'a, S: ByteSink> {
    cfg: &'a Config,
    esc: &'a EscConfig,
    cal: &'a Calibration,
    source: &'a mut dyn SensorSource,
    out: EscOut<S>,
    granted: runtime::realtime::Granted,
}

impl<S: ByteSink> transports::OnPlantLink for RunOn<'_, S> {
    type Output = Result<BridgeRun, BridgeError>;
    fn go<L: PlantEnd>(self, mut link: L) -> Self::Output {
        run_on(&mut link, self.cfg, self.esc, self.cal, self.source, self.out, self.granted)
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
    out: EscOut<S>,
    granted: runtime::realtime::Granted,
) -> Result<BridgeRun, BridgeError> {
    let source_name = source.name();
    let mut v = EscVehicle::new(cfg, esc, cal, source, out).map_err(BridgeError::Config)?;
    // No `runtime::watch::Watcher` here: its thread's start-up allocation (std's stack-overflow
    // handler copies the thread name) can land inside the loop's allocation count when the
    // machine is loaded. The reasons of a rejected run are told on stderr at the end (`cli`).
    let gauges = runtime::watch::LoopGauges::default();
    let run = clock_master::run(link, &mut v, Params::from_config(cfg), cfg, &gauges, granted)
        .map_err(BridgeError::Serial)?;
    let p = &run.result;
    let mut rows = std::mem::take(&mut v.arm_rows);
    rows.extend(run.record.iter().map(EscRow::of_tick));
    rows.append(&mut v.stop_rows);
    let msp = msp_report(&v, &run.record, &mut rows, esc);
    let is_msp = msp.is_some();
    let protocol = v.out.encoder().protocol();
    let ending = match (v.serial_failed, v.silent) {
        (true, true) => EscEnding::DeviceSilent,
        (true, false) => EscEnding::SerialError,
        _ => EscEnding::of(p.ending),
    };
    let result = EscResult {
        ending,
        vehicle: v.kind.name().to_string(),
        rotors: v.rotors,
        pace: cfg.lockstep.pace,
        protocol: protocol.name().to_string(),
        endpoint: String::new(),
        line: protocol.line_note().to_string(),
        board: None,
        msp,
        source: source_name.to_string(),
        flight: (source_name == "plant").then_some(p.metrics),
        ticks: p.ticks,
        on_time: p.on_time,
        deadline_misses: p.deadline_misses,
        stale_commands: p.stale_commands,
        rejected: p.rejected,
        frames: v.out.frames(),
        bytes: v.out.bytes(),
        arm_frames: v.arm_frames,
        first_throttle_frame: v.first_throttle,
        disarmed_at_tick: v.disarm.map(|d| d.0),
        disarm_reason: v.disarm.map(|d| d.1),
        stop_frames: if is_msp { 1 } else { esc.stop_frames },
        controller_seen_dead: p.controller_seen_dead,
        transport_error: p.transport_error.clone(),
        serial_error: run.vehicle_error.clone().or(v.line_error.clone()),
        round_trip: p.round_trip,
        wake_lateness: p.wake_lateness,
        realtime: p.realtime.clone(),
        allocations_in_loop: p.allocations_in_loop,
        loans_in_loop: p.loans_in_loop,
    };
    let ack_rtt = match &v.out {
        EscOut::Msp { line, .. } => Some(line.ack_rtt.clone()),
        EscOut::Framed(_) => None,
    };
    Ok(BridgeRun { result, rows, ack_rtt, rotors: v.rotors })
}

/// MSP: marks every row whose frame was acknowledged, and sums up what the flight controller took.
fn msp_report<S: ByteSink>(
    v: &EscVehicle<'_, S>,
    record: &[TickRecord<EscFrame>],
    rows: &mut [EscRow],
    esc: &EscConfig,
) -> Option<MspReport> {
    let EscOut::Msp { line, .. } = &v.out else {
        return None;
    };
    let acked: std::collections::HashSet<u64> = v
        .arm_acked
        .iter()
        .copied()
        .chain(record.iter().flat_map(|r| r.vehicle.acked.iter().collect::<Vec<_>>()))
        .collect();
    for r in rows.iter_mut() {
        if let (Some(f), None) = (r.frame, r.acked) {
            r.acked = Some(acked.contains(&f));
        }
    }
    let wall_s = v.first_tick_ns.map_or(0.0, |t0| v.last_tick_ns.saturating_sub(t0) as f64 * 1e-9);
    let per_s = |n: u64| if wall_s > 0.0 { n as f64 / wall_s } else { 0.0 };
    let acked_in_ticks: u64 = record.iter().map(|r| r.vehicle.acked.iter().count() as u64).sum();
    Some(MspReport {
        version: esc.msp.version,
        window: esc.msp.window,
        offered_in_ticks: v.offered,
        sending_rate_hz: per_s(v.offered),
        effective_rate_hz: per_s(acked_in_ticks),
        wall_s,
        counts: line.counts,
        ack_round_trip: line.ack_percentiles(),
        stop_acknowledged: v.stop_acked,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::encoding::{decode_stream, Protocol};
    use crate::source::PlantSource;
    use common::wire::{Command, Header, Sample, Truth, FLAG_STOP};
    use runtime::realtime::now_ns;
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
        transports::iox::IoxError::Call { what, service: "quadstep/fake/command".into(), why: None, source }.into()
    }

    impl runtime::link::Link for FakeLink {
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
                omega: [self.omega, self.omega, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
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
        EscConfig { arm_ms, stop_frames, max_step: 1.0, protocol: Protocol::Dshot600, ..EscConfig::default() }
    }

    /// One bridge loop on `link`: the result and the bytes on the line.
    fn fly(link: &mut FakeLink, cfg: &Config, esc: &EscConfig) -> (BridgeRun, Vec<u8>) {
        let cal = esc.calibration(cfg).unwrap();
        let bytes = Rc::new(RefCell::new(Vec::new()));
        let writer = EscWriter::new(esc.protocol.encoder(false), Line(bytes.clone()), esc.stop_frames);
        let mut source = PlantSource::new(cfg);
        let run = run_on(link, cfg, esc, &cal, &mut source, EscOut::Framed(writer), Default::default()).unwrap();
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
        assert_eq!(f, run.rows.iter().map(|row| [row.value[0], row.value[1]]).collect::<Vec<_>>());
        assert!(run.rows.iter().all(|row| row.value[2..] == [0, 0]), "motors 3 and 4 of the planar vehicle: stop");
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
