//! `quadstep`: the front door. `sim` flies in-process; `fly` launches the two processes.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use bench::report::{table3_text, SeedSummary};
use bench::sim::{fly, Keep};
use clap::{Args, Parser, Subcommand};
use common::config::{Config, ControllerKind};

#[derive(Parser)]
#[command(
    name = "quadstep",
    version,
    about = "Planar quadrotor plant and AIBC controller in lockstep"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Args, Clone)]
struct ConfigArgs {
    /// TOML config file (every field optional; defaults are the paper's).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override one config field, e.g. --set noise.enabled=false (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Fly in-process and print the Table 3 analogue beside the paper's numbers.
    Sim {
        #[command(flatten)]
        cfg: ConfigArgs,
        /// cpid, ibc, aibc or all.
        #[arg(long, default_value = "all")]
        controller: String,
        /// Fly seeds seed, seed+1, … and report mean, std, min, max.
        #[arg(long, default_value_t = 1)]
        seeds: u32,
        /// Print JSON instead of the table.
        #[arg(long)]
        json: bool,
        /// Write the per-tick trace as CSV (one controller, first seed).
        #[arg(long, value_name = "FILE.csv")]
        trace: Option<PathBuf>,
    },
}

fn controllers(name: &str, cfg: &Config) -> Result<Vec<ControllerKind>> {
    if name == "all" {
        return Ok(ControllerKind::ALL.to_vec());
    }
    if name.is_empty() {
        return Ok(vec![cfg.controller.kind]);
    }
    match ControllerKind::parse(name) {
        Some(k) => Ok(vec![k]),
        None => bail!("--controller `{name}`: allowed values are cpid, ibc, aibc, all"),
    }
}

fn sim(
    cfg: ConfigArgs,
    controller: &str,
    seeds: u32,
    json: bool,
    trace: Option<PathBuf>,
) -> Result<()> {
    let base = Config::load(cfg.config.as_deref(), &cfg.sets)?;
    if !(1..=10_000).contains(&seeds) {
        bail!("--seeds {seeds}: allowed range is 1 to 10000");
    }
    let kinds = controllers(controller, &base)?;
    if trace.is_some() && kinds.len() != 1 {
        bail!("--trace needs exactly one controller (--controller cpid|ibc|aibc)");
    }
    let mut rows = Vec::new();
    for &kind in &kinds {
        let mut metrics = Vec::new();
        for i in 0..seeds as u64 {
            let mut c = base.clone();
            c.sim.seed = base.sim.seed.wrapping_add(i);
            let keep = if i == 0 && trace.is_some() {
                Keep::Trace
            } else {
                Keep::Nothing
            };
            let f = fly(&c, kind, keep)?;
            if let (0, Some(path)) = (i, &trace) {
                common::metrics::write_trace_csv(path, &f.trace)
                    .with_context(|| format!("writing trace {}", path.display()))?;
            }
            metrics.push(f.metrics);
        }
        rows.push(SeedSummary::new(kind, &metrics));
    }
    if json {
        let v = if rows.len() == 1 {
            serde_json::to_value(&rows[0])?
        } else {
            serde_json::to_value(&rows)?
        };
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "quadstep sim: {} s at h = {} s, seeds {}..{}, noise {}, disturbance {}, drag {}, switching {:?}",
            base.sim.duration,
            base.sim.h,
            base.sim.seed,
            base.sim.seed + seeds as u64 - 1,
            on(base.noise.enabled),
            on(base.disturbance.enabled),
            on(base.disturbance.drag),
            base.controller.switching
        );
        print!("{}", table3_text(&rows, base.sim.h));
    }
    Ok(())
}

fn on(b: bool) -> &'static str {
    if b {
        "on"
    } else {
        "off"
    }
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Sim {
            cfg,
            controller,
            seeds,
            json,
            trace,
        } => sim(cfg, &controller, seeds, json, trace),
    }
}
