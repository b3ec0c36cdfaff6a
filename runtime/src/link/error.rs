//! What a link reports: which side a process is, whether its peer lives, and how a link failed.
//!
//! One error for what every link shares (the handshake, the peer, the version, a signal), so that
//! a loop and a process's exit code treat those alike whatever carries the messages; a failure of
//! the transport itself is that transport's own error, carried boxed in [`TransportError::Link`]
//! (iceoryx2's and Zenoh's in crate `transports`, a socket's [`SocketError`] here), so nothing here
//! names a transport's crate.

/// Which side of the loop this process is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The plant (or an ESC bridge): clock master, publishes samples.
    Plant,
    /// The controller: answers samples with commands.
    Ctrl,
}

impl Role {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Role::Plant => "plant",
            Role::Ctrl => "ctrl",
        }
    }

    /// The other side.
    pub fn peer(self) -> Role {
        match self {
            Role::Plant => Role::Ctrl,
            Role::Ctrl => Role::Plant,
        }
    }

    /// The iceoryx2 node name of this role on `instance`.
    pub fn node_name(self, instance: &str) -> String {
        format!("quadstep-{}-{instance}", self.name())
    }
}

impl TransportError {
    /// The exit code of every process whose handshake ended this way (PROTOCOL.md §5): 5 for a
    /// signal, 3 for a peer that died or left in it; 4 for any other start-up failure.
    pub fn startup_exit(&self) -> u8 {
        match self {
            Self::Interrupted => crate::outcome::EXIT_SIGNAL,
            Self::PeerDiedInHandshake { .. } | Self::PeerLeftInHandshake { .. } => crate::outcome::EXIT_PEER_DEAD,
            _ => crate::outcome::EXIT_STARTUP,
        }
    }
}

/// A transport failure, naming the service or peer involved.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The instance name is not allowed.
    #[error("instance `{0}`: allowed are 1–64 characters of A–Z, a–z, 0–9, _ and -")]
    BadInstance(String),
    /// The peer greeted, then its process exited before the handshake was done.
    #[error("the {peer} (pid {pid}) on instance `{instance}` exited during the handshake")]
    PeerDiedInHandshake {
        /// The peer role.
        peer: &'static str,
        /// Its pid, from its greeting.
        pid: u32,
        /// The instance.
        instance: String,
    },
    /// The peer greeted, then closed its greeting port before the handshake was done while its
    /// process lives on (a controller that refused what it was offered, inside a process that
    /// goes on).
    #[error("the {peer} (pid {pid}) on instance `{instance}` left during the handshake: it closed its ports, its process lives on")]
    PeerLeftInHandshake {
        /// The peer role.
        peer: &'static str,
        /// Its pid, from its greeting.
        pid: u32,
        /// The instance.
        instance: String,
    },
    /// The peer did not appear in time.
    #[error("no {peer} appeared on instance `{instance}` within {timeout_ms} ms")]
    PeerTimeout {
        /// The peer role.
        peer: &'static str,
        /// The instance.
        instance: String,
        /// The timeout.
        timeout_ms: u64,
    },
    /// The peer speaks another protocol version or was built with other message layouts.
    #[error(
        "protocol mismatch on instance `{instance}`: this {ours_role} speaks protocol v{ours} \
         (message sizes {}), the {peer} (pid {peer_pid}) speaks v{theirs} (message sizes {}); \
         rebuild both from the same version",
        common::wire::sizes_text(*our_sizes),
        common::wire::sizes_text(*their_sizes)
    )]
    VersionMismatch {
        /// The instance.
        instance: String,
        /// Our role.
        ours_role: &'static str,
        /// Our version.
        ours: u32,
        /// Our message sizes.
        our_sizes: [u32; 3],
        /// Peer role.
        peer: &'static str,
        /// Peer pid.
        peer_pid: u32,
        /// Peer version.
        theirs: u32,
        /// Peer message sizes.
        their_sizes: [u32; 3],
    },
    /// The plant greeted but published no vehicle description in time.
    #[error(
        "the plant on instance `{instance}` greeted but published no vehicle description (quadstep/{instance}/vehicle)"
    )]
    NoVehicle {
        /// The instance.
        instance: String,
    },
    /// The plant's vehicle description is of another protocol version.
    #[error(
        "the plant's vehicle description on instance `{instance}` is of protocol v{theirs}, this build speaks v{}",
        common::wire::PROTOCOL_VERSION
    )]
    VehicleVersion {
        /// The instance.
        instance: String,
        /// Its version.
        theirs: u32,
    },
    /// A datagram too short for the message expected.
    #[error("a datagram of {bytes} bytes, shorter than the message expected")]
    ShortDatagram {
        /// Its length.
        bytes: usize,
    },
    /// A termination signal arrived while waiting.
    #[error("interrupted by a signal")]
    Interrupted,
    /// The transport itself failed, in its own error (iceoryx2's, Zenoh's, a socket's).
    #[error(transparent)]
    Link(Cause),
}

/// A socket call of the datagram links failed (the benchmarks' Unix-datagram and UDP ends).
#[derive(Debug, thiserror::Error)]
#[error("socket {what} failed")]
pub struct SocketError {
    /// What was being done.
    pub what: &'static str,
    /// The system's error.
    #[source]
    pub source: std::io::Error,
}

impl From<SocketError> for TransportError {
    fn from(e: SocketError) -> Self {
        TransportError::Link(Box::new(e))
    }
}

/// Whether the peer is there, judged by its identity from the handshake and by its ports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeerLiveness {
    /// The peer's process exists and holds its send port.
    Alive,
    /// The peer's process has exited (or was killed).
    Dead,
    /// The peer's process lives, but it closed its send port on the instance (it left the run:
    /// an SDK controller that refused the vehicle inside a process that goes on, say). Nothing
    /// will come from it, as from a dead one.
    Left,
}

/// An underlying error, boxed: a transport's own error in [`TransportError::Link`], or the
/// source of one (iceoryx2's and Zenoh's errors, in words).
pub type Cause = Box<dyn std::error::Error + Send + Sync>;
