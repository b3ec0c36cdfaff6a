//! `bench` is the test bench in the hardware sense: the `quadstep` launcher
//! (the front door users run), the in-process simulation it compares against,
//! the instruments (reports, tables) and the benchmarks.

pub mod benchmarks;
pub mod cli;
pub mod compare;
pub mod conform;
pub mod doctor;
pub mod launcher;
pub mod ls;
pub mod outputs;
pub mod quad;
pub mod replay;
pub mod report;
pub mod scenario;
pub mod sim;
pub mod sweep;
