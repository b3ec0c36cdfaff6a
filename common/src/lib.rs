//! `common` is the contract between the plant and the controller, and nothing more.
//!
//! Both processes, and any ESC bridge that replaces the plant, share only this
//! crate: the configuration with the paper's defaults and its validation, the
//! actuator allocation and saturation (2)–(5), (12)–(18), the trajectory
//! pre-filter, the Lyapunov/LMI gain check (placed here and not in `ctrl-proc`
//! because config validation must refuse bad gains wherever a config is
//! loaded), the per-run metrics, and the wire messages.

pub mod actuator;
pub mod config;
pub mod control;
pub mod error;
pub mod faults;
pub mod judge;
pub mod kind;
pub mod lyapunov;
pub mod metrics;
pub mod paper;
pub mod prefilter;
pub mod quad;
pub mod vehicle;

/// The wire contract (its own crate, the leaf of the workspace), re-exported.
pub use wire;

pub use actuator::{Actuator, Allocation, Clamp, ThrustFirst, Wrench};
pub use config::{Config, ConfigError, ControllerKind};
pub use prefilter::{Reference, Trajectory};
pub use wire::State;
