//! The wire messages as bytes (`common::link::bytes`), for the raw-page baseline.

pub use common::link::bytes::{as_bytes, from_bytes, WireBytes as Pod};
