//! The `quadstep` command line: `sim` flies in-process; `fly` launches the two processes;
//! `plant` and `ctrl` are the roles `fly` re-executes this binary in; `bench` measures every
//! transport variant, with its hidden helper roles `shm-echo`, `iox-echo` and `sock-ctrl`.

use std::path::PathBuf;
use std::process::ExitCode;

use crate::launcher::{launch, summary_text, FlyOptions};
use crate::report::{table3_text, SeedSummary};
use crate::sim::Keep;
use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use common::config::{Config, ControllerKind};

#[derive(Parser)]
#[command(name = "quadstep", version, about = "Planar quadrotor plant and AIBC controller in lockstep")]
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
    /// Launch plant and controller as two processes for one flight and print the results.
    Fly {
        #[command(flatten)]
        cfg: ConfigArgs,
        /// cpid, ibc or aibc (default: the config's controller.kind, aibc).
        #[arg(long)]
        controller: Option<String>,
        /// free (as fast as possible, deterministic) or realtime (1 tick per h).
        #[arg(long)]
        pace: Option<String>,
        /// spin (busy-poll) or block (iceoryx2 event + WaitSet), for both processes.
        #[arg(long)]
        wait: Option<String>,
        /// Flight duration in seconds (default: the config's sim.duration, 10 s).
        #[arg(long, conflicts_with = "ticks")]
        duration: Option<f64>,
        /// Number of ticks instead of a duration.
        #[arg(long)]
        ticks: Option<u64>,
        /// Run folder (default runs/<UTC time>-<controller>).
        #[arg(long)]
        out: Option<PathBuf>,
        /// iceoryx2 instance (default: a fresh one per run).
        #[arg(long)]
        instance: Option<String>,
        /// Watchdog in seconds: kill both processes after this long.
        #[arg(long)]
        timeout: Option<f64>,
        /// Print report.json instead of the summary.
        #[arg(long)]
        json: bool,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
    },
    /// Replay a run folder's recorded samples through its controller and check every command bit for bit.
    Replay {
        /// The run folder (with config.toml and ctrl_record.bin).
        dir: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Fly all three controllers as two processes each and print the Table 3 analogue and latencies.
    Compare {
        #[command(flatten)]
        cfg: ConfigArgs,
        /// free or realtime.
        #[arg(long, default_value = "free")]
        pace: String,
        /// Seeds per controller.
        #[arg(long, default_value_t = 1)]
        seeds: u32,
        /// Output folder (default runs/<UTC time>-compare).
        #[arg(long)]
        out: Option<PathBuf>,
        /// No progress output.
        #[arg(long)]
        quiet: bool,
    },
    /// A long real-time run that prints ticks, misses and RSS every minute.
    Soak {
        #[command(flatten)]
        cfg: ConfigArgs,
        /// Duration in seconds.
        #[arg(long, default_value_t = 600.0)]
        duration: f64,
        /// Status line period in seconds.
        #[arg(long, default_value_t = 60.0)]
        every: f64,
        /// Output folder.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print the final report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Benchmark every transport variant of the lockstep tick and print one table.
    Bench(crate::benchmarks::BenchArgs),
    /// Echo helper of `bench` over a raw shared page.
    #[command(hide = true)]
    ShmEcho(crate::benchmarks::ShmEchoArgs),
    /// Echo helper of `bench` over iceoryx2.
    #[command(hide = true)]
    IoxEcho(crate::benchmarks::IoxEchoArgs),
    /// Socket controller helper of `bench` (UDS or UDP).
    #[command(hide = true)]
    SockCtrl(crate::benchmarks::SockCtrlArgs),
    /// The plant role (what `plant-proc` runs); used by `fly`.
    #[command(hide = true)]
    Plant(plant_proc::cli::PlantArgs),
    /// The controller role (what `ctrl-proc` runs); used by `fly`.
    #[command(hide = true)]
    Ctrl(ctrl_proc::cli::CtrlArgs),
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

fn sim(cfg: ConfigArgs, controller: &str, seeds: u32, json: bool, trace: Option<PathBuf>) -> Result<()> {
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
            let keep = if i == 0 && trace.is_some() { Keep::Trace } else { Keep::Nothing };
            let f = crate::sim::fly(&c, kind, keep)?;
            if let (0, Some(path)) = (i, &trace) {
                common::metrics::write_trace_csv(path, &f.trace)
                    .with_context(|| format!("writing trace {}", path.display()))?;
            }
            metrics.push(f.metrics);
        }
        rows.push(SeedSummary::new(kind, &metrics));
    }
    if json {
        let v = if rows.len() == 1 { serde_json::to_value(&rows[0])? } else { serde_json::to_value(&rows)? };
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

fn parse_opt<T>(flag: &str, v: Option<String>, allowed: &str, f: impl Fn(&str) -> Option<T>) -> Result<Option<T>> {
    match v {
        None => Ok(None),
        Some(s) => match f(&s) {
            Some(t) => Ok(Some(t)),
            None => bail!("--{flag} `{s}`: allowed values are {allowed}"),
        },
    }
}

#[allow(clippy::too_many_arguments)]
fn fly_cmd(
    cfg: ConfigArgs,
    controller: Option<String>,
    pace: Option<String>,
    wait: Option<String>,
    duration: Option<f64>,
    ticks: Option<u64>,
    out: Option<PathBuf>,
    instance: Option<String>,
    timeout: Option<f64>,
    json: bool,
    quiet: bool,
) -> Result<ExitCode> {
    use common::config::{Pace, WaitStrategy};
    let opts = FlyOptions {
        config: cfg.config,
        sets: cfg.sets,
        controller: parse_opt("controller", controller, "cpid, ibc, aibc", ControllerKind::parse)?,
        pace: parse_opt("pace", pace, "free, realtime", |s| match s {
            "free" => Some(Pace::Free),
            "realtime" => Some(Pace::Realtime),
            _ => None,
        })?,
        wait: parse_opt("wait", wait, "spin, block", |s| match s {
            "spin" => Some(WaitStrategy::Spin),
            "block" => Some(WaitStrategy::Block),
            _ => None,
        })?,
        duration,
        ticks,
        out,
        instance,
        timeout_s: timeout,
        progress: !json && !quiet,
        report_every: None,
    };
    // Whatever died, the report is written and printed; the exit code says what happened.
    let r = launch(&opts)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", summary_text(&r));
    }
    Ok(ExitCode::from(r.exit_code()))
}

fn replay_cmd(dir: &std::path::Path, json: bool) -> Result<ExitCode> {
    let r = crate::replay::replay(dir)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else if let Some(d) = &r.first_divergence {
        println!(
            "replay {}: DIVERGED at tick {} (record {}): {} recorded {:e}, replayed {:e}; {} commands matched before it",
            dir.display(),
            d.tick,
            d.index,
            d.field,
            d.recorded,
            d.replayed,
            r.commands
        );
    } else {
        println!("replay {}: all {} commands of {} reproduced bit for bit", dir.display(), r.commands, r.controller);
    }
    Ok(if r.identical { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

fn compare_cmd(cfg: ConfigArgs, pace: &str, seeds: u32, out: Option<PathBuf>, quiet: bool) -> Result<ExitCode> {
    use common::config::Pace;
    let pace = parse_opt("pace", Some(pace.to_string()), "free, realtime", |s| match s {
        "free" => Some(Pace::Free),
        "realtime" => Some(Pace::Realtime),
        _ => None,
    })?
    .unwrap_or(Pace::Free);
    if !(1..=100).contains(&seeds) {
        bail!("--seeds {seeds}: allowed range is 1 to 100");
    }
    let out = out.unwrap_or_else(|| {
        let d = crate::launcher::default_out_dir(ControllerKind::Aibc);
        PathBuf::from(d.to_string_lossy().replace("-aibc", "-compare"))
    });
    let o = crate::compare::CompareOptions {
        config: cfg.config,
        sets: cfg.sets,
        pace,
        seeds,
        out: out.clone(),
        timeout_s: None,
    };
    use std::io::IsTerminal;
    let show = !quiet && std::io::stderr().is_terminal();
    let c = crate::compare::compare(&o, &mut |m| {
        if show {
            eprint!("\rcompare: {m}        ");
        }
    })?;
    if show {
        eprintln!();
    }
    print!("{}", c.text);
    println!(
        "outputs: {}/{{compare.md, fig10_force.png|svg, fig10_torque.png|svg, <controller>-seed<N>/}}",
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn soak_cmd(cfg: ConfigArgs, duration: f64, every: f64, out: Option<PathBuf>, json: bool) -> Result<ExitCode> {
    if !(duration.is_finite() && duration > 0.0 && duration <= 7.0 * 86_400.0) {
        bail!("--duration {duration}: allowed range is (0, 604800] s");
    }
    if !(every.is_finite() && every >= 1.0) {
        bail!("--every {every}: allowed range is at least 1 s");
    }
    let mut sets = cfg.sets;
    // Records cover the first 10 s (3.4 MB, inside the RSS budget); the rest is accounted, not recorded.
    sets.push("lockstep.record_ticks=10000".into());
    let opts = FlyOptions {
        config: cfg.config,
        sets,
        pace: Some(common::config::Pace::Realtime),
        duration: Some(duration),
        out,
        report_every: Some(std::time::Duration::from_secs_f64(every)),
        ..Default::default()
    };
    let r = launch(&opts)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", summary_text(&r));
        if let (Some(a), Some(b)) = (r.status.first(), r.status.last()) {
            // A process that died has no RSS in the later lines: no number is made up for it.
            let d = |x: Option<u64>, y: Option<u64>| match (x, y) {
                (Some(x), Some(y)) => format!("{:+}", y as i64 - x as i64),
                _ => "unknown".to_string(),
            };
            println!(
                "soak: RSS change from the first to the last status line: plant {} KiB, ctrl {} KiB",
                d(a.rss_plant_kib, b.rss_plant_kib),
                d(a.rss_ctrl_kib, b.rss_ctrl_kib)
            );
        }
    }
    Ok(ExitCode::from(r.exit_code()))
}

/// Parses the command line and runs it; returns the process exit code.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let r = match cli.cmd {
        Cmd::Sim { cfg, controller, seeds, json, trace } => {
            sim(cfg, &controller, seeds, json, trace).map(|_| ExitCode::SUCCESS)
        }
        Cmd::Fly { cfg, controller, pace, wait, duration, ticks, out, instance, timeout, json, quiet } => {
            fly_cmd(cfg, controller, pace, wait, duration, ticks, out, instance, timeout, json, quiet)
        }
        Cmd::Replay { dir, json } => replay_cmd(&dir, json),
        Cmd::Compare { cfg, pace, seeds, out, quiet } => compare_cmd(cfg, &pace, seeds, out, quiet),
        Cmd::Soak { cfg, duration, every, out, json } => soak_cmd(cfg, duration, every, out, json),
        Cmd::Bench(a) => crate::benchmarks::main(&a),
        Cmd::ShmEcho(a) => crate::benchmarks::shm::echo_main(&a).map(|_| ExitCode::SUCCESS),
        Cmd::IoxEcho(a) => crate::benchmarks::iox::echo_main(&a).map(|_| ExitCode::SUCCESS),
        Cmd::SockCtrl(a) => crate::benchmarks::sock::ctrl_main(&a).map(|_| ExitCode::SUCCESS),
        Cmd::Plant(a) => return plant_proc::cli::main(a),
        Cmd::Ctrl(a) => return ctrl_proc::cli::main(a),
    };
    match r {
        Ok(c) => c,
        Err(e) => {
            eprintln!("quadstep: {e:#}");
            // A process that refused to start (4), refused its config (2) or died (3) passes its code through.
            if let Some(x) = e.chain().find_map(|c| c.downcast_ref::<crate::launcher::ExitError>()) {
                return ExitCode::from(x.code);
            }
            let config_error = e.chain().any(|c| c.downcast_ref::<common::ConfigError>().is_some());
            ExitCode::from(if config_error { common::run::EXIT_CONFIG } else { common::run::EXIT_OTHER })
        }
    }
}
