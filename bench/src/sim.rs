//! The in-process simulation of one flight: pre-filter + controller + plant,
//! one call, deterministic for a given seed.
//!
//! It runs the very tick the two processes run (sample → control → apply →
//! RK4), with the same library calls in the same order, so it is the
//! reference the two-process loop is held to bit for bit.

use common::config::{Config, ControllerKind};
use common::metrics::{Divergence, FlightMetrics, TraceRow};
use common::ConfigError;
use ctrl_proc::{AnyController, Telemetry};
use plant_proc::vehicle::SimVehicle;
use runtime::clock_master::{self, MasterRun, Params};
use runtime::link::InProcess;
use runtime::outcome::Ending;
use runtime::watch::LoopGauges;

/// What to keep of a flight besides its metrics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Keep {
    /// Metrics only.
    Nothing,
    /// The per-tick trace rows.
    Trace,
    /// Trace rows and the controller's telemetry of every tick.
    TraceAndTelemetry,
}

/// The outcome of one in-process flight.
#[derive(Debug, Clone)]
pub struct Flight {
    /// Which controller flew.
    pub controller: ControllerKind,
    /// The Table 3 analogue.
    pub metrics: FlightMetrics,
    /// Per-tick rows, if kept.
    pub trace: Vec<TraceRow>,
    /// Per-tick telemetry, if kept.
    pub telemetry: Vec<Telemetry>,
}

/// Flies the config's trajectory with controller `kind`; stops early on divergence.
///
/// This is the clock master of the plant process (`runtime::clock_master::run`) with
/// the simulated plant as its vehicle, at free pace, over the in-process link (the
/// controller answers inside the link's `send`): the same loop, the same calls.
pub fn fly(cfg: &Config, kind: ControllerKind, keep: Keep) -> Result<Flight, ConfigError> {
    let (run, telemetry) = fly_run(cfg, kind, keep)?;
    Ok(Flight { controller: kind, metrics: flight_metrics(&run), trace: run.trace_rows(), telemetry })
}

/// [`fly`]'s whole clock-master run (accounting, faults, per-tick records) and telemetry.
/// With `sim.vehicle = "quad"` it flies the quad (`SimQuad`) with the quad's law of `kind`
/// (`QuadResponder`), as `quadstep fly --vehicle quad` does over two processes.
pub fn fly_run(cfg: &Config, kind: ControllerKind, keep: Keep) -> Result<(MasterRun, Vec<Telemetry>), ConfigError> {
    let ticks = cfg.sim.ticks() as usize;
    let keep_telemetry = if keep == Keep::TraceAndTelemetry { ticks } else { 0 };
    let mut p = Params::from_config(cfg);
    p.realtime = false;
    p.record_ticks = if keep == Keep::Nothing { 0 } else { p.ticks };
    let gauges = LoopGauges::default();
    let go = |e: std::convert::Infallible| match e {};
    Ok(match cfg.sim.vehicle {
        common::vehicle::Kind::Planar => {
            let mut link = InProcess::new(AnyController::of_kind(cfg, kind)?, keep_telemetry);
            let mut vehicle = SimVehicle::new(cfg);
            let run = clock_master::run(&mut link, &mut vehicle, p, cfg, &gauges, Default::default());
            (run.unwrap_or_else(go), link.into_telemetry())
        }
        common::vehicle::Kind::Quad => {
            let law = ctrl_proc::quad::QuadResponder::new(ctrl_proc::quad::of_kind(cfg, kind)?, cfg.sim.h);
            let mut link = InProcess::with(law, keep_telemetry);
            let mut vehicle = plant_proc::vehicle::SimQuad::new(cfg)?;
            let run = clock_master::run(&mut link, &mut vehicle, p, cfg, &gauges, Default::default());
            (run.unwrap_or_else(go), link.into_telemetry())
        }
    })
}

/// The metrics of an in-process run: a law whose every answer is rejected ends it as diverged.
pub fn flight_metrics(run: &MasterRun) -> FlightMetrics {
    let mut metrics = run.result.metrics;
    if run.result.ending == Ending::CommandsRejected {
        // The law answered what no clock master applies (a non-finite speed: its allocation clamps
        // every finite one): the flight ends there, as a non-finite divergence.
        metrics.diverged.get_or_insert(Divergence::NonFinite);
        metrics.diverged_at_tick.get_or_insert(run.result.ticks);
    }
    metrics
}
