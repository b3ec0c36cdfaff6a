//! `runtime` runs the contract: the loops, the seams they run over, and what they record.
//!
//! One clock-master loop ([`clock_master`]) drives a vehicle over a [`link::Link`]; one controller
//! loop ([`controller_loop`]) answers over the same kind of link. Around them: the records of a
//! run and how it ended ([`record`], streamed to disk as the loop runs by [`spool`], [`outcome`]), fault injection ([`faults`]), the watcher
//! ([`watch`]), the real-time set-up and clocks ([`realtime`]), the latency histograms
//! ([`histogram`]), signals ([`signals`]) and the counting allocator
//! that proves the tick path allocates nothing ([`alloc_count`]).

pub mod alloc_count;
pub mod clock_master;
pub mod controller_loop;
pub mod faults;
pub mod histogram;
pub mod link;
pub mod outcome;
pub mod realtime;
pub mod record;
pub mod signals;
pub mod spool;
pub mod watch;
