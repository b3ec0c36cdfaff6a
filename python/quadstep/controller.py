"""The controller side of the quadstep wire protocol v2: `Controller` and `run()`.

Everything here follows PROTOCOL.md: the domain (section 1), the services and their settings
(section 2), the greeting (section 4), the loop (section 5) and stopping (section 6).
"""

import ctypes
import gc
import math
import os
import re
import select
import signal
import sys
import time
from typing import Mapping, Optional, Sequence, TextIO, Tuple, Union

from . import domain
from .messages import (
    FLAG_SATURATED,
    FLAG_STOP,
    KIND_PLANAR,
    KIND_QUAD,
    MAX_ROTORS,
    PROTOCOL_VERSION,
    SIZES,
    VEHICLE_SIZE,
    Command,
    Hello,
    Sample,
    Vehicle,
    own_hello,
)

# Exit codes (docs/commands.md's table, as far as a controller has them).
EXIT_OK = 0  # the plant said STOP
EXIT_FAILURE = 1  # anything else, e.g. an exception in the controller
EXIT_USAGE = 2  # bad arguments (instance name)
EXIT_PEER_DIED = 3  # the plant's process is gone
EXIT_REFUSED = 4  # start-up refused: protocol mismatch, no plant, role taken, foreign owner
EXIT_SIGNAL = 5  # stopped by SIGINT/SIGTERM (a STOP command was sent)

STARTUP_TIMEOUT_S = 10.0  # startup_timeout, section 4
PEER_TIMEOUT_S = 0.1  # peer_timeout when the Vehicle gives none, section 6
REFUSAL_LINGER_S = 2.0  # keep the greeting up this long after a refusal, section 4 (R1)

_INSTANCE = re.compile(r"[A-Za-z0-9_-]{1,64}\Z")
_PROG = "quadstep-py"

Answer = Union[Tuple[float, float], Tuple[float, float, Mapping[str, float]], Sequence[float]]


class Controller:
    """Base class of a controller. Override `update`; `on_start` and `on_stop` are optional.

    `run()` calls ``on_start(vehicle)`` once, after the handshake and before the first sample, with
    the plant's `Vehicle` (m, l, j, c_t, g, drag, omega_min/omega_max, f_min/f_max, h, ticks,
    budget_ns, noise_var). Build the law from these numbers, not from a copy of the plant's config.

    ``update(sample)`` is called once per answered sample (the `Sample` struct: header.tick, the
    13-slot ``state`` and the ``reference`` rows; for the planar vehicle also the names x, z, theta,
    xdot, zdot, thetadot, x_ref[5], z_ref[5]) and returns ``vehicle.rotors`` rotor speeds in rad/s,
    in motor order, optionally followed by a telemetry mapping with any of the Command's telemetry
    fields ``f, m, phi1, phi2, z1, z2, x_d, z_d``: ``(omega1, omega2)`` or ``(omega1, omega2,
    telemetry)`` for the planar vehicle, whose rotor 1 gives +M; four speeds for the quad. The
    speeds must be finite and within [omega_min, omega_max] or the plant rejects the command;
    `run()` warns on stderr but sends them unchanged.

    ``on_stop()`` is called once when the run ends, however it ends.

    ``kinds`` lists the vehicle kinds the controller flies (``KIND_PLANAR``, ``KIND_QUAD``); a plant
    of another kind is refused at start-up (exit 4), as PROTOCOL.md section 4 (R2) asks. The default
    is the planar vehicle alone.
    """

    kinds: Tuple[int, ...] = (KIND_PLANAR,)

    def on_start(self, vehicle: Vehicle) -> None:
        pass

    def update(self, sample: Sample) -> Answer:
        raise NotImplementedError("a Controller must implement update(sample)")

    def on_stop(self) -> None:
        pass


class _End(Exception):
    """Ends the run with an exit code and a message for stderr."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code
        self.message = message


class _Pid:
    """Liveness of a peer process by its pid: a pidfd if the kernel has them, else kill(pid, 0)."""

    def __init__(self, pid: int):
        self.pid = pid
        self._poll = None
        self._fd = None
        try:
            self._fd = os.pidfd_open(pid)
            self._poll = select.poll()
            self._poll.register(self._fd, select.POLLIN)
        except (AttributeError, OSError):
            self._fd = None

    def alive(self) -> bool:
        if self._poll is not None:
            return not self._poll.poll(0)
        return _pid_alive(self.pid)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
            self._poll = None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _hello_text(h: Hello) -> str:
    return (
        f"version {h.version}, sizes [{h.sizes[0]}, {h.sizes[1]}, {h.sizes[2]}], "
        f"vehicle {h.vehicle_size}"
    )


_QOS_TEXT = (
    "history {history}, subscriber buffer 4, borrowed samples 2, publishers 1, subscribers 4, "
    "nodes 8, safe overflow on"
)


class _Session:
    """The node and every port of one run, in the order PROTOCOL.md opens them."""

    def __init__(self, instance: str, node_name: str, log: TextIO):
        import iceoryx2 as iox2

        self.iox2 = iox2
        self.instance = instance
        self.log = log
        self.ports = []
        self.services = []
        try:
            root = domain.prepare()
            domain.check_shm()
            cfg = domain.config(root)
            self.node = (
                iox2.NodeBuilder.new()
                .name(iox2.NodeName.new(node_name))
                .config(cfg)
                # SIGINT/SIGTERM are ours (Python handlers), not iceoryx2's.
                .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
                .create(iox2.ServiceType.Ipc)
            )
            domain.check_shm()
        except domain.DomainError as e:
            raise _End(EXIT_REFUSED, f"refused to start: {e}") from None
        except iox2.NodeCreationFailure as e:
            raise _End(EXIT_REFUSED, f"cannot create the iceoryx2 node: {e}") from None

    def name(self, leaf: str) -> str:
        return f"quadstep/{self.instance}/{leaf}"

    def pubsub(self, leaf: str, payload, history: int):
        iox2 = self.iox2
        name = self.name(leaf)
        try:
            svc = (
                self.node.service_builder(iox2.ServiceName.new(name))
                .publish_subscribe(payload)
                .history_size(history)
                .subscriber_max_buffer_size(4)
                .subscriber_max_borrowed_samples(2)
                .max_publishers(1)
                .max_subscribers(4)
                .max_nodes(8)
                .enable_safe_overflow(True)
                .open_or_create()
            )
        except (iox2.PublishSubscribeOpenOrCreateError, iox2.SemanticStringError) as e:
            raise _End(
                EXIT_REFUSED,
                f"cannot open service {name} ({payload.type_name()}, {ctypes.sizeof(payload)} "
                f"bytes): {e}; both sides must open it with " + _QOS_TEXT.format(history=history),
            ) from None
        self.services.append(svc)
        return svc

    def event(self, leaf: str):
        iox2 = self.iox2
        name = self.name(leaf)
        try:
            svc = (
                self.node.service_builder(iox2.ServiceName.new(name))
                .event()
                .max_notifiers(2)
                .max_listeners(2)
                .max_nodes(8)
                .open_or_create()
            )
        except iox2.EventOpenOrCreateError as e:
            raise _End(
                EXIT_REFUSED,
                f"cannot open event service {name}: {e}; both sides must open it with "
                "notifiers 2, listeners 2, nodes 8",
            ) from None
        self.services.append(svc)
        return svc

    def port(self, port):
        self.ports.append(port)
        return port

    def close(self) -> None:
        # Release the ports before the node, newest first; the interpreter's teardown order at
        # exit is not iceoryx2's.
        for port in reversed(self.ports):
            try:
                port.delete()
            except Exception:
                pass
        self.ports.clear()
        self.services.clear()
        self.node = None


class _Stopper:
    """SIGINT/SIGTERM set a flag (the loop sends one STOP command and ends)."""

    def __init__(self):
        self.signum = 0
        self._old = {}

    def install(self) -> None:
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._handle)

    def _handle(self, signum, _frame) -> None:
        self.signum = signum

    def restore(self) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old.clear()

    def check(self) -> None:
        if self.signum:
            raise _Interrupted(self.signum)


class _Interrupted(Exception):
    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _copy(payload_type, ptr: int):
    out = payload_type()
    ctypes.memmove(ctypes.addressof(out), ptr, ctypes.sizeof(payload_type))
    return out


def _receive_newest(subscriber, payload_type):
    """Drains the subscriber; returns a copy of the newest payload, or None."""
    newest = None
    while True:
        s = subscriber.receive()
        if s is None:
            return newest
        newest = _copy(payload_type, s.payload_ptr)
        s.delete()


def _publish(publisher, payload) -> None:
    uninit = publisher.loan_uninit()
    ctypes.memmove(uninit.payload_ptr, ctypes.addressof(payload), ctypes.sizeof(payload))
    uninit.assume_init().send()


_TELEMETRY = ("f", "m", "phi1", "phi2", "z1", "z2", "x_d", "z_d")
_KIND_NAMES = {KIND_PLANAR: "planar", KIND_QUAD: "quad"}


class _Loop:
    """The handshake and the loop of one run (sections 4-6)."""

    def __init__(self, controller, instance, startup_timeout, peer_timeout, log, stopper):
        self.controller = controller
        self.instance = instance
        self.startup_timeout = startup_timeout
        self.peer_timeout = peer_timeout
        self.log = log
        self.stopper = stopper
        self.session: Optional[_Session] = None
        self.plant: Optional[_Pid] = None
        self.vehicle: Optional[Vehicle] = None
        self.cmd_pub = None
        self.cmd_notifier = None
        self.answered = 0
        self.first_tick: Optional[int] = None
        self.last_tick: Optional[int] = None
        self.compute_ns = 0
        self.invalid = 0
        self._warned = set()
        self.t_start = time.monotonic()
        self.stop_sent = False

    def say(self, text: str) -> None:
        print(f"{_PROG}: {text}", file=self.log, flush=True)

    # -- start-up -------------------------------------------------------------------------------

    def handshake(self) -> None:
        # One start-up deadline for the whole handshake, counted from just before the node is
        # created (PROTOCOL.md section 4), not one per step.
        deadline = time.monotonic() + self.startup_timeout
        s = self.session = _Session(self.instance, f"quadstep-ctrl-{self.instance}", self.log)
        iox2 = s.iox2
        hello_sub = s.port(s.pubsub("hello/plant", Hello, 1).subscriber_builder().create())
        try:
            hello_pub = s.port(s.pubsub("hello/ctrl", Hello, 1).publisher_builder().create())
        except iox2.PublisherCreateError as e:
            raise _End(
                EXIT_REFUSED,
                f"another controller is already running on instance `{self.instance}` ({e})",
            ) from None
        ours = own_hello(os.getpid())

        # 1-2: the plant's greeting. Ours goes out once the plant's is checked and our Vehicle
        # subscriber exists: the plant delivers its Vehicle history (update_connections) while it
        # waits for our Hello, so a subscriber created after our Hello could miss it.
        plant_hello = None
        while plant_hello is None:
            self.stopper.check()
            h = _receive_newest(hello_sub, Hello)
            if h is not None and _pid_alive(h.pid):  # not a dead plant's leftover
                plant_hello = h
                break
            if time.monotonic() >= deadline:
                raise _End(
                    EXIT_REFUSED,
                    f"no plant appeared on instance `{self.instance}` within "
                    f"{self.startup_timeout * 1000:.0f} ms",
                )
            time.sleep(0.002)
        self.plant = _Pid(plant_hello.pid)

        if (
            plant_hello.version != PROTOCOL_VERSION
            or tuple(plant_hello.sizes) != SIZES
            or plant_hello.vehicle_size != VEHICLE_SIZE
        ):
            # R1: refuse by name, keep our greeting up so the plant can refuse by name too.
            _publish(hello_pub, ours)
            message = (
                f"protocol mismatch on instance `{self.instance}`: the plant (pid {plant_hello.pid}) "
                f"speaks {_hello_text(plant_hello)}; this controller speaks {_hello_text(ours)}"
            )
            self.say(f"refused: {message}")
            linger_end = time.monotonic() + REFUSAL_LINGER_S
            while time.monotonic() < linger_end and self.plant.alive():
                hello_pub.update_connections()
                time.sleep(0.01)
            raise _End(EXIT_REFUSED, f"refused: {message}")

        # 3: the Vehicle (history 1), then our greeting.
        vehicle_sub = s.port(s.pubsub("vehicle", Vehicle, 1).subscriber_builder().create())
        _publish(hello_pub, ours)
        vehicle = None
        while vehicle is None:
            self.stopper.check()
            hello_pub.update_connections()
            vehicle = _receive_newest(vehicle_sub, Vehicle)
            if vehicle is not None:
                break
            if not self.plant.alive():
                raise _End(EXIT_PEER_DIED, f"the plant (pid {self.plant.pid}) died during start-up")
            if time.monotonic() >= deadline:
                raise _End(
                    EXIT_REFUSED,
                    f"the plant on instance `{self.instance}` greeted but published no Vehicle "
                    f"within {self.startup_timeout * 1000:.0f} ms",
                )
            time.sleep(0.002)
        if vehicle.version != PROTOCOL_VERSION:  # R2
            raise _End(
                EXIT_REFUSED,
                f"refused: the plant's Vehicle has version {vehicle.version}, "
                f"this controller speaks version {PROTOCOL_VERSION}",
            )
        if vehicle.kind not in tuple(self.controller.kinds):  # R2: a kind this controller does not fly
            raise _End(
                EXIT_REFUSED,
                f"refused: the plant flies the {_KIND_NAMES.get(vehicle.kind, f'unknown kind {vehicle.kind}')} "
                f"vehicle ({vehicle.rotors} rotors); this controller flies "
                + ", ".join(_KIND_NAMES.get(k, str(k)) for k in self.controller.kinds),
            )
        if self.peer_timeout is None:
            # The plant's own peer timeout, from its Vehicle (protocol v3).
            self.peer_timeout = vehicle.peer_timeout_ns / 1e9 if vehicle.peer_timeout_ns else PEER_TIMEOUT_S
        self.vehicle = vehicle
        self.hello_pub = hello_pub
        self.deadline = deadline

    def open_data(self) -> None:
        """Steps 4-5: the data services, then wait for the plant's receive side. The plant
        publishes sample 0 only once our send side exists too (PROTOCOL.md §4 step 5)."""
        s = self.session
        iox2 = s.iox2
        hello_pub = self.hello_pub
        deadline = self.deadline
        # 4: receive side first, then the send side. The services are opened before any port, so
        # that the send side follows the receive side closely.
        sample_svc = s.pubsub("sample", Sample, 0)
        sample_ev = s.event("sample")
        command_svc = s.pubsub("command", Command, 0)
        command_ev = s.event("command")
        self.sample_sub = s.port(sample_svc.subscriber_builder().create())
        self.sample_listener = s.port(sample_ev.listener_builder().create())
        try:
            self.cmd_pub = s.port(command_svc.publisher_builder().create())
        except iox2.PublisherCreateError as e:
            raise _End(
                EXIT_REFUSED,
                f"another controller is already publishing commands on instance "
                f"`{self.instance}` ({e})",
            ) from None
        self.cmd_notifier = s.port(command_ev.notifier_builder().create())

        # 5: until the plant's receive side is there.
        while (
            command_svc.dynamic_config.number_of_subscribers < 1
            or command_ev.dynamic_config.number_of_listeners < 1
        ):
            self.stopper.check()
            hello_pub.update_connections()
            if not self.plant.alive():
                raise _End(EXIT_PEER_DIED, f"the plant (pid {self.plant.pid}) died during start-up")
            if time.monotonic() >= deadline:
                raise _End(
                    EXIT_REFUSED,
                    f"the plant on instance `{self.instance}` did not subscribe to its commands "
                    f"within {self.startup_timeout * 1000:.0f} ms",
                )
            time.sleep(0.0002)

    # -- the loop ------------------------------------------------------------------------------

    def loop(self) -> None:
        iox2 = self.session.iox2
        sub = self.sample_sub
        listener = self.sample_listener
        wait = iox2.Duration.from_secs_f64(self.peer_timeout)
        stopper = self.stopper
        plant = self.plant
        last_sample = time.monotonic()
        while True:
            stopper.check()
            try:
                listener.timed_wait(wait)
            except iox2.ListenerWaitError:
                stopper.check()  # a signal interrupted the wait
                raise
            sample = None
            while True:  # drain; answer the newest (R9)
                s = sub.receive()
                if s is None:
                    break
                sample = _copy(Sample, s.payload_ptr)
                s.delete()
                if sample.header.flags & FLAG_STOP:
                    raise _End(
                        EXIT_OK, f"the plant stopped the run after {sample.header.tick} ticks"
                    )
            if sample is not None:
                last_sample = time.monotonic()
                if sample.header.version != PROTOCOL_VERSION:
                    self.warn_once(
                        "version",
                        f"ignoring a sample of version {sample.header.version} "
                        f"(tick {sample.header.tick})",
                    )
                    continue
                if self.last_tick is not None and sample.header.tick <= self.last_tick:
                    continue  # answered already (R3: exactly one answer)
                self.answer(sample)
            elif time.monotonic() - last_sample >= self.peer_timeout:
                # Silence is not death (R9): the pid decides.
                if not plant.alive():
                    raise _End(
                        EXIT_PEER_DIED,
                        f"the plant (pid {plant.pid}) died: no sample for "
                        f"{(time.monotonic() - last_sample) * 1000:.0f} ms and its process is gone",
                    )

    def answer(self, sample: Sample) -> None:
        t0 = time.monotonic_ns()
        result = self.controller.update(sample)
        t1 = time.monotonic_ns()
        cmd = Command()
        v = self.vehicle
        n = min(int(v.rotors), MAX_ROTORS)
        speeds = [float(w) for w in result[:n]]
        for i, w in enumerate(speeds):
            cmd.omega[i] = w
        if len(result) > n and result[n]:
            tele = result[n]
            for key in _TELEMETRY:
                if key in tele:
                    setattr(cmd, key, float(tele[key]))
        tol = 1e-9 * v.omega_max
        flags = 0
        if len(speeds) < n:
            self.invalid += 1
            self.warn_once(
                "too_few",
                f"tick {sample.header.tick}: {len(speeds)} rotor speeds for a vehicle of {n} rotors; "
                "the missing ones go out as 0 and the plant rejects them (R5)",
            )
        for w in speeds:
            if not math.isfinite(w):
                self.invalid += 1
                self.warn_once(
                    "non_finite",
                    f"tick {sample.header.tick}: a non-finite rotor speed ({w}); "
                    "the plant rejects it (R5)",
                )
            elif w < v.omega_min - tol or w > v.omega_max + tol:
                self.invalid += 1
                self.warn_once(
                    "out_of_range",
                    f"tick {sample.header.tick}: rotor speed {w} rad/s outside "
                    f"[{v.omega_min}, {v.omega_max}]; the plant rejects it (R5)",
                )
            elif w <= v.omega_min + tol or w >= v.omega_max - tol:
                flags |= FLAG_SATURATED
        cmd.compute_ns = t1 - t0
        h = cmd.header
        h.version = PROTOCOL_VERSION
        h.flags = flags
        h.tick = sample.header.tick
        h.stamp_ns = time.monotonic_ns()  # >= the sample's stamp (R4): one CLOCK_MONOTONIC
        _publish(self.cmd_pub, cmd)
        self.cmd_notifier.notify()
        if self.first_tick is None:
            self.first_tick = sample.header.tick
        self.last_tick = sample.header.tick
        self.answered += 1
        self.compute_ns += t1 - t0

    def send_stop(self) -> None:
        """One STOP command (tick = last tick + 1, speeds 0); the plant never applies it."""
        if self.cmd_pub is None or self.stop_sent:
            return
        cmd = Command()
        cmd.header.version = PROTOCOL_VERSION
        cmd.header.flags = FLAG_STOP
        cmd.header.tick = 0 if self.last_tick is None else self.last_tick + 1
        cmd.header.stamp_ns = time.monotonic_ns()
        _publish(self.cmd_pub, cmd)
        self.cmd_notifier.notify()
        self.stop_sent = True
        # Keep the publisher (and the sample in its segment) until the plant has ended, at most 1 s.
        end = time.monotonic() + 1.0
        while time.monotonic() < end and self.plant is not None and self.plant.alive():
            time.sleep(0.005)

    def warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.say(f"warning: {text}")

    def summary(self, ending: str) -> str:
        elapsed = time.monotonic() - self.t_start
        ticks = ""
        if self.first_tick is not None:
            ticks = f" (ticks {self.first_tick}..{self.last_tick})"
        mean = self.compute_ns / self.answered / 1000 if self.answered else 0.0
        extra = f", {self.invalid} invalid speeds" if self.invalid else ""
        return (
            f"instance {self.instance}: answered {self.answered} samples{ticks} in {elapsed:.3f} s, "
            f"mean compute {mean:.1f} us{extra}; {ending}"
        )


def run(
    controller: Controller,
    instance: str,
    *,
    startup_timeout: float = STARTUP_TIMEOUT_S,
    peer_timeout: Optional[float] = None,
    disable_gc: bool = True,
    exit: bool = True,
    log: Optional[TextIO] = None,
) -> int:
    """Flies `controller` as the controller of instance `instance` until the run ends.

    Does the whole of PROTOCOL.md's controller side: the domain, the services, the greeting (R1,
    R2), one answer per sample (R3-R7, R9), STOP from the plant (R10, exit 0), SIGINT/SIGTERM
    (one STOP command, exit 5), a dead plant (exit 3). Start-up refusals exit 4.

    `startup_timeout` (s) bounds the whole start-up (PROTOCOL.md section 4); `peer_timeout` (s) is the silence after which
    the plant's pid is checked (by default the plant's own, from its Vehicle). `disable_gc` keeps Python's cyclic garbage collector out of the loop
    (collections can take milliseconds). With `exit` (the default) the process exits with the code;
    otherwise the code is returned. Messages go to `log` (stderr by default).
    """
    log = sys.stderr if log is None else log
    if not isinstance(instance, str) or not _INSTANCE.match(instance):
        print(
            f"{_PROG}: invalid instance {instance!r}: 1-64 characters of A-Z a-z 0-9 _ -",
            file=log,
            flush=True,
        )
        code = EXIT_USAGE
        if exit:
            sys.exit(code)
        return code

    stopper = _Stopper()
    stopper.install()
    loop = _Loop(controller, instance, startup_timeout, peer_timeout, log, stopper)
    started = False
    gc_was_enabled = gc.isenabled()
    code = EXIT_FAILURE
    try:
        try:
            loop.handshake()
            v = loop.vehicle
            loop.say(
                f"instance {instance}, role ctrl, protocol {PROTOCOL_VERSION}, plant pid "
                f"{loop.plant.pid}, {'real-time' if v.realtime else 'free'} pace, h {v.h} s, "
                f"{v.ticks} ticks planned"
            )
            # Before the data services: the plant publishes sample 0 once our receive side is there.
            controller.on_start(v)
            started = True
            if disable_gc:
                gc.collect()
                gc.disable()
            loop.open_data()
            loop.loop()
        except _End as e:
            code = e.code
            if started:
                loop.say(loop.summary(e.message))
            else:
                loop.say(e.message)
        except _Interrupted as e:
            loop.send_stop()
            code = EXIT_SIGNAL
            name = signal.Signals(e.signum).name
            what = "STOP sent to the plant" if loop.stop_sent else "before any data service"
            loop.say(loop.summary(f"stopped by {name}, {what}"))
        except BaseException as e:
            # The controller (or this package) failed: tell the plant, then report.
            try:
                loop.send_stop()
            except Exception:
                pass
            code = EXIT_FAILURE
            loop.say(loop.summary(f"failed: {type(e).__name__}: {e}"))
            if not isinstance(e, Exception):
                raise
            import traceback

            traceback.print_exc(file=log)
    finally:
        if gc_was_enabled:
            gc.enable()
        stopper.restore()
        if started:
            try:
                controller.on_stop()
            except Exception as e:  # noqa: BLE001 - reported, the exit code stands
                loop.say(f"on_stop failed: {type(e).__name__}: {e}")
        if loop.plant is not None:
            loop.plant.close()
        if loop.session is not None:
            loop.session.close()
    if exit:
        sys.exit(code)
    return code
