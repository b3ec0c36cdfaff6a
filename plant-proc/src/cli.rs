//! The plant process's arguments and entry point, shared by the `plant-proc`
//! binary and the launcher's `quadstep plant` role.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use common::ConfigError;
use runtime::outcome::{Ending, EXIT_CONFIG, EXIT_OTHER, EXIT_STARTUP};
use runtime::realtime::RealtimeRefused;

use crate::process::{run, write_outputs, PlantError, PlantOptions};

/// Arguments of the plant process.
#[derive(Debug, Clone, Args)]
pub struct PlantArgs {
    /// iceoryx2 instance shared with the controller (services quadstep/<instance>/…).
    #[arg(long, value_parser = common::wire::parse_instance)]
    pub instance: String,
    /// `--config FILE`, `--set KEY=VALUE`.
    #[command(flatten)]
    pub cfg: common::config::ConfigArgs,
    /// Folder for plant.json, trace.csv and config.toml (default: runs/<UTC time>-plant-<instance>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// How long to wait for a controller at start-up: seconds, or `forever` (until Ctrl-C); a line
    /// every 5 s says what is waited for (default: forever for `plant-proc`; the launcher's plant
    /// role waits lockstep.startup_timeout_ms, 10 s).
    #[arg(long, value_name = "S|forever", value_parser = parse_wait)]
    pub wait_for_controller: Option<WaitFor>,
    /// Protocol version to announce (for tests of the refusal; default: this build's).
    #[arg(long, hide = true, default_value_t = common::wire::PROTOCOL_VERSION)]
    pub protocol_version: u32,
    /// Print only errors: no start line, progress or summary (what the launcher's roles do).
    #[arg(long)]
    pub quiet: bool,
    /// The live view (`--live HOST:PORT`, `--live-rate HZ`).
    #[command(flatten)]
    pub live: live::LiveArgs,
    /// The transport (`--transport iceoryx2|zenoh`, `--listen`/`--connect ENDPOINT`, `--scout`).
    #[command(flatten)]
    pub transport: transports::TransportArgs,
}

/// Why the plant process stops before or after its run; [`PlantProcError::exit_code`] is its exit code.
/// `--wait-for-controller`: a duration (`forever` is a hundred years).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WaitFor(pub std::time::Duration);

impl WaitFor {
    /// Until interrupted (a hundred years).
    pub const FOREVER: WaitFor = WaitFor(std::time::Duration::from_secs(100 * 365 * 86_400));
}

fn parse_wait(s: &str) -> Result<WaitFor, String> {
    if s == "forever" {
        return Ok(WaitFor::FOREVER);
    }
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= 1e9 => Ok(WaitFor(std::time::Duration::from_secs_f64(v))),
        _ => Err(format!("`{s}`: give seconds (more than 0, at most 1e9) or `forever`")),
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PlantProcError {
    /// The config is refused.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The transport flags are refused.
    #[error(transparent)]
    Transport(#[from] transports::TransportArgError),
    /// The real-time set-up was refused while `realtime.required`.
    #[error(transparent)]
    RealtimeSetup(RealtimeRefused),
    /// The loop failed to start (the transport) or to run.
    #[error(transparent)]
    Run(#[from] PlantError),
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

impl PlantProcError {
    /// 2 for the config, 5 when interrupted while waiting for a controller, 4 for a start-up
    /// refusal (real-time set-up, transport), else 1.
    pub fn exit_code(&self) -> u8 {
        match self {
            Self::Config(_)
            | Self::Transport(_)
            | Self::Run(PlantError::Config(_))
            | Self::Live(live::LiveError::Vehicle(_)) => EXIT_CONFIG,
            Self::Run(PlantError::Transport(t)) => t.startup_exit(),
            Self::RealtimeSetup(_) => EXIT_STARTUP,
            Self::Outputs { .. } | Self::Run(PlantError::Records { .. }) | Self::Live(_) => EXIT_OTHER,
        }
    }
}

/// Runs the plant process; prints errors to stderr and returns the exit code.
pub fn main(args: PlantArgs) -> ExitCode {
    runtime::signals::install();
    match run_process(&args) {
        Ok(ending) => ExitCode::from(ending.exit_code()),
        Err(e) => {
            eprintln!("plant-proc: {}", runtime::outcome::error_chain(&e));
            ExitCode::from(e.exit_code())
        }
    }
}

/// Loads the config once, sets up real time, runs the loop and writes the results; returns how
/// the run ended.
fn run_process(args: &PlantArgs) -> Result<Ending, PlantProcError> {
    let cfg = args.cfg.load()?;
    let transport = args.transport.choice(runtime::link::Role::Plant)?;
    transports::check_faults(&cfg, &transport)?;
    let out = args.out.clone().unwrap_or_else(|| runtime::outcome::stamped_dir(&format!("plant-{}", args.instance)));
    // Arguments known good, before the loop: the folder holds its config whatever dies later.
    runtime::outcome::write_config_once(&out, &cfg)
        .map_err(|source| PlantProcError::Outputs { dir: out.clone(), source })?;
    // Before the real-time set-up: the live thread keeps the normal policy and the whole mask.
    let _live = args.live.start("plant-proc", &args.instance, &cfg)?;
    let granted =
        runtime::realtime::setup(&cfg.realtime, cfg.realtime.plant_core).map_err(PlantProcError::RealtimeSetup)?;
    let opts = PlantOptions {
        instance: args.instance.clone(),
        version: args.protocol_version,
        progress: !args.quiet,
        transport,
        wait_for_controller: args.wait_for_controller.map(|w| w.0),
        record_to: Some(out.join(crate::process::RECORD_FILE)),
    };
    let r = run(&cfg, &opts, granted)?;
    write_outputs(&out, &r).map_err(|source| PlantProcError::Outputs { dir: out.clone(), source })?;
    if !args.quiet {
        eprint!("{}", summary(&r.result, &out));
    }
    if r.result.ending == Ending::PeerDead {
        eprintln!("plant-proc: the controller on instance `{}` died; results written", args.instance);
    }
    if r.result.ending == Ending::PeerLeft {
        eprintln!(
            "plant-proc: the controller on instance `{}` closed its ports (its process lives on); results written",
            args.instance
        );
    }
    Ok(r.result.ending)
}

/// The one-screen summary of a plant run by hand: how it ended, every tick accounted for, the
/// round trip, the flight's RMSE and where the files are.
pub fn summary(r: &runtime::outcome::PlantResult, out: &std::path::Path) -> String {
    let us = |ns: u64| ns as f64 / 1000.0;
    let rj = &r.rejected;
    format!(
        "plant-proc: {} after {} ticks: {} on time, {} missed ({} skipped), {} stale, {} rejected\n\
         \x20 round trip p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs; wake-up lateness p99 {:.1} µs\n\
         \x20 RMSE x {:.4} m, {}z {:.4} m (true states against the reference); failsafe entered {} time(s)\n\
         \x20 results: {}/{{plant.json, trace.csv, plant_record.bin, round_trip.hgrm, wake_lateness.hgrm, slack.hgrm}}\n",
        r.ending,
        r.ticks,
        r.on_time,
        r.deadline_misses,
        r.skipped_ticks,
        r.stale_commands,
        rj.non_finite + rj.out_of_range + rj.future_tick + rj.wrong_version + rj.before_sample,
        us(r.round_trip.p50),
        us(r.round_trip.p99),
        us(r.round_trip.max),
        us(r.wake_lateness.p99),
        r.metrics.rmse_x,
        r.metrics.rmse_y.map_or(String::new(), |y| format!("y {y:.4} m, ")),
        r.metrics.rmse_z,
        r.failsafe_entries,
        out.display()
    ) + &if r.records_dropped > 0 {
        format!("  records: {} ticks flown but not recorded (the record writer fell a ring behind)\n", r.records_dropped)
    } else {
        String::new()
    }
}
