//! The iceoryx2 side of the contract: one node per process, the services of an
//! instance, the start-up handshake with its version check, and the two wait
//! strategies.
//!
//! Each direction is a publish–subscribe service plus an event service of the
//! same name: pub/sub alone never wakes a reader, so the sender notifies after
//! each send and a blocking reader sleeps on the event (through a WaitSet with
//! a timeout) and drains the listener when woken. The iceoryx2 `Config` is
//! built in code, so no config file is searched for and nothing is logged.

use std::fmt::Debug;
use std::time::Duration;

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::wire::{Command, Hello, Sample, ServiceNames, Truth, PROTOCOL_VERSION};

/// The iceoryx2 service flavour: inter-process, single-threaded ports.
pub type Ipc = ipc::Service;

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

    fn peer(self) -> Role {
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
    #[error("iceoryx2: {what} on `{service}`: {detail}")]
    Iceoryx {
        /// What was being done.
        what: &'static str,
        /// The service name.
        service: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// The instance name is not allowed.
    #[error("instance `{0}`: allowed are 1–64 characters of A–Z, a–z, 0–9, _ and -")]
    BadInstance(String),
    /// Another process of the same role is live on this instance.
    #[error(
        "another {role} is already running on instance `{instance}` ({detail}); stop it or pick another --instance"
    )]
    RoleTaken {
        /// The role.
        role: &'static str,
        /// The instance.
        instance: String,
        /// iceoryx2's error.
        detail: String,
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
         (message sizes {our_sizes:?}), the {peer} (pid {peer_pid}) speaks v{theirs} (sizes {their_sizes:?}); \
         rebuild both from the same version"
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
    /// iceoryx2's shared directory belongs to another user: the loop would be reachable by, or
    /// unreachable to, someone else.
    #[error(
        "{path} belongs to uid {owner}, this process runs as uid {me}: iceoryx2 resources of another user; \
         run both processes as uid {owner}, or (if that user's runs are over) remove {path} and /dev/shm/iox2_*"
    )]
    ForeignOwner {
        /// The path checked.
        path: String,
        /// Its owner.
        owner: u32,
        /// Our effective uid.
        me: u32,
    },
    /// A termination signal arrived while waiting.
    #[error("interrupted by a signal")]
    Interrupted,
}

fn iox<'a>(what: &'static str, service: &'a str) -> impl FnOnce(String) -> TransportError + 'a {
    move |detail| TransportError::Iceoryx { what, service: service.to_string(), detail }
}

/// The iceoryx2 config built in code: defaults, nothing read from disk.
pub fn iceoryx_config() -> Config {
    Config::default()
}

/// Creates this process's node, after removing stale resources of dead nodes.
pub fn create_node(role: Role, instance: &str) -> Result<Node<Ipc>, TransportError> {
    create_named_node(&role.node_name(instance), instance)
}

fn create_named_node(name: &str, instance: &str) -> Result<Node<Ipc>, TransportError> {
    if !crate::wire::valid_instance(instance) {
        return Err(TransportError::BadInstance(instance.to_string()));
    }
    check_ownership(ICEORYX_ROOT)?;
    set_log_level(LogLevel::Error);
    let cfg = iceoryx_config();
    let name = name.to_string();
    let node_name = NodeName::new(&name).map_err(|e| iox("node name", &name)(format!("{e:?}")))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(&cfg)
        // We handle SIGINT/SIGTERM ourselves so the run ends cleanly with its outputs.
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| iox("create node", &name)(format!("{e:?}")))?;
    remove_dead_nodes(&node);
    Ok(node)
}

/// iceoryx2's root directory with the default config.
pub const ICEORYX_ROOT: &str = "/tmp/iceoryx2";

/// Refuses to start when `path` (iceoryx2's root) exists and belongs to another user.
pub fn check_ownership(path: &str) -> Result<(), TransportError> {
    use std::os::unix::fs::MetadataExt;
    if let Ok(m) = std::fs::metadata(path) {
        // SAFETY: geteuid has no preconditions.
        let me = unsafe { libc::geteuid() };
        if m.uid() != me {
            return Err(TransportError::ForeignOwner { path: path.to_string(), owner: m.uid(), me });
        }
    }
    Ok(())
}

/// Removes the resources of every dead iceoryx2 node (a crashed earlier run); returns how many.
pub fn remove_dead_nodes(node: &Node<Ipc>) -> usize {
    let mut n = 0;
    let _ = Node::<Ipc>::list(node.config(), |s| {
        if let NodeState::Dead(dead) = s {
            if dead.try_remove_stale_resources().is_ok() {
                n += 1;
            }
        }
        CallbackProgression::Continue
    });
    n
}

/// State of a peer node as seen by a liveness scan (~0.3 ms: call on timeouts, not per tick).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeerLiveness {
    /// The peer's node exists and its process is alive.
    Alive,
    /// The peer's node exists but its process died.
    Dead,
    /// No node of the peer exists.
    Absent,
}

/// Scans the nodes for `role` on `instance`.
pub fn peer_liveness(node: &Node<Ipc>, role: Role, instance: &str) -> PeerLiveness {
    let want = role.node_name(instance);
    let mut state = PeerLiveness::Absent;
    let _ = Node::<Ipc>::list(node.config(), |s| {
        let hit = |d: &Option<iceoryx2::node::NodeDetails>| d.as_ref().is_some_and(|d| d.name().as_str() == want);
        match &s {
            NodeState::Alive(v) if hit(v.details()) => {
                state = PeerLiveness::Alive;
                return CallbackProgression::Stop;
            }
            NodeState::Dead(v) if hit(v.details()) => state = PeerLiveness::Dead,
            _ => {}
        }
        CallbackProgression::Continue
    });
    state
}

/// A direction of the loop: a pub/sub service and its event service.
fn pubsub<T: Debug + ZeroCopySend>(
    node: &Node<Ipc>,
    name: &str,
    history: usize,
) -> Result<PubSubFactory<Ipc, T, ()>, TransportError> {
    let sn = ServiceName::new(name).map_err(|e| iox("service name", name)(format!("{e:?}")))?;
    node.service_builder(&sn)
        .publish_subscribe::<T>()
        .history_size(history)
        .subscriber_max_buffer_size(history.max(4))
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(4)
        .max_nodes(8)
        .open_or_create()
        .map_err(|e| iox("open pub/sub service", name)(format!("{e:?}")))
}

fn event(
    node: &Node<Ipc>,
    name: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>, TransportError> {
    let sn = ServiceName::new(name).map_err(|e| iox("service name", name)(format!("{e:?}")))?;
    node.service_builder(&sn)
        .event()
        .max_notifiers(2)
        .max_listeners(2)
        .max_nodes(8)
        .open_or_create()
        .map_err(|e| iox("open event service", name)(format!("{e:?}")))
}

/// One process's end of the loop: sends `Tx`, receives `Rx`.
pub struct Link<Tx: Debug + ZeroCopySend + 'static, Rx: Debug + ZeroCopySend + 'static> {
    /// This process's node.
    pub node: Node<Ipc>,
    /// The instance.
    pub instance: String,
    /// This side's role.
    pub role: Role,
    tx_service: PubSubFactory<Ipc, Tx, ()>,
    tx_event: iceoryx2::service::port_factory::event::PortFactory<Ipc>,
    publisher: Publisher<Ipc, Tx, ()>,
    notifier: Notifier<Ipc>,
    subscriber: Subscriber<Ipc, Rx, ()>,
    /// The event listener of the receive direction (for the block strategy).
    pub listener: Listener<Ipc>,
    hello_pub: Publisher<Ipc, Hello, ()>,
    hello_sub: Subscriber<Ipc, Hello, ()>,
    truth: Option<Publisher<Ipc, Truth, ()>>,
}

/// The plant's end: sends samples, receives commands.
pub type PlantLink = Link<Sample, Command>;
/// The controller's end: sends commands, receives samples.
pub type CtrlLink = Link<Command, Sample>;

impl<Tx: Debug + ZeroCopySend + Copy + 'static, Rx: Debug + ZeroCopySend + Copy + 'static> Link<Tx, Rx> {
    fn open(role: Role, instance: &str, tx_name: &str, rx_name: &str) -> Result<Self, TransportError> {
        let node = create_node(role, instance)?;
        let names = ServiceNames::new(instance);
        let tx_service = pubsub::<Tx>(&node, tx_name, 0)?;
        let tx_event = event(&node, tx_name)?;
        let rx_service = pubsub::<Rx>(&node, rx_name, 0)?;
        let rx_event = event(&node, rx_name)?;
        // Receive side first, so the peer's handshake sees our subscriber.
        let listener =
            rx_event.listener_builder().create().map_err(|e| iox("create listener", rx_name)(format!("{e:?}")))?;
        let subscriber = rx_service
            .subscriber_builder()
            .create()
            .map_err(|e| iox("create subscriber", rx_name)(format!("{e:?}")))?;
        let publisher = tx_service.publisher_builder().create().map_err(|e| TransportError::RoleTaken {
            role: role.name(),
            instance: instance.to_string(),
            detail: format!("publisher on `{tx_name}`: {e:?}"),
        })?;
        let notifier =
            tx_event.notifier_builder().create().map_err(|e| iox("create notifier", tx_name)(format!("{e:?}")))?;
        let (our_hello, their_hello) = match role {
            Role::Plant => (&names.hello_plant, &names.hello_ctrl),
            Role::Ctrl => (&names.hello_ctrl, &names.hello_plant),
        };
        let hello_pub = pubsub::<Hello>(&node, our_hello, 1)?.publisher_builder().create().map_err(|e| {
            TransportError::RoleTaken {
                role: role.name(),
                instance: instance.to_string(),
                detail: format!("publisher on `{our_hello}`: {e:?}"),
            }
        })?;
        let hello_sub = pubsub::<Hello>(&node, their_hello, 1)?
            .subscriber_builder()
            .create()
            .map_err(|e| iox("create subscriber", their_hello)(format!("{e:?}")))?;
        let truth = if role == Role::Plant {
            Some(
                pubsub::<Truth>(&node, &names.truth, 0)?
                    .publisher_builder()
                    .create()
                    .map_err(|e| iox("create publisher", &names.truth)(format!("{e:?}")))?,
            )
        } else {
            None
        };
        Ok(Self {
            node,
            instance: instance.to_string(),
            role,
            tx_service,
            tx_event,
            publisher,
            notifier,
            subscriber,
            listener,
            hello_pub,
            hello_sub,
            truth,
        })
    }

    /// Greets the peer and waits for its greeting and its receive ports; checks the version.
    ///
    /// `version` is this build's [`PROTOCOL_VERSION`] except in tests of the refusal.
    pub fn handshake(&self, version: u32, timeout: Duration, stop: &dyn Fn() -> bool) -> Result<Hello, TransportError> {
        let ours = Hello::ours(version);
        self.hello_pub.send_copy(ours).map_err(|e| iox("send hello", "hello")(format!("{e:?}")))?;
        let start = std::time::Instant::now();
        let mut peer: Option<Hello> = None;
        loop {
            if stop() {
                return Err(TransportError::Interrupted);
            }
            // Delivers our history (the hello) to a peer that subscribed after we sent it.
            let _ = self.hello_pub.update_connections();
            if peer.is_none() {
                if let Ok(Some(h)) = self.hello_sub.receive() {
                    let h = *h;
                    if h.version != ours.version || h.sizes != ours.sizes {
                        return Err(TransportError::VersionMismatch {
                            instance: self.instance.clone(),
                            ours_role: self.role.name(),
                            ours: ours.version,
                            our_sizes: ours.sizes,
                            peer: self.role.peer().name(),
                            peer_pid: h.pid,
                            theirs: h.version,
                            their_sizes: h.sizes,
                        });
                    }
                    peer = Some(h);
                }
            }
            let ports_ready = self.tx_service.dynamic_config().number_of_subscribers() >= 1
                && self.tx_event.dynamic_config().number_of_listeners() >= 1;
            if let (Some(h), true) = (peer, ports_ready) {
                let _ = self.publisher.update_connections();
                return Ok(h);
            }
            if start.elapsed() > timeout {
                return Err(TransportError::PeerTimeout {
                    peer: self.role.peer().name(),
                    instance: self.instance.clone(),
                    timeout_ms: timeout.as_millis() as u64,
                });
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Sends one message and notifies the peer's listener (zero-copy loan, write, send).
    ///
    /// iceoryx2 0.10's `loan_uninit` allocates one 48-byte shared state per sample
    /// (`ChunkMutSharedState::new` → `SingleThreaded::new`); nothing else here allocates.
    #[inline]
    pub fn send(&self, msg: Tx) -> Result<(), TransportError> {
        let s = self.publisher.loan_uninit().map_err(|e| iox("loan", "tx")(format!("{e:?}")))?;
        s.write_payload(msg).send().map_err(|e| iox("send", "tx")(format!("{e:?}")))?;
        self.notifier.notify().map_err(|e| iox("notify", "tx")(format!("{e:?}")))?;
        Ok(())
    }

    /// Takes the next received message, if any (copied out: messages are small and `Copy`).
    #[inline]
    pub fn try_receive(&self) -> Result<Option<Rx>, TransportError> {
        match self.subscriber.receive() {
            Ok(Some(s)) => Ok(Some(*s)),
            Ok(None) => Ok(None),
            Err(e) => Err(iox("receive", "rx")(format!("{e:?}"))),
        }
    }

    /// Delivers our start-up greeting (kept as history) to a peer that subscribed since.
    #[inline]
    pub fn refresh_greeting(&self) {
        let _ = self.hello_pub.update_connections();
    }

    /// Sleeps on the receive event until a notification or `timeout`, then drains all pending ones.
    ///
    /// This is `Listener::timed_wait` rather than a `WaitSet`: with one attachment they do the
    /// same, and iceoryx2 0.10's `WaitSet::wait_and_process_once_with_timeout` allocates twice
    /// per call (measured with the counting allocator), which the tick path must not.
    #[inline]
    pub fn wait_event(&self, timeout: Duration) {
        let _ = self.listener.timed_wait(|_| {}, timeout);
    }

    /// Drains pending event notifications without blocking.
    #[inline]
    pub fn drain_events(&self) {
        let _ = self.listener.try_wait(|_| {});
    }

    /// Whether the peer node is alive (a node scan, ~0.3 ms).
    pub fn peer_liveness(&self) -> PeerLiveness {
        peer_liveness(&self.node, self.role.peer(), &self.instance)
    }
}

impl PlantLink {
    /// Opens the plant's end of `instance`.
    pub fn open_plant(instance: &str) -> Result<Self, TransportError> {
        let n = ServiceNames::new(instance);
        Self::open(Role::Plant, instance, &n.sample, &n.command)
    }

    /// Publishes the truth of a tick (for loggers; the controller never subscribes).
    #[inline]
    pub fn send_truth(&self, t: Truth) {
        if let Some(p) = &self.truth {
            let _ = p.send_copy(t);
        }
    }
}

impl CtrlLink {
    /// Opens the controller's end of `instance`.
    pub fn open_ctrl(instance: &str) -> Result<Self, TransportError> {
        let n = ServiceNames::new(instance);
        Self::open(Role::Ctrl, instance, &n.command, &n.sample)
    }
}

/// A read-only observer of an instance's truth stream (progress bars, soak reports).
pub struct TruthMonitor {
    _node: Node<Ipc>,
    sub: Subscriber<Ipc, Truth, ()>,
    latest: Option<Truth>,
}

impl TruthMonitor {
    /// Subscribes to `quadstep/<instance>/truth` from a node of its own.
    pub fn open(instance: &str) -> Result<Self, TransportError> {
        let node = create_named_node(&format!("quadstep-monitor-{instance}"), instance)?;
        let name = ServiceNames::new(instance).truth;
        let sub = pubsub::<Truth>(&node, &name, 0)?
            .subscriber_builder()
            .create()
            .map_err(|e| iox("create subscriber", &name)(format!("{e:?}")))?;
        Ok(Self { _node: node, sub, latest: None })
    }

    /// The newest truth message seen so far (drains what is pending).
    pub fn latest(&mut self) -> Option<Truth> {
        while let Ok(Some(s)) = self.sub.receive() {
            self.latest = Some(*s);
        }
        self.latest
    }
}

/// This build's protocol version (re-exported for callers of `handshake`).
pub const VERSION: u32 = PROTOCOL_VERSION;

/// A fresh instance id: pid and clock, unique per run on this host.
pub fn fresh_instance() -> String {
    format!("run-{}-{:x}", std::process::id(), crate::rt::now_ns() & 0xffff_ffff)
}
