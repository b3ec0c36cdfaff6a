//! `transports` carries the runtime's [`runtime::link::Link`] between processes and hosts.
//!
//! The only crate that names iceoryx2 or Zenoh: [`iox`] is iceoryx2 shared memory on one host
//! (with [`domain`], where this user's iceoryx2 resources live and the checks that keep them
//! private), [`zenoh_link`] is Zenoh between hosts, [`choice`] is the one `--transport` choice
//! every process that runs a loop takes, and [`connect`] the one way a side connects over it.

pub mod choice;
pub mod connect;
pub mod domain;
pub mod iox;
pub mod zenoh_link;

pub use choice::{check_faults, check_zenoh_config, parse_transport, Transport, TransportArgError, TransportArgs};
pub use connect::{Joining, OnCtrlLink, OnPlantLink, PlantHandshake};
