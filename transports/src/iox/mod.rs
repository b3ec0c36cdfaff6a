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
use iceoryx2::prelude::Path as IoxPath;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::{PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

use crate::domain::Domain;
use common::wire::{Command, Header, Hello, Sample, ServiceNames, Truth, VehicleInfo, PROTOCOL_VERSION};
use runtime::link::{Cause, PeerLiveness, Role, TransportError};

mod handshake;
mod monitor;

use handshake::*;
pub use monitor::*;

/// A wire message as iceoryx2 carries it: the same bytes (`repr(transparent)`), declared
/// `ZeroCopySend` here because the messages are the contract's and know nothing of iceoryx2 (a
/// trait of another crate cannot be implemented for a type of a third).
#[derive(Debug, Clone, Copy)]
#[repr(transparent)]
pub struct Msg<T>(pub T);

/// Declares the wire messages shareable through iceoryx2 under their explicit type names (the
/// names are part of the contract: without them iceoryx2 derives one from the Rust path, and two
/// separately built binaries fail with `IncompatibleTypes`).
macro_rules! zero_copy_send {
    ($($t:ty => $name:literal),* $(,)?) => {$(
        // SAFETY: every wire message is `#[repr(C)]`, fixed-size, of integers and floats only
        // (no pointers, no padding: the layout test in `wire` pins the sizes), the same bytes in
        // every process and language that maps the page; `Msg` is transparent over it.
        unsafe impl ZeroCopySend for Msg<$t> {
            unsafe fn type_name() -> &'static str {
                $name
            }
        }
    )*};
}

zero_copy_send!(
    Header => "quadstep::Header",
    Sample => "quadstep::Sample",
    Command => "quadstep::Command",
    Truth => "quadstep::Truth",
    Hello => "quadstep::Hello",
    VehicleInfo => "quadstep::Vehicle",
);

/// The iceoryx2 service flavour: inter-process, single-threaded ports.
pub type Ipc = ipc::Service;

/// What failed in iceoryx2, naming the service or the port; a [`TransportError::Link`].
#[derive(Debug, thiserror::Error)]
pub enum IoxError {
    /// An iceoryx2 call failed.
    #[error("iceoryx2: {what} on `{service}`{}", why.as_deref().map(|w| format!(": {w}")).unwrap_or_default())]
    Call {
        /// What was being done.
        what: &'static str,
        /// The service name.
        service: String,
        /// What it means for the loop, where we know.
        why: Option<String>,
        /// iceoryx2's error, in words.
        #[source]
        source: Cause,
    },
    /// Another process of the same role is live on this instance.
    #[error("another {role} is already running on instance `{instance}` (its {port} is taken); stop it or pick another --instance")]
    RoleTaken {
        /// The role.
        role: &'static str,
        /// The instance.
        instance: String,
        /// The port that could not be had.
        port: String,
        /// iceoryx2's error, in words.
        #[source]
        source: Cause,
    },
}

impl From<IoxError> for TransportError {
    fn from(e: IoxError) -> Self {
        TransportError::Link(Box::new(e))
    }
}

fn iox<'a, E: std::error::Error + Send + Sync + 'static>(
    what: &'static str,
    service: &'a str,
) -> impl FnOnce(E) -> TransportError + 'a {
    move |e| IoxError::Call { what, service: service.to_string(), why: None, source: in_words(&e) }.into()
}

fn iox_why<'a, E: std::error::Error + Send + Sync + 'static>(
    what: &'static str,
    service: &'a str,
    why: String,
) -> impl FnOnce(E) -> TransportError + 'a {
    move |e| IoxError::Call { what, service: service.to_string(), why: Some(why), source: in_words(&e) }.into()
}

/// An iceoryx2 error as a person reads it. iceoryx2 0.10 displays its errors as
/// `TypeName::Variant` (`PublisherCreateError::ExceedsMaxSupportedPublishers`); that becomes the
/// variant in words ("exceeds max supported publishers"). Any other text is kept as it is.
fn in_words(e: &dyn std::error::Error) -> Cause {
    Box::new(IoxWords(iceoryx_words(&e.to_string())))
}

/// [`in_words`]'s text.
pub fn iceoryx_words(text: &str) -> String {
    let variant = match text.split_once("::") {
        Some((ty, v)) if !ty.is_empty() && [ty, v].iter().all(|p| p.chars().all(|c| c.is_ascii_alphanumeric())) => v,
        _ => return text.to_string(),
    };
    let mut out = String::new();
    for (i, c) in variant.chars().enumerate() {
        if c.is_ascii_uppercase() && i > 0 {
            out.push(' ');
        }
        out.push(c.to_ascii_lowercase());
    }
    out
}

/// An iceoryx2 error, in words ([`in_words`]).
#[derive(Debug)]
struct IoxWords(String);

impl std::fmt::Display for IoxWords {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for IoxWords {}

/// The iceoryx2 config built in code, nothing read from disk: iceoryx2's defaults but for the
/// root directory and the prefix, which are this user's own ([`crate::domain`]).
pub fn iceoryx_config() -> Result<Config, TransportError> {
    iceoryx_config_for(&Domain::of_this_user())
}

/// The iceoryx2 config of a [`Domain`]: its root directory and its prefix.
pub fn iceoryx_config_for(d: &Domain) -> Result<Config, TransportError> {
    let root = d.root.display().to_string();
    let mut cfg = Config::default();
    let path = IoxPath::new(root.as_bytes()).map_err(|e| iox("root directory", &root)(e))?;
    cfg.global.set_root_path(&path);
    cfg.global.prefix = FileName::new(d.prefix.as_bytes()).map_err(|e| iox("prefix", &d.prefix)(e))?;
    Ok(cfg)
}

/// Creates this process's node, after removing stale resources of dead nodes.
pub fn create_node(role: Role, instance: &str) -> Result<Node<Ipc>, TransportError> {
    create_named_node(&role.node_name(instance), instance)
}

/// Creates a node in this user's domain: the domain is made safe first (directories 0700, the
/// management segment owner-only, no segment of another user under our prefix) and checked again
/// once iceoryx2 has created what it needs.
fn create_named_node(name: &str, instance: &str) -> Result<Node<Ipc>, TransportError> {
    create_named_node_in(&Domain::of_this_user(), name, instance)
}

/// [`create_named_node`] in `domain`.
fn create_named_node_in(domain: &Domain, name: &str, instance: &str) -> Result<Node<Ipc>, TransportError> {
    if !common::wire::valid_instance(instance) {
        return Err(TransportError::BadInstance(instance.to_string()));
    }
    domain.prepare()?;
    set_log_level(LogLevel::Error);
    let cfg = iceoryx_config_for(domain)?;
    let name = name.to_string();
    let node_name = NodeName::new(&name).map_err(|e| iox("node name", &name)(e))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(&cfg)
        // We handle SIGINT/SIGTERM ourselves so the run ends cleanly with its outputs.
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| iox("create node", &name)(e))?;
    domain.seal()?;
    remove_dead_nodes(&node);
    Ok(node)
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

/// The iceoryx2 nodes of a domain, as `quadstep doctor` reports them.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct NodeCensus {
    /// Nodes whose process is alive: "name (pid N)".
    pub alive: Vec<String>,
    /// Nodes whose process died without removing its resources (after `clean`: those left).
    pub dead: usize,
    /// Dead nodes whose resources were removed.
    pub cleaned: usize,
    /// Nodes this user may not inspect (or left half-made).
    pub unknown: usize,
    /// Why a dead node's resources could not be removed, in words.
    pub clean_failures: Vec<String>,
}

/// iceoryx2's reason a dead node could not be cleaned, in words.
fn cleanup_failure(e: iceoryx2::node::NodeCleanupFailure) -> &'static str {
    use iceoryx2::node::NodeCleanupFailure as F;
    match e {
        F::Interrupt => "interrupted by a signal",
        F::InternalError => "iceoryx2 failed internally (a half-written node or an unreadable root)",
        F::InsufficientPermissions => "no permission to remove its files",
        F::VersionMismatch => "the node was made by another iceoryx2 version",
        F::ResourcesAlreadyCleanedUp => "already removed",
        F::AnotherInstanceIsCleaningUpTheNode => "another process is removing it",
    }
}

/// Lists the nodes of domain `d` without creating one; with `clean`, removes the resources of
/// every dead node (only `d`'s: its root and prefix are this user's). Start-up only.
pub fn node_census(d: &Domain, clean: bool) -> Result<NodeCensus, TransportError> {
    set_log_level(LogLevel::Error);
    let cfg = iceoryx_config_for(d)?;
    let mut c = NodeCensus::default();
    Node::<Ipc>::list(&cfg, |s| {
        match s {
            NodeState::Alive(v) => c.alive.push(match v.details() {
                Some(det) => format!("{} (pid {})", det.name(), det.process_id().value()),
                None => "a node without details".to_string(),
            }),
            NodeState::Dead(dead) if clean => match dead.try_remove_stale_resources() {
                Ok(()) => c.cleaned += 1,
                Err(e) => {
                    c.dead += 1;
                    c.clean_failures.push(cleanup_failure(e).to_string());
                }
            },
            NodeState::Dead(_) => c.dead += 1,
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => c.unknown += 1,
        }
        CallbackProgression::Continue
    })
    .map_err(|e| iox("list nodes", &d.root.display().to_string())(e))?;
    Ok(c)
}

/// The peer process, known by the pid in its [`Hello`]: a pidfd when the kernel gives one
/// (exit is seen even while the process is an unreaped zombie, and a recycled pid can never
/// be mistaken for it), else `kill(pid, 0)`. Checking it is one system call: no allocation,
/// no file I/O, no node scan, so the tick path may ask on every miss.
#[derive(Debug)]
struct PeerIdentity {
    pid: u32,
    pidfd: Option<std::os::fd::OwnedFd>,
}

impl PeerIdentity {
    fn of(pid: u32) -> Self {
        use std::os::fd::FromRawFd;
        // SAFETY: pidfd_open takes a pid and flags 0 and returns a new descriptor or -1.
        let fd = unsafe { libc::syscall(libc::SYS_pidfd_open, pid as libc::pid_t, 0) };
        // SAFETY: a non-negative return is a fresh descriptor that we now own.
        let pidfd = (fd >= 0).then(|| unsafe { std::os::fd::OwnedFd::from_raw_fd(fd as i32) });
        Self { pid, pidfd }
    }

    fn liveness(&self) -> PeerLiveness {
        use std::os::fd::AsRawFd;
        let alive = match &self.pidfd {
            Some(fd) => {
                let mut p = libc::pollfd { fd: fd.as_raw_fd(), events: libc::POLLIN, revents: 0 };
                // SAFETY: one valid pollfd, zero timeout; a pidfd polls readable once the process exits.
                unsafe { libc::poll(&mut p, 1, 0) == 0 }
            }
            // SAFETY: signal 0 only checks for existence; EPERM means it exists under another user.
            None => unsafe {
                libc::kill(self.pid as libc::pid_t, 0) == 0
                    || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
            },
        };
        if alive {
            PeerLiveness::Alive
        } else {
            PeerLiveness::Dead
        }
    }
}

/// The quality of service of one publish–subscribe service of an instance: what whoever opens
/// it first creates it with, and what a later opener requires.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PubSubQos {
    /// Samples kept for a late subscriber.
    pub history: usize,
    /// Subscriber buffer (samples queued before the oldest is overwritten).
    pub buffer: usize,
    /// Samples a subscriber may hold at once.
    pub borrowed: usize,
    /// Publishers at most.
    pub publishers: usize,
    /// Subscribers at most.
    pub subscribers: usize,
    /// Nodes at most.
    pub nodes: usize,
}

impl PubSubQos {
    /// The settings of a data direction (history 0) or of a greeting (history 1).
    pub const fn with_history(history: usize) -> Self {
        Self {
            history,
            buffer: if history > 4 { history } else { 4 },
            borrowed: 2,
            publishers: 1,
            subscribers: 4,
            nodes: 8,
        }
    }
}

impl std::fmt::Display for PubSubQos {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "history {}, subscriber buffer {}, {} borrowed samples, safe overflow, {} publisher(s), \
             {} subscribers, {} nodes",
            self.history, self.buffer, self.borrowed, self.publishers, self.subscribers, self.nodes
        )
    }
}

/// Explains an iceoryx2 open-or-create failure of a pub/sub service in words: which setting of
/// the existing service disagrees with what we need, and what to do.
fn explain_pubsub(q: &PubSubQos, e: &PublishSubscribeOpenOrCreateError) -> String {
    use PublishSubscribeOpenError as O;
    let other = format!(
        "it was created by another program with other settings: create it with {q}, or start the \
         quadstep side first so that it creates the service"
    );
    let why = match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(o) => match o {
            O::IncompatibleTypes => format!(
                "the existing service carries another payload type or size than this build's (type names \
                 quadstep::Sample/Command/Truth/Hello/Vehicle of {}/{}/{}/{}/{} bytes); {other}",
                std::mem::size_of::<common::wire::Sample>(),
                std::mem::size_of::<common::wire::Command>(),
                std::mem::size_of::<common::wire::Truth>(),
                std::mem::size_of::<common::wire::Hello>(),
                std::mem::size_of::<common::wire::VehicleInfo>(),
            ),
            O::DoesNotSupportRequestedMinBufferSize => {
                format!("its subscriber buffer is smaller than the {} samples we need; {other}", q.buffer)
            }
            O::DoesNotSupportRequestedMinHistorySize => {
                format!("its history is shorter than the {} samples we need; {other}", q.history)
            }
            O::DoesNotSupportRequestedMinSubscriberBorrowedSamples => {
                format!("it lets a subscriber borrow fewer than the {} samples we need; {other}", q.borrowed)
            }
            O::DoesNotSupportRequestedAmountOfPublishers => {
                format!("it allows fewer than the {} publishers we need; {other}", q.publishers)
            }
            O::DoesNotSupportRequestedAmountOfSubscribers => {
                format!("it allows fewer than the {} subscribers we need; {other}", q.subscribers)
            }
            O::DoesNotSupportRequestedAmountOfNodes => {
                format!("it allows fewer than the {} nodes we need; {other}", q.nodes)
            }
            O::IncompatibleOverflowBehavior => {
                format!("it was created without safe overflow (the newest sample must overwrite the oldest); {other}")
            }
            O::IncompatibleMessagingPattern => {
                format!("a service of this name exists with another messaging pattern (not publish-subscribe); {other}")
            }
            O::ExceedsMaxNumberOfNodes => "the service has as many nodes attached as it allows".to_string(),
            O::InsufficientPermissions => "this user may not open it (it belongs to another user)".to_string(),
            _ => "it cannot be opened".to_string(),
        },
        PublishSubscribeOpenOrCreateError::PublishSubscribeCreateError(_) => "it cannot be created".to_string(),
        PublishSubscribeOpenOrCreateError::SystemInFlux => {
            "another process creates and removes it repeatedly".to_string()
        }
    };
    why
}

/// A direction of the loop (or a greeting): a pub/sub service with the settings `q`.
fn pubsub<T: Debug + Copy + 'static>(
    node: &Node<Ipc>,
    name: &str,
    q: PubSubQos,
) -> Result<PubSubFactory<Ipc, Msg<T>, ()>, TransportError>
where
    Msg<T>: ZeroCopySend,
{
    let sn = ServiceName::new(name).map_err(|e| iox("service name", name)(e))?;
    node.service_builder(&sn)
        .publish_subscribe::<Msg<T>>()
        .history_size(q.history)
        .subscriber_max_buffer_size(q.buffer)
        .subscriber_max_borrowed_samples(q.borrowed)
        .enable_safe_overflow(true)
        .max_publishers(q.publishers)
        .max_subscribers(q.subscribers)
        .max_nodes(q.nodes)
        .open_or_create()
        .map_err(|e| {
            let why = explain_pubsub(&q, &e);
            iox_why("open pub/sub service", name, why)(e)
        })
}

fn event(
    node: &Node<Ipc>,
    name: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>, TransportError> {
    let sn = ServiceName::new(name).map_err(|e| iox("service name", name)(e))?;
    let why = "an event service of this name exists with other limits (we need 2 notifiers, 2 listeners, \
               8 nodes) or cannot be opened";
    node.service_builder(&sn).event().max_notifiers(2).max_listeners(2).max_nodes(8).open_or_create().map_err(iox_why(
        "open event service",
        name,
        why.to_string(),
    ))
}

/// One process's end of the loop: sends `Tx`, receives `Rx`.
pub struct IoxLink<Tx: Debug + Copy + 'static, Rx: Debug + Copy + 'static>
where
    Msg<Tx>: ZeroCopySend,
    Msg<Rx>: ZeroCopySend,
{
    /// The loan of the next message, taken ahead of it ([`IoxLink::prepare`]); first, so that it
    /// is given back before the publisher it came from is dropped.
    ready: Option<Loan<Tx>>,
    node: Node<Ipc>,
    /// The instance.
    pub instance: String,
    /// This side's role.
    pub role: Role,
    publisher: Publisher<Ipc, Msg<Tx>, ()>,
    notifier: Notifier<Ipc>,
    subscriber: Subscriber<Ipc, Msg<Rx>, ()>,
    /// The receive direction's service: its count of publishers tells whether the peer's end is open.
    rx_service: PubSubFactory<Ipc, Msg<Rx>, ()>,
    /// The peer's greeting service: likewise for its greeting port.
    peer_hello: handshake::HelloService,
    /// Whether the current peer's publisher has been seen (by the handshake, or since a new peer
    /// was accepted): only then does its absence mean the peer left.
    peer_ported: bool,
    listener: Listener<Ipc>,
    hello_pub: Publisher<Ipc, Msg<Hello>, ()>,
    hello_sub: Subscriber<Ipc, Msg<Hello>, ()>,
    truth: Option<Publisher<Ipc, Msg<Truth>, ()>>,
    /// The plant's publisher of its vehicle description (history 1); none on the controller.
    vehicle_pub: Option<Publisher<Ipc, Msg<VehicleInfo>, ()>>,
    /// The vehicle description: the plant's own, or what the controller received.
    vehicle: VehicleInfo,
    /// The controller's subscriber of the description, kept for the run (the plant counts it).
    _vehicle_sub: Option<Subscriber<Ipc, Msg<VehicleInfo>, ()>>,
    ours: Hello,
    peer: Hello,
    identity: PeerIdentity,
}

/// A loaned, unwritten message of the publisher.
type Loan<Tx> = iceoryx2::sample_mut_uninit::SampleMutUninit<Ipc, std::mem::MaybeUninit<Msg<Tx>>, ()>;

/// The plant's end: sends samples, receives commands.
pub type PlantLink = IoxLink<Sample, Command>;
/// The controller's end: sends commands, receives samples.
pub type CtrlLink = IoxLink<Command, Sample>;

/// Waits with a 1 ms poll until `ready` gives a value, the deadline passes, or `stop` says so.
fn poll_until<T>(
    deadline: std::time::Instant,
    stop: &dyn Fn() -> bool,
    mut ready: impl FnMut() -> Result<Option<T>, TransportError>,
) -> Result<Option<T>, TransportError> {
    loop {
        if stop() {
            return Err(TransportError::Interrupted);
        }
        if let Some(v) = ready()? {
            return Ok(Some(v));
        }
        if std::time::Instant::now() > deadline {
            return Ok(None);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

impl<Tx: Debug + Copy + 'static, Rx: Debug + Copy + 'static> IoxLink<Tx, Rx>
where
    Msg<Tx>: ZeroCopySend,
    Msg<Rx>: ZeroCopySend,
{
    /// Connects one side: greets the peer, compares its greeting (version and message sizes)
    /// before any data service is opened, then opens the data services and waits until the
    /// peer's receive ports are there.
    ///
    /// `version` is this build's [`PROTOCOL_VERSION`] except in tests of the refusal.
    #[allow(clippy::too_many_arguments)]
    fn connect(
        role: Role,
        node_name: &str,
        instance: &str,
        (tx_name, rx_name): (&str, &str),
        version: u32,
        vehicle: Option<&VehicleInfo>,
        timeout: Duration,
        stop: &dyn Fn() -> bool,
    ) -> Result<Self, TransportError> {
        let deadline = std::time::Instant::now() + timeout;
        let node = create_named_node(node_name, instance)?;
        let names = ServiceNames::new(instance);
        // 0. The plant's vehicle description, published before its greeting: a controller that
        // sees the greeting finds the description in the service's history.
        let vehicle_pub = match vehicle {
            Some(v) => Some(publish_vehicle(&node, instance, &names.vehicle, v)?),
            None => None,
        };
        let refresh = |hello_pub: &Publisher<Ipc, Msg<Hello>, ()>| {
            let _ = hello_pub.update_connections();
            if let Some(p) = &vehicle_pub {
                let _ = p.update_connections();
            }
        };
        let (our_hello, their_hello) = match role {
            Role::Plant => (&names.hello_plant, &names.hello_ctrl),
            Role::Ctrl => (&names.hello_ctrl, &names.hello_plant),
        };
        let (hello_pub, hello_sub, peer_hello, ours) = greet(&node, role, instance, (our_hello, their_hello), version)?;
        let timed_out = || TransportError::PeerTimeout {
            peer: role.peer().name(),
            instance: instance.to_string(),
            timeout_ms: timeout.as_millis() as u64,
        };
        // 1. The greetings, compared before any data service exists: a peer of another version
        // or layout is refused by name here, never by an opaque type error of the data services.
        let peer = poll_until(deadline, stop, || {
            // Delivers our history (the hello) to a peer that subscribed after we sent it.
            refresh(&hello_pub);
            // A greeting left in the history by a process that has exited is no peer: wait on.
            Ok(receive_greeting(&hello_sub, their_hello)?
                .filter(|h| PeerIdentity::of(h.pid).liveness() == PeerLiveness::Alive))
        })?
        .ok_or_else(timed_out)?;
        let identity = PeerIdentity::of(peer.pid);
        if let Err(e) = check_greeting(instance, role, &ours, &peer) {
            linger_until_gone(&hello_pub, peer.pid, stop);
            return Err(e);
        }
        // 1b. The controller reads the vehicle it flies (only after the greetings matched: a
        // peer of version 1 has no such service).
        let (vehicle, vehicle_sub) = match vehicle {
            Some(v) => (*v, None),
            None => {
                let (v, sub) = receive_vehicle(&node, instance, &names.vehicle, deadline, stop)?;
                (v, Some(sub))
            }
        };
        // 2. The data services and our ports, receive side first so the peer sees our subscriber.
        let data = PubSubQos::with_history(0);
        let tx_service = pubsub::<Tx>(&node, tx_name, data)?;
        let tx_event = event(&node, tx_name)?;
        let rx_service = pubsub::<Rx>(&node, rx_name, data)?;
        let rx_event = event(&node, rx_name)?;
        let listener = rx_event.listener_builder().create().map_err(iox("create listener", rx_name))?;
        let subscriber = rx_service.subscriber_builder().create().map_err(iox("create subscriber", rx_name))?;
        let publisher = tx_service.publisher_builder().create().map_err(|e| IoxError::RoleTaken {
            role: role.name(),
            instance: instance.to_string(),
            port: format!("publisher on `{tx_name}`"),
            source: in_words(&e),
        })?;
        let notifier = tx_event.notifier_builder().create().map_err(iox("create notifier", tx_name))?;
        let truth = if role == Role::Plant {
            Some(
                pubsub::<Truth>(&node, &names.truth, data)?
                    .publisher_builder()
                    .create()
                    .map_err(|e| iox("create publisher", &names.truth)(e))?,
            )
        } else {
            None
        };
        // 3. The peer's ports, both directions: its receive side on our send direction, and its
        // send side (publisher and notifier) on our receive direction. The plant publishes sample 0
        // only then, so a controller that opens its send side late loses no first tick to it.
        poll_until(deadline, stop, || {
            refresh(&hello_pub);
            if identity.liveness() == PeerLiveness::Dead {
                return Err(TransportError::PeerDiedInHandshake {
                    peer: role.peer().name(),
                    pid: peer.pid,
                    instance: instance.to_string(),
                });
            }
            // A peer keeps its greeting port for the whole run (PROTOCOL.md §4): one that closed
            // it while its process lives has left (an SDK controller that refused the vehicle).
            if peer_hello.dynamic_config().number_of_publishers() == 0 {
                return Err(TransportError::PeerLeftInHandshake {
                    peer: role.peer().name(),
                    pid: peer.pid,
                    instance: instance.to_string(),
                });
            }
            let ready = tx_service.dynamic_config().number_of_subscribers() >= 1
                && tx_event.dynamic_config().number_of_listeners() >= 1
                && rx_service.dynamic_config().number_of_publishers() >= 1
                && rx_event.dynamic_config().number_of_notifiers() >= 1;
            Ok(ready.then_some(()))
        })?
        .ok_or_else(timed_out)?;
        let _ = publisher.update_connections();
        Ok(Self {
            ready: None,
            node,
            instance: instance.to_string(),
            role,
            publisher,
            notifier,
            subscriber,
            rx_service,
            peer_hello,
            peer_ported: true,
            listener,
            hello_pub,
            hello_sub,
            truth,
            vehicle_pub,
            vehicle,
            _vehicle_sub: vehicle_sub,
            ours,
            identity,
            peer,
        })
    }

    /// The peer's greeting (its version, pid and message sizes).
    pub fn peer_hello(&self) -> Hello {
        self.peer
    }

    /// How many subscribers the plant's vehicle description has (0 on the controller's end).
    pub fn vehicle_readers(&self) -> usize {
        // The service of our own publisher: its dynamic config counts the subscribers.
        if self.vehicle_pub.is_none() {
            return 0;
        }
        let name = ServiceNames::new(&self.instance).vehicle;
        pubsub::<VehicleInfo>(&self.node, &name, PubSubQos::with_history(1))
            .map_or(0, |s| s.dynamic_config().number_of_subscribers())
    }

    /// The vehicle description: the one the plant published, or the one the controller received.
    pub fn vehicle(&self) -> VehicleInfo {
        self.vehicle
    }

    /// The instance.
    pub fn instance(&self) -> &str {
        &self.instance
    }

    /// This process's iceoryx2 node.
    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    /// Sends one message and notifies the peer's listener (zero-copy loan, write, send).
    ///
    /// iceoryx2 0.10's `loan_uninit` allocates one 48-byte shared state per sample
    /// (`ChunkMutSharedState::new` → `SingleThreaded::new`); nothing else here allocates.
    /// A message loaned ahead by [`IoxLink::prepare`] is written and sent instead of a new loan.
    #[inline]
    pub fn send(&mut self, msg: Tx) -> Result<(), TransportError> {
        let s = match self.ready.take() {
            Some(s) => s,
            None => self.publisher.loan_uninit().map_err(|e| iox("loan", "tx")(e))?,
        };
        s.write_payload(Msg(msg)).send().map_err(|e| iox("send", "tx")(e))?;
        self.notifier.notify().map_err(|e| iox("notify", "tx")(e))?;
        Ok(())
    }

    /// Loans the next message's memory now, off the path from a received message to the answer
    /// (the loan is the costliest step of a send, and its one allocation). A failed loan is left
    /// to `send`, which reports it.
    #[inline]
    pub fn prepare(&mut self) {
        if self.ready.is_none() {
            self.ready = self.publisher.loan_uninit().ok();
        }
    }

    /// Takes the next received message, if any (copied out: messages are small and `Copy`).
    #[inline]
    pub fn try_receive(&self) -> Result<Option<Rx>, TransportError> {
        match self.subscriber.receive() {
            Ok(Some(s)) => Ok(Some(s.0)),
            Ok(None) => Ok(None),
            Err(e) => Err(iox("receive", "rx")(e)),
        }
    }

    /// Delivers our start-up greeting (kept as history) to a peer that subscribed since.
    #[inline]
    pub fn refresh_greeting(&self) {
        let _ = self.hello_pub.update_connections();
        if let Some(p) = &self.vehicle_pub {
            let _ = p.update_connections();
        }
    }

    /// Takes a new peer's greeting, if one arrived (a controller started again on this
    /// instance): when its version and sizes match, liveness follows the new peer from now on.
    /// Returns the accepted greeting. One non-blocking receive and, on a new peer, one
    /// `pidfd_open`: no allocation.
    #[inline]
    pub fn accept_new_peer(&mut self) -> Option<Hello> {
        let h = match self.hello_sub.receive() {
            Ok(Some(h)) => h.0,
            _ => return None,
        };
        if h.version != self.ours.version || h.sizes != self.ours.sizes || h.pid == self.peer.pid {
            // A peer of another version refuses itself on our greeting; the same pid is no news.
            return None;
        }
        self.identity = PeerIdentity::of(h.pid);
        self.peer = h;
        // It greets before it opens its data ports.
        self.peer_ported = false;
        Some(h)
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

    /// Whether the peer is there: its process (by the pid of its greeting; one system call), and
    /// then its greeting's publisher and its publisher on our receive direction (a few atomic
    /// operations each on the services' shared counts). No allocation, no lock, no system call
    /// beyond the first: safe on the tick path.
    #[inline]
    pub fn peer_liveness(&mut self) -> PeerLiveness {
        match self.identity.liveness() {
            PeerLiveness::Alive => {
                // A peer keeps its greeting port for the whole run, and it is open before its
                // greeting can be read. The data direction allows one publisher: once the peer's
                // was there (the handshake waited for it; a peer accepted later is seen opening
                // it), none while its process lives means it closed its end too.
                let greeted = self.peer_hello.dynamic_config().number_of_publishers() >= 1;
                let open = self.rx_service.dynamic_config().number_of_publishers() >= 1;
                self.peer_ported |= open;
                if greeted && (open || !self.peer_ported) {
                    PeerLiveness::Alive
                } else {
                    PeerLiveness::Left
                }
            }
            l => l,
        }
    }
}

impl PlantLink {
    /// Connects the plant's end of `instance` (vehicle description, greeting, version check,
    /// data services).
    pub fn connect_plant(
        instance: &str,
        version: u32,
        vehicle: &VehicleInfo,
        timeout: Duration,
        stop: &dyn Fn() -> bool,
    ) -> Result<Self, TransportError> {
        let n = ServiceNames::new(instance);
        Self::connect(
            Role::Plant,
            &Role::Plant.node_name(instance),
            instance,
            (&n.sample, &n.command),
            version,
            Some(vehicle),
            timeout,
            stop,
        )
    }

    /// Publishes the truth of a tick (for loggers; the controller never subscribes).
    #[inline]
    pub fn send_truth(&self, t: Truth) {
        if let Some(p) = &self.truth {
            let _ = p.send_copy(Msg(t));
        }
    }
}

impl CtrlLink {
    /// Connects the controller's end of `instance` (greeting, version check, data services).
    pub fn connect_ctrl(
        instance: &str,
        version: u32,
        timeout: Duration,
        stop: &dyn Fn() -> bool,
    ) -> Result<Self, TransportError> {
        let n = ServiceNames::new(instance);
        Self::connect(
            Role::Ctrl,
            &Role::Ctrl.node_name(instance),
            instance,
            (&n.command, &n.sample),
            version,
            None,
            timeout,
            stop,
        )
    }

    /// As [`CtrlLink::connect_ctrl`] with another node name (a foreign controller names its node
    /// as it likes; nothing may depend on the name).
    pub fn connect_ctrl_as(
        instance: &str,
        node_name: &str,
        version: u32,
        timeout: Duration,
        stop: &dyn Fn() -> bool,
    ) -> Result<Self, TransportError> {
        let n = ServiceNames::new(instance);
        Self::connect(Role::Ctrl, node_name, instance, (&n.command, &n.sample), version, None, timeout, stop)
    }
}

impl<Tx: Debug + Copy + 'static, Rx: Debug + Copy + 'static> runtime::link::Link for IoxLink<Tx, Rx>
where
    Msg<Tx>: ZeroCopySend,
    Msg<Rx>: ZeroCopySend,
{
    type Out = Tx;
    type In = Rx;
    const ALLOCS_PER_SEND: u64 = 1;

    #[inline]
    fn send(&mut self, m: Tx) -> Result<(), TransportError> {
        IoxLink::send(self, m)
    }
    #[inline]
    fn prepare(&mut self) {
        IoxLink::prepare(self)
    }
    #[inline]
    fn try_receive(&mut self) -> Result<Option<Rx>, TransportError> {
        IoxLink::try_receive(self)
    }
    #[inline]
    fn wait(&mut self, timeout: Duration) {
        self.wait_event(timeout)
    }
    #[inline]
    fn peer_liveness(&mut self) -> PeerLiveness {
        IoxLink::peer_liveness(self)
    }
    #[inline]
    fn peer_pid(&self) -> Option<u32> {
        Some(self.identity.pid)
    }
}

impl runtime::link::PlantEnd for PlantLink {
    #[inline]
    fn send_truth(&mut self, t: Truth) -> bool {
        PlantLink::send_truth(self, t);
        self.truth.is_some()
    }
    #[inline]
    fn accept_new_peer(&mut self) -> bool {
        IoxLink::accept_new_peer(self).is_some()
    }
    #[inline]
    fn refresh_greeting(&mut self) {
        IoxLink::refresh_greeting(self)
    }
}

/// This build's protocol version (re-exported for callers of `handshake`).
pub const VERSION: u32 = PROTOCOL_VERSION;

/// A fresh instance id: pid and clock, unique per run on this host.
pub fn fresh_instance() -> String {
    format!("run-{}-{:x}", std::process::id(), runtime::realtime::now_ns() & 0xffff_ffff)
}

#[cfg(test)]
mod tests {
    #[test]
    fn iceoryx_errors_read_as_words() {
        assert_eq!(
            super::iceoryx_words("PublisherCreateError::ExceedsMaxSupportedPublishers"),
            "exceeds max supported publishers"
        );
        assert_eq!(super::iceoryx_words("NodeCleanupFailure::Interrupt"), "interrupt");
        let prose = "Unable to open the service: it does not exist.";
        assert_eq!(super::iceoryx_words(prose), prose, "prose is kept");
        assert_eq!(super::iceoryx_words("a::b c"), "a::b c");
    }

    use super::*;

    #[test]
    fn iceoryx2_counts_nodes_in_the_management_segment_quadstep_made_owner_only() {
        use std::os::unix::fs::MetadataExt;
        let d = Domain::of_this_user();
        d.prepare().unwrap();
        let seg = d.mgmt_segment();
        let counter = || u32::from_ne_bytes(std::fs::read(&seg).unwrap()[8..12].try_into().unwrap());
        let before = counter();
        let node = create_node(Role::Ctrl, &format!("t-mgmt-{}", std::process::id())).unwrap();
        // Other tests may create nodes meanwhile: at least ours was counted, in this very file.
        assert!(counter().wrapping_sub(before) >= 1, "iceoryx2 did not use {}", seg.display());
        let m = std::fs::metadata(&seg).unwrap();
        assert_eq!((m.uid(), m.mode() & 0o777), (crate::domain::euid(), 0o600));
        drop(node);
    }

    #[test]
    fn the_wire_messages_carry_the_contract_type_names() {
        // SAFETY: `type_name` only returns a static string.
        let names = unsafe {
            [
                <Msg<Header> as ZeroCopySend>::type_name(),
                <Msg<Sample> as ZeroCopySend>::type_name(),
                <Msg<Command> as ZeroCopySend>::type_name(),
                <Msg<Truth> as ZeroCopySend>::type_name(),
                <Msg<Hello> as ZeroCopySend>::type_name(),
                <Msg<VehicleInfo> as ZeroCopySend>::type_name(),
            ]
        };
        assert_eq!(
            names,
            [
                "quadstep::Header",
                "quadstep::Sample",
                "quadstep::Command",
                "quadstep::Truth",
                "quadstep::Hello",
                "quadstep::Vehicle"
            ]
        );
    }
}
