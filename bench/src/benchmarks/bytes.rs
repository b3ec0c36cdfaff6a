//! The wire messages as bytes (`runtime::link::bytes`), for the raw-page baseline.

pub use runtime::link::bytes::{as_bytes, from_bytes, WireBytes as Pod};
