//! The in-process simulation of one flight: pre-filter + controller + plant,
//! one call, deterministic for a given seed.
//!
//! It runs the very tick the two processes run (sample → control → apply →
//! RK4), with the same library calls in the same order, so it is the
//! reference the two-process loop is held to bit for bit.

use common::config::{Config, ControllerKind};
use common::metrics::{FlightMetrics, MetricsAccumulator, TraceRow};
use common::{ConfigError, Trajectory};
use ctrl_proc::{AnyController, Controller, Telemetry};
use plant_proc::Plant;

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
pub fn fly(cfg: &Config, kind: ControllerKind, keep: Keep) -> Result<Flight, ConfigError> {
    let mut ctrl = AnyController::of_kind(cfg, kind)?;
    let mut plant = Plant::new(cfg);
    let traj = Trajectory::from_config(&cfg.trajectory);
    let h = cfg.sim.h;
    let ticks = cfg.sim.ticks();
    let cap = if keep == Keep::Nothing { 0 } else { ticks as usize };
    let mut trace = Vec::with_capacity(cap);
    let mut telemetry = Vec::with_capacity(if keep == Keep::TraceAndTelemetry { cap } else { 0 });
    let mut acc = MetricsAccumulator::new(h);
    for k in 0..ticks {
        let t = k as f64 * h;
        let r = traj.at(t);
        let y = plant.sample();
        let out = ctrl.update(&y, &r);
        let truth = *plant.state();
        let w = plant.actuator().wrench(out.omega1, out.omega2);
        // Saturation as applied (a rotor at a limit), as the plant process measures it.
        let act = plant.actuator();
        let sat = act.at_limit(out.omega1) || act.at_limit(out.omega2);
        let row = TraceRow::of(k, t, &truth, &r, w, (out.omega1, out.omega2), out.telemetry.m, sat);
        let stop = acc.push(&row);
        if keep != Keep::Nothing {
            trace.push(row);
        }
        if keep == Keep::TraceAndTelemetry {
            telemetry.push(out.telemetry);
        }
        if stop.is_some() {
            break;
        }
        plant.step(t, h, w);
    }
    Ok(Flight { controller: kind, metrics: acc.finish(), trace, telemetry })
}
