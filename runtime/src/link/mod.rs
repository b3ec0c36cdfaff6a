//! The seam between a loop and its transport: send, receive, wait with a deadline.
//!
//! One clock-master loop (`clock_master`) and one controller loop
//! (`controller_loop`) run over any [`Link`]: iceoryx2 between processes and Zenoh between
//! hosts (the `transports` crate, the only one that knows either), the in-process link of
//! `quadstep sim` ([`InProcess`]: the controller answers inside `send`), and Unix
//! datagram and UDP sockets ([`dgram`], the baselines of `quadstep bench`).
//! Every method is called on the tick path: none may allocate, lock or log beyond
//! what the transport itself does per message (iceoryx2 0.10: one 48-byte loan).

pub mod bytes;
pub mod dgram;
mod error;
mod in_process;

use std::time::Duration;

pub use in_process::InProcess;

use common::wire::{Command, Sample, Truth};
pub use error::{Cause, PeerLiveness, Role, SocketError, TransportError};

/// One end of a loop: sends `Out`, receives `In`.
pub trait Link {
    /// What this end sends.
    type Out: Copy;
    /// What this end receives.
    type In: Copy;
    /// Whether the loop runs on the wall clock (false: the in-process link, whose
    /// stamps are all 0 and whose latencies are not recorded: there is no transport to time).
    const TIMED: bool = true;
    /// Allocations the transport makes per message sent (iceoryx2 0.10: one loan), counted so a
    /// test can tell them from the loop's own (which must be none).
    const ALLOCS_PER_SEND: u64 = 0;

    /// Sends one message (and wakes a blocked peer).
    fn send(&mut self, m: Self::Out) -> Result<(), TransportError>;
    /// Readies the next `send` ahead of it, off the path from a received message to the answer
    /// (iceoryx2: the loan). The default does nothing.
    #[inline]
    fn prepare(&mut self) {}
    /// The next received message, if one is pending; never blocks.
    fn try_receive(&mut self) -> Result<Option<Self::In>, TransportError>;
    /// Sleeps until a message may be pending or `timeout` has passed (a spurious wake-up is allowed).
    fn wait(&mut self, timeout: Duration);
    /// Allocations counted for this link's loop so far: the whole process's (but for threads that
    /// opted out), or only the calling thread's for a transport whose own threads allocate per
    /// message by design (Zenoh's runtime).
    #[inline]
    fn allocations() -> u64 {
        crate::alloc_count::allocations()
    }
    /// Whether the peer's process is alive (one system call at most).
    fn peer_liveness(&mut self) -> PeerLiveness {
        PeerLiveness::Alive
    }
    /// The peer's process id, when it is another process known by its greeting (a scenario's
    /// `controller_stall`/`controller_kill` signal it); `None` in-process.
    fn peer_pid(&self) -> Option<u32> {
        None
    }
}

/// The clock master's end (the plant, an ESC bridge): sends samples, receives commands.
pub trait PlantEnd: Link<Out = Sample, In = Command> {
    /// Publishes the truth of a tick for loggers and monitors; true if a message was sent
    /// (the controller never reads it).
    fn send_truth(&mut self, _t: Truth) -> bool {
        false
    }
    /// Takes a restarted controller's greeting; true when a new one was accepted.
    fn accept_new_peer(&mut self) -> bool {
        false
    }
    /// Keeps our greeting deliverable to a controller that subscribes later.
    fn refresh_greeting(&mut self) {}
}

/// The controller's end: sends commands, receives samples.
pub trait CtrlEnd: Link<Out = Command, In = Sample> {}

impl<L: Link<Out = Command, In = Sample>> CtrlEnd for L {}
