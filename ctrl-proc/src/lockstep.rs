//! The controller process's run over iceoryx2: connect, then the one controller loop
//! (`common::controller_loop::run`) with the config's control law.

use std::time::Duration;

use common::config::Config;
use common::transport::{CtrlLink, TransportError};
use common::ConfigError;

pub use common::controller_loop::{CtrlRun, Inject};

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
}

/// Runs the controller until the plant stops, dies, or a signal arrives.
pub fn run(cfg: &Config, opts: &CtrlOptions, granted: common::rt::Granted) -> Result<CtrlRun, CtrlError> {
    let ctrl = AnyController::from_config(cfg)?;
    let stop = || common::signals::received().is_some();
    let startup = Duration::from_millis(cfg.lockstep.startup_timeout_ms);
    let mut link = match &opts.node_name {
        Some(n) => CtrlLink::connect_ctrl_as(&opts.instance, n, opts.version, startup, &stop)?,
        None => CtrlLink::connect_ctrl(&opts.instance, opts.version, startup, &stop)?,
    };
    Ok(common::controller_loop::run(&mut link, ctrl, cfg, opts.inject, granted))
}
