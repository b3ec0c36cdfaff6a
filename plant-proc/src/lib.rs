//! `plant-proc` is the simulated vehicle as a process: the clock master of the lockstep loop
//! flying [`Plant`] (from the `vehicles` crate, re-exported here with its [`dynamics`] and
//! [`noise`]) with its failsafe (descend and recover).
//! - [`vehicle`]: `SimVehicle`, the plant as the clock master's vehicle, and `RecordedVehicle`, a
//!   recorded run replayed tick by tick;
//! - [`process`]: the process's run over the chosen transport and its outputs;
//! - [`failsafe`]: what the plant flies when the controller is lost;
//! - [`cli`]: the `plant-proc` command line.

pub mod cli;
pub mod failsafe;
pub mod process;
pub mod vehicle;

pub use vehicles::planar::{dynamics, noise, Plant};
