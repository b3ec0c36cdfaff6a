//! The bridge process's arguments and entry point, shared by the `quadstep-esc`
//! binary and the test build `quadstep-esc-under-test`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, ValueEnum};
use common::config::Pace;
use common::{Config, ConfigError};
use runtime::outcome::{EXIT_CONFIG, EXIT_OTHER, EXIT_STARTUP};
use runtime::realtime::RealtimeRefused;

use crate::board::{BoardError, BoardInfo};
use crate::bridge::{run, BridgeError, BridgeOptions, BridgeRun, EscEnding, EscOut};
use crate::calibration::{Calibration, CalibrationError};
use crate::config::{EscConfig, EscConfigError, EscFile};
use crate::encoding::{Encoder, Msp, Protocol, MOTORS};
use crate::flight_controller::MspLine;
use crate::safety::EscWriter;
use crate::serial::{fits, Endpoint, Port, SerialError, DEFAULT_BAUD};
use crate::source::{PlantSource, QuadSource, ReplayError, ReplaySource, SensorSource};

/// Arguments of the bridge process.
#[derive(Debug, Clone, Args)]
pub struct EscArgs {
    /// iceoryx2 instance shared with the controller (the plant's side of quadstep/<instance>/…).
    #[arg(long, value_parser = common::wire::parse_instance)]
    pub instance: String,
    /// The line: a serial device (/dev/ttyACM0, a pseudo-terminal's slave) or tcp:HOST:PORT
    /// (Betaflight SITL's UART1 is tcp:127.0.0.1:5761; ser2net; a Wi-Fi serial bridge).
    #[arg(long, value_name = "PATH|tcp:HOST:PORT")]
    pub serial: String,
    /// Baud rate of a serial device (default 115200; not for tcp:).
    #[arg(long)]
    pub baud: Option<u32>,
    /// The bridge's own TOML file (`[esc]`, `[esc.calibration]`, `[esc.msp]`).
    #[arg(long)]
    pub esc_config: Option<PathBuf>,
    /// Protocol, overriding esc.protocol: msp (the default: a flight controller, request and
    /// answer); dshot150/300/600, pwm, oneshot125 are framings for your own MCU that nothing answers.
    #[arg(long)]
    pub protocol: Option<Protocol>,
    /// Sensor source.
    #[arg(long, value_enum, default_value_t = SourceKind::Plant)]
    pub source: SourceKind,
    /// Recorded run folder for --source replay (samples.csv, else trace.csv).
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// The quadstep config (h, plant limits, failsafe, lockstep, realtime): `--config FILE`, `--set KEY=VALUE`.
    #[command(flatten)]
    pub cfg: common::config::ConfigArgs,
    /// Folder for esc.json, esc.csv, esc_ack.hgrm and config.toml (created if missing; default
    /// runs/<UTC time>-esc-<instance>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Protocol version to announce (tests of the refusal).
    #[arg(long, hide = true, default_value_t = common::wire::PROTOCOL_VERSION)]
    pub protocol_version: u32,
    /// The live view (`--live HOST:PORT`, `--live-rate HZ`).
    #[command(flatten)]
    pub live: live::LiveArgs,
    /// The transport (`--transport iceoryx2|zenoh`, `--listen`/`--connect ENDPOINT`, `--scout`).
    #[command(flatten)]
    pub transport: transports::TransportArgs,
}

/// Where the samples the controller sees come from (`--source`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
#[value(rename_all = "lowercase")]
pub enum SourceKind {
    /// The simulated plant, flown on what the board acknowledged or read back (MSP) or on what was
    /// written (the framings): a bench test with props off.
    Plant,
    /// A recorded run (needs --replay DIR).
    Replay,
}

/// Why the bridge stops before or after its run; [`EscProcError::exit_code`] is its exit code.
#[derive(Debug, thiserror::Error)]
pub enum EscProcError {
    /// The quadstep config is refused.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The transport flags are refused.
    #[error(transparent)]
    Transport(#[from] transports::TransportArgError),
    /// `esc.toml` is refused.
    #[error(transparent)]
    EscConfig(#[from] EscConfigError),
    /// The calibration table is refused.
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
    /// The serial line: an unknown baud rate, or the device cannot be opened or set up. (Its
    /// message already names its cause, so it is shown, not chained.)
    #[error("{0}")]
    Serial(SerialError),
    /// The line is too slow for one frame per tick.
    #[error(
        "--baud {baud}: carries {} bytes/s (8N1), but {} needs {frame_len} bytes × {:.0} Hz = {:.0} bytes/s; raise --baud",
        baud / 10,
        protocol.name(),
        1.0 / h,
        *frame_len as f64 / h
    )]
    BaudTooSlow {
        /// The baud rate.
        baud: u32,
        /// The protocol.
        protocol: Protocol,
        /// Bytes of one frame.
        frame_len: usize,
        /// The tick period (s).
        h: f64,
    },
    /// The flight controller was refused at start-up.
    #[error(transparent)]
    Board(#[from] BoardError),
    /// The output folder cannot be created.
    #[error("--out {}: cannot create the folder", dir.display())]
    OutDir {
        /// The folder.
        dir: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
    /// The recorded run cannot be replayed. (Its message already names its cause.)
    #[error("{0}")]
    Replay(ReplayError),
    /// `--source replay` without a folder.
    #[error("--source replay needs --replay DIR")]
    ReplayNeedsDir,
    /// A folder without `--source replay`.
    #[error("--replay DIR needs --source replay")]
    ReplayNeedsSource,
    /// The real-time set-up was refused while `realtime.required`.
    #[error(transparent)]
    RealtimeSetup(RealtimeRefused),
    /// The loop failed to start (the transport) or the line failed while arming.
    #[error(transparent)]
    Run(#[from] BridgeError),
    /// The live view was asked for and could not start.
    #[error(transparent)]
    Live(#[from] live::LiveError),
    /// The results could not be written.
    #[error("writing results into {}", dir.display())]
    Outputs {
        /// The folder.
        dir: PathBuf,
        /// What failed.
        #[source]
        source: std::io::Error,
    },
}

impl EscProcError {
    /// 2 for a bad config, esc.toml, calibration or argument; 4 for a start-up refusal (the
    /// serial device, the real-time set-up, the transport); in the handshake, 5 for a signal and 3
    /// for a controller gone, as the plant's; else 1.
    pub fn exit_code(&self) -> u8 {
        match self {
            Self::Config(_)
            | Self::Transport(_)
            | Self::EscConfig(_)
            | Self::Calibration(_)
            | Self::Serial(SerialError::Baud(_) | SerialError::Endpoint(_) | SerialError::BaudOnTcp { .. })
            | Self::BaudTooSlow { .. }
            | Self::Replay(_)
            | Self::ReplayNeedsDir
            | Self::ReplayNeedsSource => EXIT_CONFIG,
            Self::Run(BridgeError::Config(_)) => EXIT_CONFIG,
            // The handshake's endings as the plant's (PROTOCOL.md §5): a signal, a controller gone.
            Self::Run(BridgeError::Transport(t)) => t.startup_exit(),
            Self::Serial(_) | Self::Board(_) | Self::RealtimeSetup(_) => EXIT_STARTUP,
            Self::Run(_) | Self::Outputs { .. } | Self::OutDir { .. } | Self::Live(_) => EXIT_OTHER,
        }
    }
}

/// Runs the bridge process; prints errors to stderr and returns the exit code.
pub fn main(args: EscArgs) -> ExitCode {
    runtime::signals::install();
    match run_process(&args) {
        Ok(end) => ExitCode::from(end.exit_code()),
        Err(e) => {
            eprintln!("quadstep-esc: {}", runtime::outcome::error_chain(&e));
            ExitCode::from(e.exit_code())
        }
    }
}

/// Checks everything that can be checked before the line is opened (configs, calibration, baud
/// rate, source), opens the line, sets up real time, runs the loop and writes the results.
fn run_process(args: &EscArgs) -> Result<EscEnding, EscProcError> {
    let cfg = load_config(args)?;
    let transport = args.transport.choice(runtime::link::Role::Plant)?;
    transports::check_faults(&cfg, &transport).map_err(EscProcError::Config)?;
    let (esc, cal) = load_esc(args, &cfg)?;
    let endpoint = Endpoint::parse(&args.serial).map_err(EscProcError::Serial)?;
    let enc = line_encoder(args, &endpoint, &esc, cfg.sim.h)?;
    let mut source = open_source(args, &cfg)?;
    // The folder before the flight, with its config: a run is never lost to a missing --out, and
    // the folder says what was flown.
    let out_dir = args.out.clone().unwrap_or_else(|| runtime::outcome::stamped_dir(&format!("esc-{}", args.instance)));
    runtime::outcome::write_config_once(&out_dir, &cfg)
        .map_err(|source| EscProcError::OutDir { dir: out_dir.clone(), source })?;
    // The line first: a bad device fails before anything else, and from here on every exit
    // path sends motor stop (the writer's Drop).
    let baud = if endpoint.is_tcp() { args.baud } else { Some(args.baud.unwrap_or(DEFAULT_BAUD)) };
    let mut port = Port::open(&endpoint, baud).map_err(EscProcError::Serial)?;
    let (out, board) = if esc.protocol == Protocol::Msp {
        let mut set = esc.msp.settings();
        let timeout = std::time::Duration::from_millis(cfg.lockstep.startup_timeout_ms);
        let rotors = rotors_of(&cfg);
        let board = crate::board::probe(&mut port, set.version, timeout, &endpoint.to_string(), rotors, esc.msp.range)?;
        set.telemetry = board.dshot_telemetry == Some(true);
        let enc = Msp { lo: board.range[0], hi: board.range[1] };
        let line = MspLine::new(port, set, enc.lo, rotors);
        (EscOut::Msp { line: Box::new(line), enc, send_every: esc.msp.send_every }, Some(board))
    } else {
        (EscOut::Framed(EscWriter::new(enc, port, esc.stop_frames)), None)
    };
    print_start(args, &cfg, &esc, &endpoint, board.as_ref());
    // Before the real-time set-up: the live thread keeps the normal policy and the whole mask.
    let _live = args.live.start("quadstep-esc", &args.instance, &cfg)?;
    let granted =
        runtime::realtime::setup(&cfg.realtime, cfg.realtime.plant_core).map_err(EscProcError::RealtimeSetup)?;
    let opts = BridgeOptions { instance: args.instance.clone(), version: args.protocol_version, transport };
    let mut r = run(&cfg, &esc, &cal, &opts, &mut *source, out, granted)?;
    r.result.endpoint = endpoint.to_string();
    r.result.board = board;
    r.write_outputs(&out_dir).map_err(|source| EscProcError::Outputs { dir: out_dir.clone(), source })?;
    report_ending(args, &cfg, &r);
    print_summary(&r, &out_dir);
    Ok(r.result.ending)
}

/// The start line on stderr: the line, the board, the pace.
fn print_start(args: &EscArgs, cfg: &Config, esc: &EscConfig, endpoint: &Endpoint, board: Option<&BoardInfo>) {
    let pace = match cfg.lockstep.pace {
        Pace::Realtime => "real time",
        Pace::Free => "free pace",
    };
    let line = match board {
        Some(b) => format!(
            "{} {} (MSP API {}, {} motors, throttle {}–{} from the {}, {}, disarmed), MSP v{}, window {}",
            endpoint,
            b.variant,
            b.api_version,
            b.motor_count.map_or("?".into(), |n| n.to_string()),
            b.range[0],
            b.range[1],
            if b.range_from == "board" { "board" } else { "esc.toml" },
            if b.dshot_telemetry == Some(true) { "rpm telemetry" } else { "no rpm telemetry" },
            esc.msp.version,
            esc.msp.window
        ),
        None => format!("{endpoint} {} (a framing for your own MCU: nothing acknowledges it)", esc.protocol.name()),
    };
    let vehicle = match cfg.sim.vehicle {
        common::vehicle::Kind::Planar => "the planar vehicle on motors 1-2",
        common::vehicle::Kind::Quad => "the quad on motors 1-4 (Betaflight's quad X order)",
    };
    eprintln!(
        "quadstep-esc: instance {}, line {line}; {vehicle}; {pace}, h = {} s, source {}; waiting for the controller",
        args.instance,
        cfg.sim.h,
        match args.source {
            SourceKind::Plant => "plant",
            SourceKind::Replay => "replay",
        }
    );
}

/// The end-of-run summary on stderr: ticks, and what the device took.
fn print_summary(r: &BridgeRun, out: &std::path::Path) {
    let x = &r.result;
    let ms = |ns: u64| ns as f64 / 1e6;
    let mut s = format!(
        "quadstep-esc: {}: {} ticks, {} on time, {} missed; {} frames ({} bytes) on the line",
        x.ending.name(),
        x.ticks,
        x.on_time,
        x.deadline_misses,
        x.frames,
        x.bytes
    );
    if let Some(m) = &x.msp {
        s += &format!(
            "\n  flight controller: {} MSP_SET_MOTOR sent, {} acknowledged, {} refused, {} superseded, {} unanswered; \
             motors updated at {:.1} Hz (offered at {:.1} Hz); acknowledgement p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms\n  \
             read-back: {} answered of {} asked, {} equal, {} lagging, {} unacknowledged, {} off, {} differing; {} garbage bytes, {} bad checksums; \
             final motor stop {}",
            m.counts.set_motor_sent,
            m.counts.acknowledged,
            m.counts.refused,
            m.counts.superseded,
            m.counts.unanswered,
            m.effective_rate_hz,
            m.sending_rate_hz,
            ms(m.ack_round_trip.p50),
            ms(m.ack_round_trip.p99),
            ms(m.ack_round_trip.max),
            m.counts.readbacks,
            m.counts.readbacks_sent,
            m.counts.readback_equal,
            m.counts.readback_lagging,
            m.counts.readback_unacknowledged,
            m.counts.readback_off,
            m.counts.readback_differs,
            m.counts.garbage_bytes,
            m.counts.bad_checksums,
            if m.stop_acknowledged { "acknowledged" } else { "NOT acknowledged" }
        );
    }
    eprintln!("{s}\n  results in {}", out.display());
}

/// The quadstep config, loaded once, at the bridge's pace ([`pace`]).
fn load_config(args: &EscArgs) -> Result<Config, EscProcError> {
    let mut cfg = args.cfg.load()?;
    // A rotor fault or a gust acts on the simulated vehicle, and scaled noise needs its truth: here
    // they would be silently ignored.
    use common::faults::FaultKind as K;
    if let Some((i, f)) = cfg
        .faults
        .iter()
        .enumerate()
        .find(|(_, f)| matches!(f.kind, K::RotorLoss | K::RotorStop | K::Gust | K::SensorNoise))
    {
        return Err(EscProcError::Config(ConfigError::Field {
            field: format!("faults[{i}].kind"),
            message: format!(
                "{} acts on the simulated plant only; quadstep-esc takes sensor_stuck, sensor_drift, \
                 sensor_bias, sensor_dropout, the link and the controller faults",
                f.kind.name()
            ),
        }));
    }
    if cfg.lockstep.speed != 1.0 {
        return Err(EscProcError::Config(ConfigError::Field {
            field: "lockstep.speed".into(),
            message: format!("real ESCs run at speed 1 only, got {}", cfg.lockstep.speed),
        }));
    }
    cfg.lockstep.pace = pace(&cfg, args);
    if cfg.lockstep.pace == Pace::Free {
        eprintln!(
            "quadstep-esc: free pace: frames as fast as the controller answers, not one every {} s \
             (for tests and bench-top checks of the encoders, not for ESCs on a vehicle)",
            cfg.sim.h
        );
    }
    Ok(cfg)
}

/// `esc.toml` with `--protocol` applied (and checked again), and its calibration for the plant.
fn load_esc(args: &EscArgs, cfg: &Config) -> Result<(EscConfig, Calibration), EscProcError> {
    let mut esc = EscFile::load(args.esc_config.as_deref())?.esc;
    if let Some(p) = args.protocol {
        esc.protocol = p;
        esc.validate()?;
    }
    if cfg.sim.vehicle == common::vehicle::Kind::Quad && !esc.protocol.answers() {
        return Err(EscProcError::Config(ConfigError::Field {
            field: "esc.protocol".into(),
            message: format!(
                "{}: the 'D' and 'P' framings carry two motors; the quad's four go to a flight controller over msp",
                esc.protocol.name()
            ),
        }));
    }
    let cal = esc.calibration(cfg)?;
    Ok((esc, cal))
}

/// The protocol's encoder, once the baud rate is known to termios and carries a frame per tick
/// (the fire-and-forget framings only: MSP waits for each answer, so the line paces itself).
fn line_encoder(
    args: &EscArgs,
    endpoint: &Endpoint,
    esc: &EscConfig,
    h: f64,
) -> Result<Box<dyn Encoder>, EscProcError> {
    let enc = esc.protocol.encoder(esc.bidirectional);
    if endpoint.is_tcp() {
        if let Some(baud) = args.baud {
            return Err(EscProcError::Serial(SerialError::BaudOnTcp { baud, endpoint: endpoint.to_string() }));
        }
        return Ok(enc);
    }
    let baud = args.baud.unwrap_or(DEFAULT_BAUD);
    if crate::serial::speed_of(baud).is_none() {
        return Err(EscProcError::Serial(SerialError::Baud(baud)));
    }
    if !esc.protocol.answers() && !fits(baud, enc.frame_len(), 1.0 / h) {
        return Err(EscProcError::BaudTooSlow { baud, protocol: esc.protocol, frame_len: enc.frame_len(), h });
    }
    Ok(enc)
}

/// The motors of the config's vehicle: the planar vehicle's two, the quad's four.
fn rotors_of(cfg: &Config) -> usize {
    match cfg.sim.vehicle {
        common::vehicle::Kind::Planar => 2,
        common::vehicle::Kind::Quad => MOTORS,
    }
}

/// The samples the controller sees: the simulated plant (the config's vehicle), or a recorded run.
fn open_source(args: &EscArgs, cfg: &Config) -> Result<Box<dyn SensorSource>, EscProcError> {
    let quad = cfg.sim.vehicle == common::vehicle::Kind::Quad;
    match (args.source, &args.replay) {
        (SourceKind::Plant, None) if quad => Ok(Box::new(QuadSource::new(cfg)?)),
        (SourceKind::Replay, _) if quad => Err(EscProcError::Config(ConfigError::Field {
            field: "sim.vehicle".into(),
            message: "--source replay reads the planar vehicle's recorded states; the quad flies on --source plant"
                .into(),
        })),
        (SourceKind::Plant, None) => Ok(Box::new(PlantSource::new(cfg))),
        (SourceKind::Replay, Some(dir)) => {
            Ok(Box::new(ReplaySource::load(dir, cfg.sim.h).map_err(EscProcError::Replay)?))
        }
        (SourceKind::Replay, None) => Err(EscProcError::ReplayNeedsDir),
        (SourceKind::Plant, Some(_)) => Err(EscProcError::ReplayNeedsSource),
    }
}

/// Says on stderr how a run that wrote its results ended, when not by completing.
fn report_ending(args: &EscArgs, cfg: &Config, r: &BridgeRun) {
    let end = r.result.ending;
    if end == EscEnding::PeerDead {
        eprintln!("quadstep-esc: the controller on instance `{}` died; motors stopped, results written", args.instance);
    }
    if end == EscEnding::PeerLeft {
        eprintln!(
            "quadstep-esc: the controller on instance `{}` closed its ports (its process lives on); motors stopped, \
             results written",
            args.instance
        );
    }
    if end == EscEnding::SerialError {
        let why = r.result.serial_error.as_deref().unwrap_or("the line failed");
        eprintln!("quadstep-esc: {}: {why}; motors stopped where the line still took it, results written", args.serial);
    }
    if end == EscEnding::DeviceSilent {
        let why = r.result.serial_error.as_deref().unwrap_or("the flight controller stopped answering");
        eprintln!("quadstep-esc: {}: {why}; disarmed, results written", args.serial);
    }
    if let Some(e) = &r.result.transport_error {
        eprintln!("quadstep-esc: the transport failed mid-run: {e}; motors stopped, results written");
    }
    if end == EscEnding::CommandsRejected {
        eprintln!(
            "quadstep-esc: no valid command for {} ms, every answer rejected ({}); motors stopped, results written",
            cfg.lockstep.startup_timeout_ms,
            runtime::watch::reasons(&r.result.rejected)
        );
    }
}

/// The pace of the bridge: `lockstep.pace`, but free only when the bridge's own command line asks
/// for it (`--set lockstep.pace=free`). Real ESCs need the real-time pace, and a run folder's
/// `config.toml` from `quadstep fly --pace free` says `pace = "free"`: given as `--config`, it
/// keeps the real-time pace the bridge always had (with a note on stderr).
pub fn pace(cfg: &Config, args: &EscArgs) -> Pace {
    let asked = args.cfg.sets_key("lockstep.pace");
    if cfg.lockstep.pace == Pace::Free && !asked {
        eprintln!(
            "quadstep-esc: lockstep.pace = \"free\" of {} ignored: the bridge runs at real-time pace unless its \
             command line says --set lockstep.pace=free",
            args.cfg.config.as_deref().map_or("the config".into(), |p| p.display().to_string())
        );
        return Pace::Realtime;
    }
    cfg.lockstep.pace
}

#[derive(clap::Parser)]
#[command(
    name = "quadstep-esc",
    version,
    about = "quadstep ESC bridge: the plant's side of the loop, driving the motors through a flight controller (MSP) or a framing for your own MCU"
)]
struct Cli {
    #[command(flatten)]
    args: EscArgs,
}

/// Parses the process's arguments and runs the bridge (the whole `main` of a bridge binary).
pub fn main_from_env() -> ExitCode {
    use clap::Parser;
    main(Cli::parse().args)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    fn pace_of(extra: &[&str]) -> Pace {
        let mut argv = vec!["quadstep-esc", "--instance", "i", "--serial", "/dev/null"];
        argv.extend(extra);
        let args = Cli::try_parse_from(argv).unwrap().args;
        let cfg = args.cfg.load().unwrap();
        pace(&cfg, &args)
    }

    #[test]
    fn protocol_and_source_are_typed_and_a_bad_one_is_named_with_the_allowed_values() {
        let parse = |extra: &[&str]| {
            let mut argv = vec!["quadstep-esc", "--instance", "i", "--serial", "/dev/null"];
            argv.extend(extra);
            Cli::try_parse_from(argv).map(|c| c.args)
        };
        let a = parse(&["--protocol", "oneshot125", "--source", "replay"]).unwrap();
        assert_eq!((a.protocol, a.source), (Some(Protocol::Oneshot125), SourceKind::Replay));
        assert_eq!(parse(&[]).unwrap().source, SourceKind::Plant);
        for p in Protocol::ALL {
            assert_eq!(parse(&["--protocol", p.name()]).unwrap().protocol, Some(p));
        }
        let e = parse(&["--protocol", "dshot1200"]).unwrap_err();
        assert_eq!(e.exit_code(), i32::from(EXIT_CONFIG));
        let e = e.to_string();
        assert!(e.contains("--protocol") && e.contains("dshot150, dshot300, dshot600, msp, pwm, oneshot125"), "{e}");
        let e = parse(&["--source", "sim"]).unwrap_err().to_string();
        assert!(e.contains("--source") && e.contains("plant, replay"), "{e}");
    }

    #[test]
    fn the_exit_code_follows_from_the_error() {
        let baud = EscProcError::Serial(SerialError::Baud(12345));
        assert_eq!(baud.exit_code(), EXIT_CONFIG);
        let tty = EscProcError::Serial(SerialError::NotATty { path: "/dev/null".into() });
        assert_eq!(tty.exit_code(), EXIT_STARTUP);
        let slow = EscProcError::BaudTooSlow { baud: 115_200, protocol: Protocol::Msp, frame_len: 22, h: 0.001 };
        assert_eq!(slow.exit_code(), EXIT_CONFIG);
        assert_eq!(
            slow.to_string(),
            "--baud 115200: carries 11520 bytes/s (8N1), but msp needs 22 bytes × 1000 Hz = 22000 bytes/s; raise --baud"
        );
        // The handshake ends as the plant's does: a signal 5, a controller gone 3, else 4.
        use runtime::link::TransportError as T;
        let hs = |e: T| EscProcError::Run(BridgeError::Transport(e)).exit_code();
        assert_eq!(hs(T::Interrupted), runtime::outcome::EXIT_SIGNAL);
        assert_eq!(
            hs(T::PeerDiedInHandshake { peer: "controller", pid: 7, instance: "i".into() }),
            runtime::outcome::EXIT_PEER_DEAD
        );
        assert_eq!(
            hs(T::PeerLeftInHandshake { peer: "controller", pid: 7, instance: "i".into() }),
            runtime::outcome::EXIT_PEER_DEAD
        );
        let out = EscProcError::Outputs { dir: "/x".into(), source: std::io::Error::other("disk full") };
        assert_eq!(
            (out.exit_code(), runtime::outcome::error_chain(&out).as_str()),
            (EXIT_OTHER, "writing results into /x: disk full")
        );
        let cfg = EscProcError::from(Config::load(Some(std::path::Path::new("/nonexistent.toml")), &[]).unwrap_err());
        assert_eq!(cfg.exit_code(), EXIT_CONFIG);
        assert!(
            runtime::outcome::error_chain(&cfg).starts_with("cannot read config file /nonexistent.toml: "),
            "{}",
            runtime::outcome::error_chain(&cfg)
        );
    }

    #[test]
    fn the_pace_is_real_time_unless_the_command_line_asks_for_free() {
        assert_eq!(pace_of(&[]), Pace::Realtime, "the default, what real ESCs need");
        assert_eq!(pace_of(&["--set", "lockstep.pace=free"]), Pace::Free);
        assert_eq!(pace_of(&["--set", "lockstep.pace=realtime"]), Pace::Realtime);
        // A run folder's config.toml of a free-pace flight does not make the bridge run free.
        let p = std::env::temp_dir().join(format!("esc-pace-{}.toml", std::process::id()));
        std::fs::write(&p, "[lockstep]\npace = \"free\"\n").unwrap();
        let file = p.to_str().unwrap();
        assert_eq!(pace_of(&["--config", file]), Pace::Realtime);
        assert_eq!(pace_of(&["--config", file, "--set", "lockstep.pace=free"]), Pace::Free);
        let _ = std::fs::remove_file(&p);
    }
}
