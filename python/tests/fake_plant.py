"""A minimal free-pace plant written from PROTOCOL.md, to test run() without quadstep's binaries.

    python fake_plant.py --instance I --ticks N --out result.json [--version V] [--die-after K]
                         [--pause-at K --pause-ms MS] [--stop-after K] [--kind 1|2]

It plays the plant's side of sections 4-6 at free pace: greeting, Vehicle, data services, one
Sample per tick (the reference a slow wave), waits for each answer and checks R3-R7, then STOP.
--die-after K: os._exit(9) after publishing sample K (a dead plant). --pause-at: silence before
sample K. --stop-after K: do not STOP; wait for the controller's STOP command after tick K.
"""

import argparse
import ctypes
import json
import math
import os
import sys
import time

sys.path.append(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import iceoryx2 as iox2  # noqa: E402

from quadstep import domain  # noqa: E402
from quadstep.messages import (  # noqa: E402
    FLAG_STOP,
    SIZES,
    VEHICLE_SIZE,
    Command,
    Hello,
    Sample,
    Truth,
    Vehicle,
)


def pubsub(node, name, t, history):
    return (
        node.service_builder(iox2.ServiceName.new(name))
        .publish_subscribe(t)
        .history_size(history)
        .subscriber_max_buffer_size(4)
        .subscriber_max_borrowed_samples(2)
        .max_publishers(1)
        .max_subscribers(4)
        .max_nodes(8)
        .enable_safe_overflow(True)
        .open_or_create()
    )


def event(node, name):
    return (
        node.service_builder(iox2.ServiceName.new(name))
        .event()
        .max_notifiers(2)
        .max_listeners(2)
        .max_nodes(8)
        .open_or_create()
    )


def send(pub, payload):
    u = pub.loan_uninit()
    ctypes.memmove(u.payload_ptr, ctypes.addressof(payload), ctypes.sizeof(payload))
    u.assume_init().send()


def newest(sub, t):
    out = None
    while True:
        s = sub.receive()
        if s is None:
            return out
        out = t()
        ctypes.memmove(ctypes.addressof(out), s.payload_ptr, ctypes.sizeof(t))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--instance", required=True)
    p.add_argument("--ticks", type=int, default=100)
    p.add_argument("--out", required=True)
    p.add_argument("--version", type=int, default=3)
    p.add_argument("--die-after", type=int, default=-1)
    p.add_argument("--pause-at", type=int, default=-1)
    p.add_argument("--pause-ms", type=int, default=0)
    p.add_argument("--stop-after", type=int, default=-1)
    p.add_argument("--kind", type=int, default=1)
    a = p.parse_args()
    result = {"answered": 0, "rejected": {}, "stale": 0, "stop_command": None, "exit": None}

    def reject(kind):
        result["rejected"][kind] = result["rejected"].get(kind, 0) + 1

    root = domain.prepare()
    node = (
        iox2.NodeBuilder.new()
        .name(iox2.NodeName.new(f"quadstep-plant-{a.instance}"))
        .config(domain.config(root))
        .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
        .create(iox2.ServiceType.Ipc)
    )
    base = f"quadstep/{a.instance}/"
    hello_ctrl = pubsub(node, base + "hello/ctrl", Hello, 1).subscriber_builder().create()
    hello_pub = pubsub(node, base + "hello/plant", Hello, 1).publisher_builder().create()
    vehicle_pub = None
    v = Vehicle()
    v.version = a.version
    v.flags = 0
    v.kind, v.rotors = a.kind, (2 if a.kind == 1 else 4)
    v.peer_timeout_ns = 100_000_000
    v.ticks = a.ticks
    v.h = 0.001
    v.m, v.l, v.j, v.c_t, v.g = 1.0, 0.2, 0.02, 2.2335e-6, 9.81
    v.omega_min, v.omega_max = 400.0, 3629.6
    v.f_min, v.f_max = 4.905, 29.43
    if a.version >= 2:
        vehicle_pub = pubsub(node, base + "vehicle", Vehicle, 1).publisher_builder().create()
        send(vehicle_pub, v)
    ours = Hello(a.version, os.getpid(), (ctypes.c_uint32 * 3)(*SIZES), VEHICLE_SIZE)
    send(hello_pub, ours)
    deadline = time.monotonic() + 10
    peer = None
    while peer is None and time.monotonic() < deadline:
        hello_pub.update_connections()
        if vehicle_pub is not None:
            vehicle_pub.update_connections()
        peer = newest(hello_ctrl, Hello)
        time.sleep(0.001)
    if peer is None:
        result["exit"] = "no controller"
        json.dump(result, open(a.out, "w"))
        return 4
    result["peer_hello"] = [peer.version, peer.pid, list(peer.sizes), peer.vehicle_size]
    if peer.version != a.version:
        end = time.monotonic() + 2
        while time.monotonic() < end:
            hello_pub.update_connections()
            try:
                os.kill(peer.pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.01)
        result["exit"] = "refused"
        json.dump(result, open(a.out, "w"))
        return 4
    cmd_svc = pubsub(node, base + "command", Command, 0)
    cmd_ev = event(node, base + "command")
    cmd_sub = cmd_svc.subscriber_builder().create()
    cmd_listener = cmd_ev.listener_builder().create()
    sample_svc = pubsub(node, base + "sample", Sample, 0)
    sample_ev = event(node, base + "sample")
    sample_pub = sample_svc.publisher_builder().create()
    sample_notifier = sample_ev.notifier_builder().create()
    truth_pub = pubsub(node, base + "truth", Truth, 0).publisher_builder().create()
    while (
        sample_svc.dynamic_config.number_of_subscribers < 1
        or sample_ev.dynamic_config.number_of_listeners < 1
    ):
        if time.monotonic() > deadline:
            result["exit"] = "no sample subscriber"
            json.dump(result, open(a.out, "w"))
            return 4
        time.sleep(0.001)

    wait = iox2.Duration.from_millis(100)
    ticks = a.ticks if a.stop_after < 0 else 10**9
    k = 0
    while k < ticks:
        if k == a.pause_at:
            time.sleep(a.pause_ms / 1000)
        s = Sample()
        s.header.version = a.version
        s.header.tick = k
        t = k * v.h
        s.z = 0.0
        s.z_ref[0] = 0.5 * (1 - math.cos(t))
        s.z_ref[1] = 0.5 * math.sin(t)
        s.z_ref[2] = 0.5 * math.cos(t)
        s.header.stamp_ns = time.monotonic_ns()
        send(sample_pub, s)
        sample_notifier.notify()
        if k == a.die_after:
            os._exit(9)
        answered = False
        while not answered:
            cmd_listener.timed_wait(wait)
            while True:
                r = cmd_sub.receive()
                if r is None:
                    break
                c = Command()
                ctypes.memmove(ctypes.addressof(c), r.payload_ptr, ctypes.sizeof(Command))
                if c.header.flags & FLAG_STOP:
                    result["stop_command"] = [c.header.tick, c.omega1, c.omega2]
                    result["exit"] = "controller stopped"
                    json.dump(result, open(a.out, "w"))
                    return 6
                if c.header.version != a.version:
                    reject("wrong_version")
                elif c.header.tick > k:
                    reject("future_tick")
                elif c.header.tick < k:
                    result["stale"] += 1
                elif not (math.isfinite(c.omega1) and math.isfinite(c.omega2)):
                    reject("non_finite")
                elif not all(v.omega_min <= w <= v.omega_max for w in (c.omega1, c.omega2)):
                    reject("out_of_range")
                elif c.header.stamp_ns < s.header.stamp_ns:
                    reject("before_sample")
                else:
                    answered = True
                    result["answered"] += 1
            if not answered:
                try:
                    os.kill(peer.pid, 0)
                except ProcessLookupError:
                    result["exit"] = "controller dead"
                    json.dump(result, open(a.out, "w"))
                    return 3
        k += 1
    s = Sample()
    s.header.version = a.version
    s.header.flags = FLAG_STOP
    s.header.tick = k
    s.header.stamp_ns = time.monotonic_ns()
    send(sample_pub, s)
    sample_notifier.notify()
    # a late command after STOP would be a violation of R10
    end = time.monotonic() + 0.3
    late = 0
    while time.monotonic() < end:
        if cmd_sub.receive() is not None:
            late += 1
        time.sleep(0.005)
    result["after_stop"] = late
    result["exit"] = "done"
    json.dump(result, open(a.out, "w"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
