//! The controller process's arguments and entry point, shared by the
//! `ctrl-proc` binary and the launcher's `quadstep ctrl` role.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use common::ConfigError;
use runtime::outcome::{Ending, EXIT_CONFIG, EXIT_OTHER, EXIT_STARTUP};
use runtime::realtime::RealtimeRefused;

use crate::process::{run, CtrlError, CtrlOptions, Inject};

/// Arguments of the controller process.
#[derive(Debug, Clone, Args)]
pub struct CtrlArgs {
    /// iceoryx2 instance shared with the plant (services quadstep/<instance>/…).
    #[arg(long, value_parser = common::wire::parse_instance)]
    pub instance: String,
    /// `--config FILE`, `--set KEY=VALUE`.
    #[command(flatten)]
    pub cfg: common::config::ConfigArgs,
    /// Folder for ctrl.json and config.toml (default: runs/<UTC time>-ctrl-<instance>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Protocol version to announce (for tests of the refusal; default: this build's).
    #[arg(long, hide = true, default_value_t = common::wire::PROTOCOL_VERSION)]
    pub protocol_version: u32,
    /// Fault injection for tests: nan, over, future or version (a bad command before every 10th),
    /// ahead, rpm, noflags, slowstart (see `Inject`).
    #[arg(long, hide = true, value_enum)]
    pub inject: Option<Inject>,
    /// iceoryx2 node name to use instead of `quadstep-ctrl-<instance>` (tests of liveness).
    #[arg(long, hide = true)]
    pub node_name: Option<String>,
    /// Print only errors: no start line or summary (what the launcher's roles do).
    #[arg(long)]
    pub quiet: bool,
    /// The transport (`--transport iceoryx2|zenoh`, `--listen`/`--connect ENDPOINT`, `--scout`).
    #[command(flatten)]
    pub transport: transports::TransportArgs,
}

/// Why the controller process stops before or after its run; [`CtrlProcError::exit_code`] is its
/// exit code.
#[derive(Debug, thiserror::Error)]
pub enum CtrlProcError {
    /// The config is refused.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The transport flags are refused.
    #[error(transparent)]
    Transport(#[from] transports::TransportArgError),
    /// The real-time set-up was refused while `realtime.required`.
    #[error(transparent)]
    RealtimeSetup(RealtimeRefused),
    /// The controller refused the config, or the loop failed to start (the transport).
    #[error(transparent)]
    Run(#[from] CtrlError),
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

impl CtrlProcError {
    /// 2 for the config, 5 when interrupted in the handshake, 3 for a plant gone in it, 4 for a
    /// start-up refusal (real-time set-up, transport), else 1.
    pub fn exit_code(&self) -> u8 {
        match self {
            Self::Config(_) | Self::Transport(_) | Self::Run(CtrlError::Config(_)) => EXIT_CONFIG,
            Self::Run(CtrlError::Transport(t)) => t.startup_exit(),
            Self::RealtimeSetup(_) | Self::Run(CtrlError::Vehicle(_) | CtrlError::Realtime(_)) => EXIT_STARTUP,
            Self::Outputs { .. } | Self::Run(CtrlError::Records { .. }) => EXIT_OTHER,
        }
    }
}

/// Runs the controller process; prints errors to stderr and returns the exit code.
pub fn main(args: CtrlArgs) -> ExitCode {
    runtime::signals::install();
    match run_process(&args) {
        Ok(ending) => ExitCode::from(ending.exit_code()),
        Err(e) => {
            eprintln!("ctrl-proc: {}", runtime::outcome::error_chain(&e));
            ExitCode::from(e.exit_code())
        }
    }
}

/// Loads the config once, sets up real time, runs the loop and writes the results; returns how
/// the run ended.
fn run_process(args: &CtrlArgs) -> Result<Ending, CtrlProcError> {
    let cfg = args.cfg.load()?;
    let transport = args.transport.choice(runtime::link::Role::Ctrl)?;
    let out = args.out.clone().unwrap_or_else(|| runtime::outcome::stamped_dir(&format!("ctrl-{}", args.instance)));
    // Arguments known good, before the loop: the folder holds its config whatever dies later.
    runtime::outcome::write_config_once(&out, &cfg)
        .map_err(|source| CtrlProcError::Outputs { dir: out.clone(), source })?;
    let granted =
        runtime::realtime::setup(&cfg.realtime, cfg.realtime.ctrl_core).map_err(CtrlProcError::RealtimeSetup)?;
    let opts = CtrlOptions {
        instance: args.instance.clone(),
        version: args.protocol_version,
        inject: args.inject,
        node_name: args.node_name.clone(),
        transport,
        record_to: Some(out.join("ctrl_record.bin")),
    };
    if !args.quiet {
        eprintln!(
            "ctrl-proc: waiting for a plant on instance `{}` (ctrl role, protocol v{}, {})",
            args.instance,
            args.protocol_version,
            cfg.controller.kind.name()
        );
    }
    let run = run(&cfg, &opts, granted)?;
    run.write_outputs(&out).map_err(|source| CtrlProcError::Outputs { dir: out.clone(), source })?;
    let r = run.result;
    if !args.quiet {
        let us = |ns: u64| ns as f64 / 1000.0;
        eprintln!(
            "ctrl-proc: {}: answered {} samples (last tick {}), {} rejected\n\
             \x20 compute p50 {:.1} µs, p99 {:.1} µs; sample one-way p50 {:.1} µs, p99 {:.1} µs\n\
             \x20 results: {}/{{ctrl.json, ctrl_record.bin, compute.hgrm, one_way.hgrm}}",
            r.ending,
            r.answered,
            r.last_tick.map_or("none".to_string(), |t| t.to_string()),
            r.rejected_samples,
            us(r.compute.p50),
            us(r.compute.p99),
            us(r.one_way.p50),
            us(r.one_way.p99),
            out.display()
        );
    }
    if r.ending == Ending::PeerDead {
        eprintln!(
            "ctrl-proc: the plant on instance `{}` died (no sample for {} ms and its process is gone); results written",
            args.instance, cfg.lockstep.peer_timeout_ms
        );
    }
    if r.ending == Ending::PeerLeft {
        eprintln!(
            "ctrl-proc: the plant on instance `{}` closed its ports (its process lives on); results written",
            args.instance
        );
    }
    Ok(r.ending)
}
