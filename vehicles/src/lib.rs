//! `vehicles` holds the simulated vehicles, the physics alone: no loop, no transport, no process.
//! The clock master flies them through `plant-proc`'s `SimVehicle`; the ESC bridge uses one as its
//! simulated sensor source.
//! - [`gaussian`]: the sensors' seeded Gaussian noise, shared by both;
//! - [`planar`]: the paper's planar quadrotor, (8)–(11);
//! - [`quad`]: the 6-DoF quadrotor with four rotors of the paper's Remark 2 (X or + layout).

pub mod gaussian;
pub mod planar;
pub mod quad;
