//! Betaflight SITL as the flight stack (issue 26): quadstep's 6-DoF quad flown by Betaflight's
//! own rate and attitude loops, with a companion computer's position loop above it.
//!
//! - [`frames`]: quadstep's frames and units to Betaflight SITL's packets and back.
//! - [`position`]: the companion computer's position loop, reference to ANGLE-mode sticks.
//! - [`sitl`]: the firmware as a child process and its MSP line.
//! - [`adapter`]: the controller the Rust SDK runs: a state packet out, a motor packet back.
//! - [`cli`]: `quadstep betaflight`, the adapter's process.

pub mod adapter;
pub mod cli;
pub mod frames;
pub mod position;
pub mod sitl;
