//! The controller process's run over iceoryx2: connect, then the one controller loop
//! (`runtime::controller_loop::run`) with the config's control law: the planar law, or the quad's
//! (`quad::QuadResponder`) when the plant's Vehicle is a quad.

use std::time::Duration;

use common::config::Config;
use common::ConfigError;
use runtime::link::TransportError;
use transports::{Joining, OnCtrlLink, Transport};

pub use runtime::controller_loop::{CtrlRun, Inject};

use common::control::Controller;
use common::wire::{VehicleInfo, PROTOCOL_VERSION};

use crate::AnyController;

/// Why the controller could not start.
#[derive(Debug, thiserror::Error)]
pub enum CtrlError {
    /// Transport or start-up failure.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// Bad config.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The plant's vehicle description does not make a valid config.
    #[error("the plant's vehicle description is refused")]
    Vehicle(#[source] ConfigError),
    /// The real-time set-up was refused while `realtime.required`.
    #[error(transparent)]
    Realtime(runtime::realtime::RealtimeRefused),
    /// The record file could not be created.
    #[error("cannot write the controller's records to {}: {source}", path.display())]
    Records {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

/// Options of one controller run beyond the config.
#[derive(Debug, Clone)]
pub struct CtrlOptions {
    /// iceoryx2 instance.
    pub instance: String,
    /// Protocol version announced at start-up.
    pub version: u32,
    /// Fault injection for tests: before every 10th good command, send a bad one.
    pub inject: Option<Inject>,
    /// iceoryx2 node name instead of `quadstep-ctrl-<instance>` (a foreign controller's stand-in:
    /// the plant must judge liveness by the pid of the greeting, never by a node name).
    pub node_name: Option<String>,
    /// The loop's transport (iceoryx2 on this host, or Zenoh to another).
    pub transport: Transport,
    /// At real time, stream quadstep's own law's records to this file as the loop runs
    /// (`ctrl_record.bin` of the outputs); `None`, or free pace: keep them in memory.
    pub record_to: Option<std::path::PathBuf>,
}

/// Runs the config's law until the plant stops, dies, or a signal arrives. The vehicle, the
/// step, the pace and the budget come from the plant's description on the wire (PROTOCOL.md §3),
/// the gains and waits from `cfg`; the law is built once the description is in.
pub fn run(cfg: &Config, opts: &CtrlOptions, granted: runtime::realtime::Granted) -> Result<CtrlRun, CtrlError> {
    // A config the law refuses is refused before anyone is waited for.
    AnyController::from_config(cfg)?;
    with_link(cfg, opts, Fly { cfg, inject: opts.inject, granted, record_to: opts.record_to.as_deref() })
}

/// quadstep's own laws, from the config and the plant's vehicle.
struct Fly<'a> {
    cfg: &'a Config,
    inject: Option<Inject>,
    granted: runtime::realtime::Granted,
    record_to: Option<&'a std::path::Path>,
}

impl OnCtrlLink for Fly<'_> {
    type Output = Result<CtrlRun, CtrlError>;
    fn go<L: runtime::link::CtrlEnd>(self, mut link: L, vehicle: VehicleInfo) -> Self::Output {
        let (flown, kind) = self.cfg.flying(&vehicle).map_err(CtrlError::Vehicle)?;
        // The pace is the plant's (its description): the records stream at real time only. At
        // free pace the writer would compete with two spinning loops for the cores.
        let spool = match self.record_to {
            Some(path) if flown.lockstep.pace == common::config::Pace::Realtime => Some(
                runtime::spool::Spool::create(path, flown.lockstep.record_ticks)
                    .map_err(|source| CtrlError::Records { path: path.to_path_buf(), source })?,
            ),
            _ => None,
        };
        match (flown, kind) {
            (flown, common::vehicle::Kind::Planar) => {
                let ctrl = runtime::controller_loop::Warmed::new(AnyController::from_config(&flown)?);
                let run =
                    runtime::controller_loop::run_recording(&mut link, ctrl, &flown, self.inject, self.granted, spool);
                Ok(CtrlRun { vehicle: Some(vehicle), ..run })
            }
            (flown, common::vehicle::Kind::Quad) => {
                // The quad's law from the plant's quad (its `[quad]` off the wire) and our gains.
                let law = crate::quad::QuadResponder::new(crate::quad::from_config(&flown)?, flown.sim.h);
                let run =
                    runtime::controller_loop::run_recording(&mut link, law, &flown, self.inject, self.granted, spool);
                Ok(CtrlRun { vehicle: Some(vehicle), ..run })
            }
        }
    }
}

/// A user's law, built by `make` from the plant's vehicle (the SDK).
struct Serve<'a, M> {
    cfg: &'a Config,
    make: M,
    granted: runtime::realtime::Granted,
}

impl<C: Controller, M: FnOnce(&VehicleInfo, &Config) -> C> OnCtrlLink for Serve<'_, M> {
    type Output = Result<CtrlRun, CtrlError>;
    fn go<L: runtime::link::CtrlEnd>(self, mut link: L, vehicle: VehicleInfo) -> Self::Output {
        let flown = of_kind(self.cfg, &vehicle, common::vehicle::Kind::Planar)?;
        let ctrl = (self.make)(&vehicle, &flown);
        let run = runtime::controller_loop::run(&mut link, ctrl, &flown, None, self.granted);
        Ok(CtrlRun { vehicle: Some(vehicle), ..run })
    }
}

/// The config that flies the plant's vehicle when it is of kind `want` (a law of the SDK's
/// `Controller` flies the planar one, `serve_quad`'s the quad); another kind is refused by name.
fn of_kind(cfg: &Config, vehicle: &VehicleInfo, want: common::vehicle::Kind) -> Result<Config, CtrlError> {
    match cfg.flying(vehicle).map_err(CtrlError::Vehicle)? {
        (flown, kind) if kind == want => Ok(flown),
        (_, kind) => Err(CtrlError::Vehicle(common::ConfigError::Field {
            field: "vehicle.kind".into(),
            message: format!(
                "the plant flies the {} vehicle; this controller flies the {} one",
                kind.name(),
                want.name()
            ),
        })),
    }
}

/// Connects over the chosen transport and hands the link and the plant's vehicle to `f`.
fn with_link(
    cfg: &Config,
    opts: &CtrlOptions,
    f: impl OnCtrlLink<Output = Result<CtrlRun, CtrlError>>,
) -> Result<CtrlRun, CtrlError> {
    let stop = || runtime::signals::received().is_some();
    let j = Joining {
        instance: &opts.instance,
        version: opts.version,
        startup: Duration::from_millis(cfg.lockstep.startup_timeout_ms),
        stop: &stop,
    };
    opts.transport.connect_ctrl(&j, opts.node_name.as_deref(), f)?
}

/// Options of [`serve`]: the instance to join and the controller side's own settings.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// The iceoryx2 instance the plant runs on.
    pub instance: String,
    /// The controller side's waits, time-outs and real-time set-up (`lockstep.ctrl_wait`,
    /// `lockstep.startup_timeout_ms`, `realtime.*`); its vehicle, step and pace are replaced by
    /// the plant's description.
    pub config: Config,
    /// The loop's transport (iceoryx2 by default).
    pub transport: Transport,
}

impl ServeOptions {
    /// Joins `instance` with the default settings.
    pub fn new(instance: &str) -> Self {
        Self { instance: instance.to_string(), config: Config::default(), transport: Transport::Iceoryx2 }
    }
}

/// The Rust SDK: serves the controller `make` builds from the plant's vehicle description on
/// `opts.instance`, in the one controller loop of quadstep's own controllers (same waits, STOP
/// handling, liveness and histograms), until the plant stops, dies, or SIGINT/SIGTERM arrives
/// (then the plant is told, by a STOP command). `make` gets the description and the config
/// that results from it. Sets up real time as `opts.config.realtime` asks (fatal only when
/// `realtime.required`).
pub fn serve<C: Controller>(
    opts: &ServeOptions,
    make: impl FnOnce(&VehicleInfo, &Config) -> C,
) -> Result<CtrlRun, CtrlError> {
    serve_on(opts, |cfg, granted| Serve { cfg, make, granted })
}

/// What both SDK entries do around their law: signals, the real-time set-up, the options of the
/// link; then the flight `f` builds from the config and what real time granted.
fn serve_on<'a, F: OnCtrlLink<Output = Result<CtrlRun, CtrlError>>>(
    opts: &'a ServeOptions,
    f: impl FnOnce(&'a Config, runtime::realtime::Granted) -> F,
) -> Result<CtrlRun, CtrlError> {
    runtime::signals::install();
    let cfg = &opts.config;
    let granted = runtime::realtime::setup(&cfg.realtime, cfg.realtime.ctrl_core).map_err(CtrlError::Realtime)?;
    let o = CtrlOptions {
        instance: opts.instance.clone(),
        version: PROTOCOL_VERSION,
        inject: None,
        node_name: None,
        transport: opts.transport.clone(),
        record_to: None,
    };
    with_link(cfg, &o, f(cfg, granted))
}

/// The Rust SDK for the 6-DoF quad: as [`serve`], with a law for the quad
/// ([`crate::quad::QuadController`]) that `make` builds from the plant's Vehicle and the config
/// it flies (its `[quad]` from the wire). A planar plant is refused by name at start-up.
pub fn serve_quad(
    opts: &ServeOptions,
    make: impl FnOnce(&VehicleInfo, &Config) -> Box<dyn crate::quad::QuadController>,
) -> Result<CtrlRun, CtrlError> {
    serve_on(opts, |cfg, granted| ServeQuad { cfg, make, granted })
}

/// A user's law for the quad, built by `make` from the plant's vehicle (the SDK).
struct ServeQuad<'a, M> {
    cfg: &'a Config,
    make: M,
    granted: runtime::realtime::Granted,
}

impl<M: FnOnce(&VehicleInfo, &Config) -> Box<dyn crate::quad::QuadController>> OnCtrlLink for ServeQuad<'_, M> {
    type Output = Result<CtrlRun, CtrlError>;
    fn go<L: runtime::link::CtrlEnd>(self, mut link: L, vehicle: VehicleInfo) -> Self::Output {
        let flown = of_kind(self.cfg, &vehicle, common::vehicle::Kind::Quad)?;
        let law = crate::quad::QuadResponder::new((self.make)(&vehicle, &flown), flown.sim.h);
        let run = runtime::controller_loop::run_with(&mut link, law, &flown, None, self.granted);
        Ok(CtrlRun { vehicle: Some(vehicle), ..run })
    }
}
