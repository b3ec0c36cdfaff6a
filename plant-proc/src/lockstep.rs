//! The simulated plant as a clock master: the [`SimVehicle`] that `runtime::clock_master`
//! drives, and the plant process's run over iceoryx2.
//!
//! The loop itself (clock, deadlines, judging, accounting, records) is
//! `runtime::clock_master::run`, the same for the ESC bridge, the in-process
//! simulation and the socket baselines. What is the plant's is here: the sample
//! (truth plus sensor noise), the RK4 step with the applied rotor speeds held over
//! the tick, and the failsafe (descend and recover: a controller may take over).

use std::convert::Infallible;
use std::path::Path;
use std::time::Duration;

use common::config::Config;
use common::{Actuator, State};
use runtime::clock_master::{self, Actuation, Applied, Cause, FailsafeKind, MasterRun, Params, Policy, Vehicle};
use runtime::link::TransportError;
use runtime::outcome::Ending;
use transports::{Joining, OnPlantLink, Transport};

use crate::failsafe::Failsafe;
use crate::Plant;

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
}

/// How often a plant run by hand says it still waits for its controller.
const WAIT_LINE: Duration = Duration::from_secs(5);

/// Why the plant could not start (a run that started always ends with its results).
#[derive(Debug, thiserror::Error)]
pub enum PlantError {
    /// Transport or start-up failure.
    #[error(transparent)]
    Transport(#[from] TransportError),
}

pub use common::judge::{judge, Verdict};

/// Outputs of a plant run: the result, histograms and per-tick records (written by the caller).
pub type PlantRun = MasterRun<()>;

/// The simulated quadrotor as the clock master's vehicle.
pub struct SimVehicle {
    plant: Plant,
    act: Actuator,
    fs: Failsafe,
    params: common::config::PlantParams,
}

impl SimVehicle {
    /// A plant at rest at the origin with the config's parameters, noise seed and failsafe.
    pub fn new(cfg: &Config) -> Self {
        let plant = Plant::new(cfg);
        Self { act: *plant.actuator(), plant, fs: Failsafe::new(&cfg.failsafe), params: cfg.plant.clone() }
    }

    /// The plant inside.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }
}

impl Vehicle for SimVehicle {
    type Frame = ();
    type Error = Infallible;

    fn policy(&self) -> Policy {
        Policy {
            failsafe: FailsafeKind::Recover,
            dead_peer_ends_run: false,
            stop_on_divergence: true,
            skip_when_behind: true,
        }
    }

    fn start(&mut self, _realtime: bool, _period_ns: u64, _stop: &dyn Fn() -> bool) -> Result<bool, Infallible> {
        Ok(true)
    }

    #[inline]
    fn sample(&mut self, _k: u64, _t: f64) -> State {
        self.plant.sample()
    }

    fn truth_now(&self) -> Option<State> {
        Some(*self.plant.state())
    }

    fn failsafe(&mut self, _k: u64, _cause: Cause) {
        self.fs.enter();
    }

    #[inline]
    fn actuate(&mut self, _k: u64, t: f64, h: f64, a: &Actuation) -> Result<Applied<()>, Infallible> {
        // Before the first valid command the rotors idle, the safe state of a real ESC.
        let held = a.held.map_or((self.act.omega_min, self.act.omega_min), |w| (w[0], w[1]));
        let applied = if a.failsafe { self.fs.rotors(a.y, held, &self.params, &self.act) } else { held };
        let truth = *self.plant.state();
        // A scenario's faults: a rotor giving less thrust than its speed would, a gust. The speeds
        // recorded are the rotors' own; the wrench recorded is what they truly gave.
        let e = &a.effects;
        let wrench = if e.thrust == [1.0, 1.0] {
            self.act.wrench(applied.0, applied.1)
        } else {
            self.act.wrench_with_thrust(applied.0, applied.1, e.thrust)
        };
        if e.gust == [0.0; 3] {
            self.plant.step(t, h, wrench);
        } else {
            self.plant.step_with_gust(t, h, wrench, e.gust);
        }
        Ok(Applied { omega: [applied.0, applied.1], wrench, truth: Some(truth), frame: () })
    }

    fn finish(&mut self, _ticks: u64, _ending: Ending, _realtime: bool, _period_ns: u64) -> Result<(), Infallible> {
        Ok(())
    }
}

/// A recorded run as the clock master's vehicle: the samples a plant published, tick by tick,
/// with the truth it recorded. Whatever the controller answers is judged, counted and recorded
/// as in a live run, so a controller can be replayed against a run and compared command by
/// command (the truth does not react: it is the record's).
pub struct RecordedVehicle {
    records: Vec<runtime::record::PlantRecord>,
}

impl RecordedVehicle {
    /// Replays `records` (e.g. `plant_record.bin` of a run folder).
    pub fn new(records: Vec<runtime::record::PlantRecord>) -> Self {
        Self { records }
    }
}

impl Vehicle for RecordedVehicle {
    type Frame = ();
    type Error = Infallible;

    fn policy(&self) -> Policy {
        // The record flew its own failsafe; a replay never skips and never stops early.
        Policy {
            failsafe: FailsafeKind::Recover,
            dead_peer_ends_run: false,
            stop_on_divergence: false,
            skip_when_behind: false,
        }
    }

    fn ticks(&self) -> Option<u64> {
        Some(self.records.len() as u64)
    }

    fn start(&mut self, _realtime: bool, _period_ns: u64, _stop: &dyn Fn() -> bool) -> Result<bool, Infallible> {
        Ok(true)
    }

    fn sample(&mut self, k: u64, _t: f64) -> State {
        self.records.get(k as usize).map_or_else(State::default, |r| r.sample.state())
    }

    fn failsafe(&mut self, _k: u64, _cause: Cause) {}

    fn actuate(&mut self, k: u64, _t: f64, _h: f64, _a: &Actuation) -> Result<Applied<()>, Infallible> {
        let Some(r) = self.records.get(k as usize) else {
            return Ok(Applied { omega: [0.0; 2], wrench: common::Wrench { f: 0.0, m: 0.0 }, truth: None, frame: () });
        };
        let t = &r.truth;
        let truth = State { x: t.x, z: t.z, theta: t.theta, xdot: t.xdot, zdot: t.zdot, thetadot: t.thetadot };
        Ok(Applied {
            omega: [t.omega1, t.omega2],
            wrench: common::Wrench { f: t.f, m: t.m },
            truth: Some(truth),
            frame: (),
        })
    }

    fn finish(&mut self, _ticks: u64, _ending: Ending, _realtime: bool, _period_ns: u64) -> Result<(), Infallible> {
        Ok(())
    }
}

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
    let j = Joining { instance: &opts.instance, version: opts.version, startup, stop: &stop };
    Ok(opts.transport.connect_plant(&j, &cfg.vehicle_info(), Fly { cfg, opts, granted })?)
}

/// The plant's flight over a connected link.
struct Fly<'a> {
    cfg: &'a Config,
    opts: &'a PlantOptions,
    granted: runtime::realtime::Granted,
}

impl OnPlantLink for Fly<'_> {
    type Output = PlantRun;
    fn go<L: runtime::link::PlantEnd>(self, mut link: L) -> PlantRun {
        let Fly { cfg, opts, granted } = self;
        let gauges = std::sync::Arc::new(runtime::watch::LoopGauges::default());
        let _watcher = runtime::watch::Watcher::start_with_progress(
            "plant-proc",
            gauges.clone(),
            cfg.lockstep.peer_timeout_ms,
            opts.progress.then(|| cfg.sim.ticks()),
        );
        let mut vehicle = SimVehicle::new(cfg);
        let run = clock_master::run(&mut link, &mut vehicle, Params::from_config(cfg), cfg, &gauges, granted);
        run.unwrap_or_else(|e| match e {})
    }
}

/// Writes `plant.json`, `trace.csv`, `plant_record.bin` and `round_trip`/`wake_lateness`/`slack.hgrm` into `dir`.
pub fn write_outputs(dir: &Path, run: &PlantRun) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    runtime::outcome::write_json(&dir.join("plant.json"), &run.result)?;
    common::metrics::write_trace_csv(&dir.join("trace.csv"), &run.trace_rows())?;
    runtime::record::write(&dir.join("plant_record.bin"), &run.record)?;
    run.round_trip.write_hgrm(&dir.join("round_trip.hgrm"))?;
    run.wake_lateness.write_hgrm(&dir.join("wake_lateness.hgrm"))?;
    run.slack.write_hgrm(&dir.join("slack.hgrm"))
}
