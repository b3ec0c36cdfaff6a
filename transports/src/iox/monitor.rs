//! Read-only observers of an instance from outside its two processes: the truth stream
//! (progress bars, soak reports, tests) and the controllers' greetings (the launcher's events).

use super::*;

/// A read-only observer of an instance's truth stream (progress bars, soak reports).
pub struct TruthMonitor {
    _node: Node<Ipc>,
    sub: Subscriber<Ipc, Msg<Truth>, ()>,
    latest: Option<Truth>,
}

impl TruthMonitor {
    /// Subscribes to `quadstep/<instance>/truth` from a node of its own.
    pub fn open(instance: &str) -> Result<Self, TransportError> {
        let node = create_named_node(&format!("quadstep-monitor-{instance}"), instance)?;
        let name = ServiceNames::new(instance).truth;
        let sub = pubsub::<Truth>(&node, &name, PubSubQos::with_history(0))?
            .subscriber_builder()
            .create()
            .map_err(|e| iox("create subscriber", &name)(e))?;
        Ok(Self { _node: node, sub, latest: None })
    }

    /// The newest truth message seen so far (drains what is pending).
    pub fn latest(&mut self) -> Option<Truth> {
        while let Ok(Some(s)) = self.sub.receive() {
            self.latest = Some(s.0);
        }
        self.latest
    }

    /// The oldest pending truth message, if any (a reader that wants every message it can get;
    /// the subscriber's buffer keeps 4, older ones were overwritten).
    pub fn next_pending(&mut self) -> Option<Truth> {
        let t = self.sub.receive().ok()??.0;
        self.latest = Some(t);
        Some(t)
    }
}

/// The greetings of one role on an instance, watched from a node of its own (tools: the
/// launcher's events). Each controller that joins greets once; a new pid is a successor.
pub struct GreetingMonitor {
    _node: Node<Ipc>,
    sub: Subscriber<Ipc, Msg<Hello>, ()>,
    name: String,
}

impl GreetingMonitor {
    /// Subscribes to the greetings of `role` on `instance` (the newest one is in its history).
    pub fn open(instance: &str, role: Role) -> Result<Self, TransportError> {
        Self::open_in(&Domain::of_this_user(), instance, role)
    }

    /// [`GreetingMonitor::open`] in `domain`.
    pub fn open_in(domain: &Domain, instance: &str, role: Role) -> Result<Self, TransportError> {
        let node =
            create_named_node_in(domain, &format!("quadstep-watch-{}-{instance}", std::process::id()), instance)?;
        let n = ServiceNames::new(instance);
        let name = match role {
            Role::Plant => n.hello_plant,
            Role::Ctrl => n.hello_ctrl,
        };
        let sub = pubsub::<Hello>(&node, &name, PubSubQos::with_history(1))?
            .subscriber_builder()
            .create()
            .map_err(|e| iox("create subscriber", &name)(e))?;
        Ok(Self { _node: node, sub, name })
    }

    /// The next greeting not seen yet, if any.
    pub fn next_greeting(&mut self) -> Option<Hello> {
        receive_greeting(&self.sub, &self.name).ok().flatten()
    }
}

/// Waits until the process of `role` on `instance` has greeted (its `Hello` is in the greeting's
/// history), from a node of our own; returns the greeting. For tools and tests that must know a
/// side is up before they act, instead of sleeping.
pub fn wait_for_greeting(instance: &str, role: Role, timeout: Duration) -> Result<Hello, TransportError> {
    wait_for_greeting_in(&Domain::of_this_user(), instance, role, timeout)
}

/// [`wait_for_greeting`] in `domain` (a test's own `QUADSTEP_IOX_ROOT`).
pub fn wait_for_greeting_in(
    domain: &Domain,
    instance: &str,
    role: Role,
    timeout: Duration,
) -> Result<Hello, TransportError> {
    let m = GreetingMonitor::open_in(domain, instance, role)?;
    let deadline = std::time::Instant::now() + timeout;
    poll_until(deadline, &|| false, || receive_greeting(&m.sub, &m.name))?.ok_or(TransportError::PeerTimeout {
        peer: role.name(),
        instance: instance.to_string(),
        timeout_ms: timeout.as_millis() as u64,
    })
}
