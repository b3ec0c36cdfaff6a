//! `esc-bridge` takes the plant's place in the lockstep loop and drives the motors
//! through a flight controller, without any change to the controller process.
//!
//! It speaks the plant's side of the contract (`common::wire` through
//! `transports::iox::PlantLink`), is the clock master at real-time pace (or,
//! when its command line asks, at free pace: for tests and bench-top checks), and
//! turns each accepted `Command` into motor values on the line:
//! - [`flight_controller`]: MSP as request and answer with a flight controller (the default):
//!   flow control, acknowledgements, read-back, a silent board; [`msp`]: MSP v1/v2 framing
//!   and the answer parser; [`board`]: start-up against the board;
//! - [`encoding`]: the protocol values, and the `'D'`/`'P'` framings for an MCU of your own
//!   (written once per tick, answered by nothing), behind [`encoding::Encoder`];
//! - [`calibration`]: rotor speed → throttle table;
//! - [`safety`]: arming, rate limit, disarm, motor stop on every exit path;
//! - [`serial`]: the line: a raw-mode termios device or `tcp:HOST:PORT`, read without waiting;
//! - [`source`]: the samples the controller sees, behind [`source::SensorSource`];
//! - [`bridge`]: the loop's vehicle and its outputs; [`cli`]: the process.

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
