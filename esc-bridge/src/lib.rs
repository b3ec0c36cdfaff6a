//! `esc-bridge` takes the plant's place in the lockstep loop and drives two
//! real ESCs, without any change to the controller.
//!
//! It speaks the plant's side of the contract (`common::wire` v1 through
//! `common::transport::PlantLink`), is the clock master at real-time pace (or,
//! when its command line asks, at free pace: for tests and bench-top checks), and
//! turns each accepted `Command` into one ESC frame:
//! - [`encoding`]: DShot, MSP `MSP_SET_MOTOR`, PWM/OneShot125 behind [`encoding::Encoder`];
//! - [`calibration`]: rotor speed → throttle table;
//! - [`safety`]: arming, rate limit, disarm, motor stop on every exit path;
//! - [`serial`]: the raw-mode termios line;
//! - [`source`]: the samples the controller sees, behind [`source::SensorSource`];
//! - [`bridge`]: the loop; [`cli`]: the process.

pub mod board;
pub mod bridge;
pub mod calibration;
pub mod cli;
pub mod config;
pub mod encoding;
pub mod flight_controller;
pub mod msp;
pub mod safety;
pub mod serial;
pub mod source;
