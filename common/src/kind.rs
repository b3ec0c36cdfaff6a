//! Which vehicle flies: a leaf of the contract, so the config, the faults and the vehicle
//! description can all name it without importing one another.

use serde::{Deserialize, Serialize};

/// Which vehicle: `sim.vehicle` in a config, and the wire's `kind` (`common::vehicle::Kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
#[value(rename_all = "lower")]
pub enum VehicleKind {
    /// The paper's planar quadrotor, two rotors.
    #[default]
    Planar,
    /// The 6-DoF quadrotor, four rotors.
    Quad,
}
