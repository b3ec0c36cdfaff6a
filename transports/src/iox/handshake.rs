//! The start-up handshake's parts: each side's greeting (its publisher and the peer's
//! subscriber), the plant's vehicle description, the version check, and lingering until the
//! peer has read our greeting.

use super::*;

/// Our greeting's publisher.
pub(super) type HelloPub = Publisher<Ipc, Msg<Hello>, ()>;
/// The peer's greeting's subscriber.
pub(super) type HelloSub = Subscriber<Ipc, Msg<Hello>, ()>;
/// The peer's greeting service: its publisher count says whether the peer's greeting port is open.
pub(super) type HelloService = PubSubFactory<Ipc, Msg<Hello>, ()>;
/// The controller's subscriber to the plant's vehicle description.
pub(super) type VehicleSub = Subscriber<Ipc, Msg<VehicleInfo>, ()>;

/// Opens the greeting services of `role` and publishes our greeting: (our publisher, the
/// peer's subscriber, the peer's service, our greeting). A second process of the same role is refused here.
pub(super) fn greet(
    node: &Node<Ipc>,
    role: Role,
    instance: &str,
    (our_hello, their_hello): (&str, &str),
    version: u32,
) -> Result<(HelloPub, HelloSub, HelloService, Hello), TransportError> {
    let greeting = PubSubQos::with_history(1);
    let theirs = pubsub::<Hello>(node, their_hello, greeting)?;
    let hello_sub = theirs.subscriber_builder().create().map_err(iox("create subscriber", their_hello))?;
    let hello_pub =
        pubsub::<Hello>(node, our_hello, greeting)?.publisher_builder().create().map_err(|e| IoxError::RoleTaken {
            role: role.name(),
            instance: instance.to_string(),
            port: format!("publisher on `{our_hello}`"),
            source: in_words(&e),
        })?;
    let ours = Hello::ours(version);
    hello_pub.send_copy(Msg(ours)).map_err(iox("send hello", our_hello))?;
    Ok((hello_pub, hello_sub, theirs, ours))
}

/// The plant's vehicle description on `name` (history 1, the greeting's settings), sent once.
pub(super) fn publish_vehicle(
    node: &Node<Ipc>,
    instance: &str,
    name: &str,
    v: &VehicleInfo,
) -> Result<Publisher<Ipc, Msg<VehicleInfo>, ()>, TransportError> {
    // One publisher at most: a second plant on a live instance is refused here, first.
    let p =
        pubsub::<VehicleInfo>(node, name, PubSubQos::with_history(1))?.publisher_builder().create().map_err(|e| {
            IoxError::RoleTaken {
                role: Role::Plant.name(),
                instance: instance.to_string(),
                port: format!("publisher on `{name}`"),
                source: in_words(&e),
            }
        })?;
    p.send_copy(Msg(*v)).map_err(iox("send vehicle", name))?;
    Ok(p)
}

/// Waits for the plant's vehicle description on `name`; refuses one of another version. Returns
/// the subscriber too: it is kept for the run.
pub(super) fn receive_vehicle(
    node: &Node<Ipc>,
    instance: &str,
    name: &str,
    deadline: std::time::Instant,
    stop: &dyn Fn() -> bool,
) -> Result<(VehicleInfo, VehicleSub), TransportError> {
    let sub = pubsub::<VehicleInfo>(node, name, PubSubQos::with_history(1))?
        .subscriber_builder()
        .create()
        .map_err(iox("create subscriber", name))?;
    let got = poll_until(deadline, stop, || match sub.receive() {
        Ok(Some(v)) => Ok(Some(v.0)),
        Ok(None) => Ok(None),
        Err(e) => Err(iox("receive vehicle", name)(e)),
    })?
    .ok_or_else(|| TransportError::NoVehicle { instance: instance.to_string() })?;
    if got.version != PROTOCOL_VERSION {
        return Err(TransportError::VehicleVersion { instance: instance.to_string(), theirs: got.version });
    }
    Ok((got, sub))
}

/// Stays until a refused peer has read our greeting and left (at most 2 s): our greeting lives
/// only as long as our publisher, and the peer must be able to refuse us by name too instead
/// of waiting for its start-up timeout.
pub(super) fn linger_until_gone(hello_pub: &Publisher<Ipc, Msg<Hello>, ()>, pid: u32, stop: &dyn Fn() -> bool) {
    let peer_process = PeerIdentity::of(pid);
    let until = std::time::Instant::now() + Duration::from_secs(2);
    let _ = poll_until(until, stop, || {
        let _ = hello_pub.update_connections();
        Ok((peer_process.liveness() == PeerLiveness::Dead).then_some(()))
    });
}

/// Takes one greeting from `sub` (service `name`), if one is there.
pub(super) fn receive_greeting(
    sub: &Subscriber<Ipc, Msg<Hello>, ()>,
    name: &str,
) -> Result<Option<Hello>, TransportError> {
    match sub.receive() {
        Ok(Some(h)) => Ok(Some(h.0)),
        Ok(None) => Ok(None),
        Err(e) => Err(iox("receive hello", name)(e)),
    }
}

/// Refuses a peer whose greeting has another version or other message sizes, naming both.
pub(super) fn check_greeting(instance: &str, role: Role, ours: &Hello, h: &Hello) -> Result<(), TransportError> {
    if h.version != ours.version || h.sizes != ours.sizes || h.vehicle_size != ours.vehicle_size {
        return Err(TransportError::VersionMismatch {
            instance: instance.to_string(),
            ours_role: role.name(),
            ours: ours.version,
            our_sizes: ours.sizes,
            peer: role.peer().name(),
            peer_pid: h.pid,
            theirs: h.version,
            their_sizes: h.sizes,
        });
    }
    Ok(())
}
