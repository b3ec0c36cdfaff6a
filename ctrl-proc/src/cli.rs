//! The controller process's arguments and entry point, shared by the
//! `ctrl-proc` binary and the launcher's `quadstep ctrl` role.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use common::run::{EXIT_CONFIG, EXIT_OTHER, EXIT_STARTUP};
use common::Config;

use crate::lockstep::{run, CtrlError, CtrlOptions, Inject};

/// Arguments of the controller process.
#[derive(Debug, Clone, Args)]
pub struct CtrlArgs {
    /// iceoryx2 instance shared with the plant (services quadstep/<instance>/…).
    #[arg(long)]
    pub instance: String,
    /// TOML config file.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one config field, e.g. --set controller.kind=ibc (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Folder for ctrl.json.
    #[arg(long, default_value = ".")]
    pub out: PathBuf,
    /// Protocol version to announce (for tests of the refusal; default: this build's).
    #[arg(long, hide = true, default_value_t = common::wire::PROTOCOL_VERSION)]
    pub protocol_version: u32,
    /// Fault injection for tests: nan, over, future or version (a bad command before every 10th),
    /// ahead, rpm, noflags, slowstart (see `Inject`).
    #[arg(long, hide = true)]
    pub inject: Option<String>,
    /// iceoryx2 node name to use instead of `quadstep-ctrl-<instance>` (tests of liveness).
    #[arg(long, hide = true)]
    pub node_name: Option<String>,
}

/// Runs the controller process; prints errors to stderr and returns the exit code.
pub fn main(args: CtrlArgs) -> ExitCode {
    common::signals::install();
    let cfg = match Config::load(args.config.as_deref(), &args.sets) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("ctrl-proc: {e}");
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    let granted = match common::rt::setup(&cfg.realtime, cfg.realtime.ctrl_core) {
        Ok(g) => g,
        Err(e) => {
            eprintln!("ctrl-proc: {e}");
            return ExitCode::from(EXIT_STARTUP);
        }
    };
    let inject = match args.inject.as_deref().map(|s| (s, Inject::parse(s))) {
        None => None,
        Some((_, Some(i))) => Some(i),
        Some((s, None)) => {
            eprintln!("ctrl-proc: --inject `{s}`: allowed values are {}", Inject::NAMES);
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    let opts = CtrlOptions {
        instance: args.instance.clone(),
        version: args.protocol_version,
        inject,
        node_name: args.node_name.clone(),
    };
    match run(&cfg, &opts, granted) {
        Ok(run) => {
            if let Err(e) = run.write_outputs(&args.out) {
                eprintln!("ctrl-proc: writing results into {}: {e}", args.out.display());
                return ExitCode::from(EXIT_OTHER);
            }
            let r = run.result;
            if r.ending == common::run::Ending::PeerDead {
                eprintln!(
                    "ctrl-proc: the plant on instance `{}` died (no sample for {} ms and its process is gone); results written",
                    args.instance, cfg.lockstep.peer_timeout_ms
                );
            }
            ExitCode::from(r.ending.exit_code())
        }
        Err(CtrlError::Config(e)) => {
            eprintln!("ctrl-proc: {e}");
            ExitCode::from(EXIT_CONFIG)
        }
        Err(CtrlError::Transport(e)) => {
            eprintln!("ctrl-proc: {e}");
            ExitCode::from(EXIT_STARTUP)
        }
    }
}
