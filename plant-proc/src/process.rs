//! The plant process's run: connect over the chosen transport, then the one clock-master loop
//! (`runtime::clock_master::run`) flying a [`SimVehicle`] or, with `sim.vehicle = "quad"`, a
//! [`SimQuad`]; its outputs written whatever ended it.

use std::path::Path;
use std::time::Duration;

use common::config::Config;
use runtime::clock_master::{self, MasterRun, Params};
use runtime::link::TransportError;
use transports::{Joining, OnPlantLink, Transport};

use crate::vehicle::{SimQuad, SimVehicle};
use common::vehicle::Kind;

/// Options of one plant run beyond the config.
#[derive(Debug, Clone)]
pub struct PlantOptions {
    /// iceoryx2 instance.
    pub instance: String,
    /// Protocol version announced at start-up (tests of the refusal use another).
    pub version: u32,
    /// The loop's transport (iceoryx2 on this host, or Zenoh to another).
    pub transport: transports::Transport,
    /// Say on stderr what is waited for and, on a terminal, show progress (a process run by
    /// hand; the launcher's roles are quiet).
    pub progress: bool,
    /// How long to wait for the controller at start-up (`--wait-for-controller`); `None`: the
    /// config's `lockstep.startup_timeout_ms`.
    pub wait_for_controller: Option<Duration>,
    /// At real time, stream the records to this file as the loop runs (`plant_record.bin` of the
    /// outputs); `None`, or free pace: keep them in memory, written after the loop.
    pub record_to: Option<std::path::PathBuf>,
}

/// How often a plant run by hand says it still waits for its controller.
const WAIT_LINE: Duration = Duration::from_secs(5);

/// Why the plant could not start (a run that started always ends with its results).
#[derive(Debug, thiserror::Error)]
pub enum PlantError {
    /// Transport or start-up failure.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The vehicle's parameters were refused.
    #[error(transparent)]
    Config(#[from] common::ConfigError),
    /// The record file could not be created.
    #[error("cannot write the tick records to {}: {source}", path.display())]
    Records {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// Outputs of a plant run: the result, histograms and per-tick records (written by the caller).
pub type PlantRun = MasterRun<()>;

/// The tick records' file in a plant's output folder (`--out`), spooled there as a real-time loop
/// runs.
pub const RECORD_FILE: &str = "plant_record.bin";

/// Runs the plant for the config's ticks on `opts.instance` (iceoryx2).
pub fn run(cfg: &Config, opts: &PlantOptions, granted: runtime::realtime::Granted) -> Result<PlantRun, PlantError> {
    let startup = opts.wait_for_controller.unwrap_or(Duration::from_millis(cfg.lockstep.startup_timeout_ms));
    // Asked on every poll of the start-up wait (never on the tick): also says, every few seconds,
    // what the plant still waits for.
    let started = std::time::Instant::now();
    let next_line = std::cell::Cell::new(started + WAIT_LINE);
    let stop = || {
        if opts.progress && std::time::Instant::now() >= next_line.get() {
            next_line.set(next_line.get() + WAIT_LINE);
            eprintln!(
                "plant-proc: still waiting for a controller on instance `{}` ({:.0} s; start one with `ctrl-proc \
                 --instance {}`{})",
                opts.instance,
                started.elapsed().as_secs_f64(),
                opts.instance,
                if startup > Duration::from_secs(86_400 * 365) {
                    ", or stop with Ctrl-C".to_string()
                } else {
                    format!(", or it gives up after {:.0} s", startup.as_secs_f64())
                }
            );
        }
        runtime::signals::received().is_some()
    };
    if opts.progress {
        eprintln!(
            "plant-proc: waiting for a controller on instance `{}` over {} (plant role, protocol v{}, {} pace, {} ticks), {}",
            opts.instance,
            match &opts.transport {
                Transport::Iceoryx2 => "iceoryx2".to_string(),
                Transport::Zenoh(z) => {
                    let list = |v: &[String]| if v.is_empty() { "none".to_string() } else { v.join(", ") };
                    format!("zenoh (listen {}, connect {})", list(&z.listen), list(&z.connect))
                }
            },
            opts.version,
            if cfg.lockstep.pace == common::config::Pace::Realtime { "real-time" } else { "free" },
            cfg.sim.ticks(),
            if startup > Duration::from_secs(86_400 * 365) {
                "until interrupted (Ctrl-C)".to_string()
            } else {
                format!("up to {:.0} s", startup.as_secs_f64())
            }
        );
    }
    // The quad is built before anyone is waited for, so bad parameters are refused at once.
    let quad = match cfg.sim.vehicle {
        Kind::Quad => Some(SimQuad::new(cfg)?),
        Kind::Planar => None,
    };
    // Before anyone is waited for too: a folder that cannot take the records is said at once. At
    // free pace the writer would compete with two spinning loops for the cores (a free-pace flight
    // flew at 0.65x its ticks/s spooled), so the records stay in memory there.
    let spool = match &opts.record_to {
        Some(path) if cfg.lockstep.pace == common::config::Pace::Realtime => Some(
            runtime::spool::Spool::create(path, cfg.lockstep.record_ticks)
                .map_err(|source| PlantError::Records { path: path.clone(), source })?,
        ),
        _ => None,
    };
    let j = Joining { instance: &opts.instance, version: opts.version, startup, stop: &stop };
    let info = match cfg.sim.vehicle {
        Kind::Planar => cfg.vehicle_info(),
        Kind::Quad => cfg.quad_vehicle_info()?,
    };
    Ok(opts.transport.connect_plant(&j, &info, Fly { cfg, opts, granted, quad, spool })?)
}

/// The plant's flight over a connected link.
struct Fly<'a> {
    cfg: &'a Config,
    opts: &'a PlantOptions,
    granted: runtime::realtime::Granted,
    quad: Option<SimQuad>,
    spool: Option<runtime::spool::Spool<runtime::record::PlantRecord>>,
}

impl OnPlantLink for Fly<'_> {
    type Output = PlantRun;
    fn go<L: runtime::link::PlantEnd>(self, mut link: L) -> PlantRun {
        let Fly { cfg, opts, granted, quad, spool } = self;
        let gauges = std::sync::Arc::new(runtime::watch::LoopGauges::default());
        let _watcher = runtime::watch::Watcher::start_with_progress(
            "plant-proc",
            gauges.clone(),
            cfg.lockstep.peer_timeout_ms,
            opts.progress.then(|| cfg.sim.ticks()),
        );
        let p = Params::from_config(cfg);
        let run = match quad {
            Some(mut q) => clock_master::run_recording(&mut link, &mut q, p, cfg, &gauges, granted, spool),
            None => clock_master::run_recording(&mut link, &mut SimVehicle::new(cfg), p, cfg, &gauges, granted, spool),
        };
        run.unwrap_or_else(|e| match e {})
    }
}

/// Writes `trace` from the record file at `path`, a record at a time (the records never come back
/// into memory together); returns how many it drew. A read error is told; a file left open by its
/// run (its count "open") gives its whole records.
fn trace_from_file(path: &Path, run: &PlantRun, trace: &Path) -> std::io::Result<u64> {
    let mut records = runtime::record::Reader::<runtime::record::PlantRecord>::open(path)?;
    let mut n = 0u64;
    let rows = records.by_ref().inspect(|_| n += 1);
    match run.kind {
        Kind::Planar => common::metrics::write_trace_csv(trace, rows.map(|r| r.trace_row(run.h)))?,
        Kind::Quad => runtime::record::write_quad_trace_csv(trace, rows, run.h)?,
    }
    records.finish().map(|()| n)
}

/// Writes `plant.json`, `trace.csv`, `plant_record.bin` (unless the loop spooled it there) and
/// `round_trip`/`wake_lateness`/`slack.hgrm` into `dir`. A spool that could not be finished is
/// told after everything else is written, trace.csv drawn from the whole records its file holds.
pub fn write_outputs(dir: &Path, run: &PlantRun) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    runtime::outcome::write_json(&dir.join("plant.json"), &run.result)?;
    run.round_trip.write_hgrm(&dir.join("round_trip.hgrm"))?;
    run.wake_lateness.write_hgrm(&dir.join("wake_lateness.hgrm"))?;
    run.slack.write_hgrm(&dir.join("slack.hgrm"))?;
    let trace = dir.join("trace.csv");
    match &run.spooled {
        None => {
            match run.kind {
                Kind::Planar => common::metrics::write_trace_csv(&trace, run.trace_rows())?,
                Kind::Quad => runtime::record::write_quad_trace_csv(&trace, &run.record, run.h)?,
            }
            runtime::record::write(&dir.join(RECORD_FILE), &run.record)
        }
        Some(Ok(s)) => trace_from_file(&s.path, run, &trace)
            .map(|_| ())
            .map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", s.path.display()))),
        Some(Err(f)) => {
            // A write failed as the loop ran (a full disk, a file size limit): the file still
            // holds the whole records written before it, and trace.csv is drawn from those.
            let (file, e) = (&f.path, &f.error);
            let drawn = trace_from_file(file, run, &trace);
            let also = match drawn {
                Ok(n) => format!("; trace.csv holds the {n} whole records written before it"),
                Err(t) => format!("; trace.csv could not be drawn from it either: {t}"),
            };
            Err(std::io::Error::new(
                e.kind(),
                format!("{} took only some of the tick records ({e}){also}", file.display()),
            ))
        }
    }
}
