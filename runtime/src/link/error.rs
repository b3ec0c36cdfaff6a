//! What a link reports: which side a process is, whether its peer lives, and how a link failed.
//!
//! One error for every transport, so that a loop and a process's exit code treat a failure alike
//! whatever carries the messages; each transport fills in its own variants (iceoryx2's and Zenoh's
//! sources arrive boxed, in words, so nothing here names a transport's crate).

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

/// A transport failure, naming the service or peer involved.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// An iceoryx2 call failed.
    #[error("iceoryx2: {what} on `{service}`{}", why.as_deref().map(|w| format!(": {w}")).unwrap_or_default())]
    Iceoryx {
        /// What was being done.
        what: &'static str,
        /// The service name.
        service: String,
        /// What it means for the loop, where we know.
        why: Option<String>,
        /// iceoryx2's error.
        #[source]
        source: IoxError,
    },
    /// The instance name is not allowed.
    #[error("instance `{0}`: allowed are 1–64 characters of A–Z, a–z, 0–9, _ and -")]
    BadInstance(String),
    /// Another process of the same role is live on this instance.
    #[error("another {role} is already running on instance `{instance}` (its {port} is taken); stop it or pick another --instance")]
    RoleTaken {
        /// The role.
        role: &'static str,
        /// The instance.
        instance: String,
        /// The port that could not be had.
        port: String,
        /// iceoryx2's error.
        #[source]
        source: IoxError,
    },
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
    /// This user's iceoryx2 domain is not safe to use (another user owns or can write part of it);
    /// the domain's own error, in words.
    #[error("{0}")]
    Domain(IoxError),
    /// The plant greeted but published no vehicle description in time.
    #[error(
        "the plant on instance `{instance}` greeted but published no vehicle description (quadstep/{instance}/vehicle)"
    )]
    NoVehicle {
        /// The instance.
        instance: String,
    },
    /// The plant's vehicle description is of another protocol version.
    #[error("the plant's vehicle description on instance `{instance}` is of protocol v{theirs}, this build speaks v2")]
    VehicleVersion {
        /// The instance.
        instance: String,
        /// Its version.
        theirs: u32,
    },
    /// A socket call failed (the datagram links of the benchmarks).
    #[error("socket {what} failed")]
    Socket {
        /// What was being done.
        what: &'static str,
        /// The system's error.
        #[source]
        source: std::io::Error,
    },
    /// A datagram too short for the message expected.
    #[error("a datagram of {bytes} bytes, shorter than the message expected")]
    ShortDatagram {
        /// Its length.
        bytes: usize,
    },
    /// A Zenoh call failed (the link between hosts).
    #[error("zenoh: {what} on `{key}`")]
    Zenoh {
        /// What was being done.
        what: &'static str,
        /// The key expression (or setting) involved.
        key: String,
        /// Zenoh's error.
        #[source]
        source: IoxError,
    },
    /// Another plant's liveliness token is up on this instance (Zenoh).
    #[error("another plant is already running on instance `{instance}` (its liveliness token `{key}` is up); stop it or pick another --instance")]
    ZenohRoleTaken {
        /// The instance.
        instance: String,
        /// The key expression of the tokens.
        key: String,
    },
    /// A termination signal arrived while waiting.
    #[error("interrupted by a signal")]
    Interrupted,
}

/// Whether the peer process is alive, judged by its identity from the handshake.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeerLiveness {
    /// The peer's process exists.
    Alive,
    /// The peer's process has exited (or was killed).
    Dead,
}

/// An iceoryx2 error as the source of a [`TransportError`].
pub type IoxError = Box<dyn std::error::Error + Send + Sync>;
