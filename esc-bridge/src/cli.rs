//! The bridge process's arguments and entry point, shared by the `quadstep-esc`
//! binary and the test build `quadstep-esc-under-test`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use common::config::Pace;
use common::run::{EXIT_CONFIG, EXIT_OTHER, EXIT_STARTUP};
use common::Config;

use crate::bridge::{run, BridgeError, BridgeOptions};
use crate::config::EscFile;
use crate::encoding::Protocol;
use crate::safety::EscWriter;
use crate::serial::{fits, SerialPort};
use crate::source::{PlantSource, ReplaySource, SensorSource};

/// Arguments of the bridge process.
#[derive(Debug, Clone, Args)]
pub struct EscArgs {
    /// iceoryx2 instance shared with the controller (the plant's side of quadstep/<instance>/…).
    #[arg(long)]
    pub instance: String,
    /// Serial device of the ESC link, e.g. /dev/ttyUSB0 (or a pseudo-terminal's slave).
    #[arg(long)]
    pub serial: PathBuf,
    /// Baud rate of the serial line.
    #[arg(long, default_value_t = 115_200)]
    pub baud: u32,
    /// The bridge's own TOML file (`[esc]`, `[esc.calibration]`).
    #[arg(long)]
    pub esc_config: Option<PathBuf>,
    /// Protocol, overriding esc.protocol: dshot150, dshot300, dshot600, msp, pwm, oneshot125.
    #[arg(long)]
    pub protocol: Option<String>,
    /// Sensor source: plant (simulated, bench test with props off) or replay (needs --replay DIR).
    #[arg(long, default_value = "plant")]
    pub source: String,
    /// Recorded run folder for --source replay (samples.csv, else trace.csv).
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// The quadstep TOML config (h, plant limits, failsafe, lockstep, realtime).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one quadstep config field (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Folder for esc.json and esc.csv.
    #[arg(long, default_value = ".")]
    pub out: PathBuf,
    /// Protocol version to announce (tests of the refusal).
    #[arg(long, hide = true, default_value_t = common::wire::PROTOCOL_VERSION)]
    pub protocol_version: u32,
}

fn fail(code: u8, msg: impl std::fmt::Display) -> ExitCode {
    eprintln!("quadstep-esc: {msg}");
    ExitCode::from(code)
}

/// Runs the bridge process; prints errors to stderr and returns the exit code.
pub fn main(args: EscArgs) -> ExitCode {
    common::signals::install();
    let mut cfg = match Config::load(args.config.as_deref(), &args.sets) {
        Ok(c) => c,
        Err(e) => return fail(EXIT_CONFIG, e),
    };
    cfg.lockstep.pace = pace(&cfg, &args);
    if cfg.lockstep.pace == Pace::Free {
        eprintln!(
            "quadstep-esc: free pace: frames as fast as the controller answers, not one every {} s \
             (for tests and bench-top checks of the encoders, not for ESCs on a vehicle)",
            cfg.sim.h
        );
    }
    let mut esc = match EscFile::load(args.esc_config.as_deref()) {
        Ok(f) => f.esc,
        Err(e) => return fail(EXIT_CONFIG, e),
    };
    if let Some(p) = &args.protocol {
        match Protocol::parse(p) {
            Some(p) => esc.protocol = p,
            None => {
                return fail(
                    EXIT_CONFIG,
                    format!("--protocol `{p}`: allowed are dshot150, dshot300, dshot600, msp, pwm, oneshot125"),
                )
            }
        }
        if let Err(e) = esc.validate() {
            return fail(EXIT_CONFIG, e);
        }
    }
    let cal = match esc.calibration(&cfg.plant) {
        Ok(c) => c,
        Err(e) => return fail(EXIT_CONFIG, e),
    };
    if crate::serial::speed_of(args.baud).is_none() {
        return fail(EXIT_CONFIG, crate::serial::SerialError::Baud(args.baud));
    }
    let enc = esc.protocol.encoder(esc.bidirectional);
    if !fits(args.baud, enc.frame_len(), 1.0 / cfg.sim.h) {
        return fail(
            EXIT_CONFIG,
            format!(
                "--baud {}: carries {} bytes/s (8N1), but {} needs {} bytes × {:.0} Hz = {:.0} bytes/s; raise --baud",
                args.baud,
                args.baud / 10,
                esc.protocol.name(),
                enc.frame_len(),
                1.0 / cfg.sim.h,
                enc.frame_len() as f64 / cfg.sim.h
            ),
        );
    }
    let mut source: Box<dyn SensorSource> = match (args.source.as_str(), &args.replay) {
        ("plant", None) => Box::new(PlantSource::new(&cfg)),
        ("replay", Some(dir)) => match ReplaySource::load(dir, cfg.sim.h) {
            Ok(r) => Box::new(r),
            Err(e) => return fail(EXIT_CONFIG, e),
        },
        ("replay", None) => return fail(EXIT_CONFIG, "--source replay needs --replay DIR"),
        ("plant", Some(_)) => return fail(EXIT_CONFIG, "--replay DIR needs --source replay"),
        (s, _) => return fail(EXIT_CONFIG, format!("--source `{s}`: allowed are plant, replay")),
    };
    // The line first: a bad device fails before anything else, and from here on every exit
    // path sends motor stop (the writer's Drop).
    let port = match SerialPort::open(&args.serial, args.baud) {
        Ok(p) => p,
        Err(e) => return fail(EXIT_STARTUP, e),
    };
    let writer = EscWriter::new(enc, port, esc.stop_frames);
    let granted = match common::rt::setup(&cfg.realtime, cfg.realtime.plant_core) {
        Ok(g) => g,
        Err(e) => return fail(EXIT_STARTUP, e),
    };
    let opts = BridgeOptions { instance: args.instance.clone(), version: args.protocol_version };
    match run(&cfg, &esc, &cal, &opts, &mut *source, writer, granted) {
        Ok(r) => {
            if let Err(e) = r.write_outputs(&args.out) {
                return fail(EXIT_OTHER, format!("writing results into {}: {e}", args.out.display()));
            }
            let end = r.result.ending;
            if end == crate::bridge::EscEnding::PeerDead {
                eprintln!(
                    "quadstep-esc: the controller on instance `{}` died; motors stopped, results written",
                    args.instance
                );
            }
            if end == crate::bridge::EscEnding::SerialError {
                eprintln!("quadstep-esc: writing to {} failed; results written", args.serial.display());
            }
            if let Some(e) = &r.result.transport_error {
                eprintln!("quadstep-esc: the transport failed mid-run: {e}; motors stopped, results written");
            }
            if end == crate::bridge::EscEnding::CommandsRejected {
                eprintln!(
                    "quadstep-esc: no valid command for {} ms, every answer rejected ({}); motors stopped, results written",
                    cfg.lockstep.startup_timeout_ms,
                    common::watch::reasons(&r.result.rejected)
                );
            }
            ExitCode::from(end.exit_code())
        }
        Err(BridgeError::Transport(e)) => fail(EXIT_STARTUP, e),
        Err(e) => fail(EXIT_OTHER, e),
    }
}

/// The pace of the bridge: `lockstep.pace`, but free only when the bridge's own command line asks
/// for it (`--set lockstep.pace=free`). Real ESCs need the real-time pace, and a run folder's
/// `config.toml` from `quadstep fly --pace free` says `pace = "free"`: given as `--config`, it
/// keeps the real-time pace the bridge always had (with a note on stderr).
pub fn pace(cfg: &Config, args: &EscArgs) -> Pace {
    let asked = args
        .sets
        .iter()
        .any(|s| s.split_once('=').is_some_and(|(k, _)| matches!(k.trim(), "lockstep.pace" | "lockstep")));
    if cfg.lockstep.pace == Pace::Free && !asked {
        eprintln!(
            "quadstep-esc: lockstep.pace = \"free\" of {} ignored: the bridge runs at real-time pace unless its \
             command line says --set lockstep.pace=free",
            args.config.as_deref().map_or("the config".into(), |p| p.display().to_string())
        );
        return Pace::Realtime;
    }
    cfg.lockstep.pace
}

#[derive(clap::Parser)]
#[command(
    name = "quadstep-esc",
    version,
    about = "quadstep ESC bridge: the plant's side of the loop, driving real ESCs"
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
        let cfg = Config::load(args.config.as_deref(), &args.sets).unwrap();
        pace(&cfg, &args)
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
