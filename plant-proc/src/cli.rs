//! The plant process's arguments and entry point, shared by the `plant-proc`
//! binary and the launcher's `quadstep plant` role.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use common::run::{EXIT_CONFIG, EXIT_OTHER, EXIT_STARTUP};
use common::Config;

use crate::lockstep::{run, write_outputs, PlantError, PlantOptions};

/// Arguments of the plant process.
#[derive(Debug, Clone, Args)]
pub struct PlantArgs {
    /// iceoryx2 instance shared with the controller (services quadstep/<instance>/…).
    #[arg(long)]
    pub instance: String,
    /// TOML config file.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one config field, e.g. --set lockstep.pace=realtime (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Folder for plant.json and trace.csv.
    #[arg(long, default_value = ".")]
    pub out: PathBuf,
    /// Protocol version to announce (for tests of the refusal; default: this build's).
    #[arg(long, hide = true, default_value_t = common::wire::PROTOCOL_VERSION)]
    pub protocol_version: u32,
}

/// Runs the plant process; prints errors to stderr and returns the exit code.
pub fn main(args: PlantArgs) -> ExitCode {
    common::signals::install();
    let cfg = match Config::load(args.config.as_deref(), &args.sets) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("plant-proc: {e}");
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    let granted = match common::rt::setup(&cfg.realtime, cfg.realtime.plant_core) {
        Ok(g) => g,
        Err(e) => {
            eprintln!("plant-proc: {e}");
            return ExitCode::from(EXIT_STARTUP);
        }
    };
    let opts = PlantOptions { instance: args.instance.clone(), version: args.protocol_version };
    match run(&cfg, &opts, granted) {
        Ok(r) => {
            if let Err(e) = write_outputs(&args.out, &r) {
                eprintln!("plant-proc: writing results into {}: {e}", args.out.display());
                return ExitCode::from(EXIT_OTHER);
            }
            if r.result.ending == common::run::Ending::PeerDead {
                eprintln!("plant-proc: the controller on instance `{}` died; results written", args.instance);
            }
            ExitCode::from(r.result.ending.exit_code())
        }
        Err(PlantError::Transport(e)) => {
            eprintln!("plant-proc: {e}");
            ExitCode::from(EXIT_STARTUP)
        }
        Err(e) => {
            eprintln!("plant-proc: {e}");
            ExitCode::from(EXIT_OTHER)
        }
    }
}
