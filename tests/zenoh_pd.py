#!/usr/bin/env python3
"""A PD-cascade controller for the quadstep plant over Zenoh, written from PROTOCOL.md alone (§3, §5, §6, §11).

    python zenoh_pd.py --instance I [--connect tcp/127.0.0.1:7447] [--zenoh-config FILE]

Exit codes (§6): 0 the plant's STOP, 3 the plant died, 4 refused at start-up, 5 SIGINT/SIGTERM, 1 broken plant.
"""
import argparse, math, os, secrets, signal, struct, sys, threading, time

import zenoh

VERSION = 3
SIZES = (288, 184, 240)                 # Sample, Command, Truth
VEHICLE_SIZE = 512
STOP = 1 << 2
SATURATED = 1 << 1
STARTUP_TIMEOUT = 10.0                  # lockstep.startup_timeout_ms default

HELLO = struct.Struct("<II3II")                         # version, pid, sizes[3], vehicle_size: 24 B
HEADER = struct.Struct("<IIQQ")                         # version, flags, tick, stamp_ns: 24 B
SAMPLE = struct.Struct("<IIQQ13d20d")                   # header, state[13], reference[4][5]: 288 B
COMMAND = struct.Struct("<IIQQ8d1d3d4d3dQ")             # omega[8], f, torque[3], aux[4], p_d[3], compute_ns: 184 B
VEHICLE = struct.Struct("<IIQQdIIQQQ3d3d2d3d3d5d16d8d13d")  # 512 B
VEHICLE_FIELDS = (("version", "flags", "ticks", "budget_ns", "h", "kind", "rotors", "peer_timeout_ns",
                   "after_misses", "max_lag_ticks", "m", "g", "l", "jx", "j", "jz", "c_t", "c_q",
                   "c_dx", "c_dy", "c_dz", "c_drx", "c_dtheta", "c_drz", "omega_min", "omega_max", "f_min",
                   "f_max", "tau_motor"))
KIND_PLANAR = 1
assert (HELLO.size, HEADER.size, SAMPLE.size, COMMAND.size, VEHICLE.size) == (24, 24, 288, 184, 512)


def log(msg):
    print(f"zenoh_pd: {msg}", file=sys.stderr, flush=True)


class PD:
    """Altitude PID → F; x PID → desired roll → attitude PD → M; then rotor speeds per §3 "Signs and units".
    The outer loops have a triple pole at −ω (kd = 3ω, kp = 3ω², ki = ω³); the integral takes out the
    plant's unknown disturbance (§3), which a pure PD leaves as a steady offset."""

    def __init__(self, v):
        self.v = v
        self.h = v["h"]
        wz, wx, wt = 3.0, 2.0, 20.0             # rad/s: altitude, lateral, attitude (critically damped)
        self.kpz, self.kdz, self.kiz = 3 * wz ** 2, 3 * wz, wz ** 3
        self.kpx, self.kdx, self.kix = 3 * wx ** 2, 3 * wx, wx ** 3
        self.kpt, self.kdt = wt ** 2, 2 * wt
        self.iz = self.ix = 0.0
        self.theta_max = 0.35
        self.last = [0.0] * 6                   # last finite reading of each state component (§5 item 12)

    def __call__(self, state, xr, zr):
        v = self.v
        self.last = [s if math.isfinite(s) else o for s, o in zip(state, self.last)]
        x, z, th, xd, zd, thd = self.last
        self.iz += (zr[0] - z) * self.h
        self.ix += (xr[0] - x) * self.h
        uz = zr[2] + self.kpz * (zr[0] - z) + self.kdz * (zr[1] - zd) + self.kiz * self.iz
        ux = xr[2] + self.kpx * (xr[0] - x) + self.kdx * (xr[1] - xd) + self.kix * self.ix
        az = v["g"] + uz + v["c_dz"] * zd / v["m"]
        ax = ux + v["c_dx"] * xd / v["m"]
        th_d = max(-self.theta_max, min(self.theta_max, math.atan2(ax, max(az, 0.1))))
        f = v["m"] * az / max(math.cos(th), 0.5)
        f = max(v["f_min"], min(v["f_max"], f))
        m = v["j"] * (self.kpt * (th_d - th) - self.kdt * thd) + v["c_dtheta"] * thd
        # F = C_T(Ω1² + Ω2²), M = L·C_T(Ω1² − Ω2²); rotor 1 gives +M.
        s, d = f / v["c_t"], m / (v["l"] * v["c_t"])
        lo, hi = v["omega_min"] ** 2, v["omega_max"] ** 2
        w1, w2 = (s + d) / 2, (s - d) / 2
        sat = not (lo <= w1 <= hi and lo <= w2 <= hi)
        w1, w2 = math.sqrt(min(hi, max(lo, w1))), math.sqrt(min(hi, max(lo, w2)))
        return w1, w2, f, m, sat, xr[0], zr[0]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instance", required=True)
    ap.add_argument("--connect", action="append", help="Zenoh endpoint (default tcp/127.0.0.1:7447)")
    ap.add_argument("--zenoh-config", help="a Zenoh JSON5 config file as the base")
    a = ap.parse_args()
    base = f"quadstep/{a.instance}"
    tag = secrets.token_hex(8)
    log(f"instance {a.instance}, role controller, protocol {VERSION}, zenoh tag {tag}, "
        f"connect {' '.join(a.connect or ['tcp/127.0.0.1:7447'])}")

    stop_signal = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop_signal.set())

    conf = zenoh.Config.from_file(a.zenoh_config) if a.zenoh_config else zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", repr(a.connect or ["tcp/127.0.0.1:7447"]).replace("'", '"'))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    deadline = time.monotonic() + STARTUP_TIMEOUT   # §4: one deadline for the whole handshake

    # Step 1: plant liveliness, own token, data subscriber, greeting queryable.
    plant_dead = threading.Event()
    def on_alive(s):
        if s.kind == zenoh.SampleKind.DELETE:
            plant_dead.set()
    alive_sub = session.liveliness().declare_subscriber(f"{base}/alive/plant/*", zenoh.handlers.Callback(on_alive))
    token = session.liveliness().declare_token(f"{base}/alive/ctrl/{tag}")
    # Samples are answered in Zenoh's own thread (no hand-off: the budget is 0.5 ms); before the handshake
    # is done only the newest one is kept, and answered once the command publisher exists.
    mu = threading.Lock()
    st = argparse.Namespace(ready=False, pending=None, ending=None, answered=0, last_tick=None, stamp=0,
                            rx=time.monotonic_ns())
    def on_sample(s):
        rx, p = time.monotonic_ns(), s.payload.to_bytes()
        with mu:
            if st.ending is None and st.ready:
                answer(p, rx)
            elif st.ending is None:
                st.pending = (p, rx)
    sample_sub = session.declare_subscriber(f"{base}/sample", zenoh.handlers.Callback(on_sample, indirect=False))
    hello = HELLO.pack(VERSION, os.getpid(), *SIZES, VEHICLE_SIZE)
    hello_key = f"{base}/hello/ctrl/{tag}"
    hello_q = session.declare_queryable(hello_key, zenoh.handlers.Callback(lambda q: q.reply(hello_key, hello)))

    def finish(code, ending, answered=0):
        log(f"answered {answered} samples, {ending}")
        for ent in (token, hello_q, sample_sub, alive_sub):
            ent.undeclare()
        session.close()
        sys.exit(code)

    def query(key, size, what):
        while time.monotonic() < deadline:
            if stop_signal.is_set():
                finish(5, "stopped by signal during start-up")
            for r in session.get(key, timeout=min(0.5, max(0.01, deadline - time.monotonic()))):
                if r.ok is not None:
                    p = r.ok.payload.to_bytes()
                    if len(p) >= size:
                        return p[:size]
                    log(f"{what} of {len(p)} bytes ignored (shorter than {size})")
            time.sleep(0.05)
        finish(4, f"refused: no {what} on {key} within {STARTUP_TIMEOUT:.0f} s (is the plant up?)")

    # Step 2, R1: the plant's greeting.
    pv, ppid, *psz, pvs = HELLO.unpack(query(f"{base}/hello/plant/*", HELLO.size, "plant greeting"))
    if pv != VERSION or tuple(psz) != SIZES or pvs != VEHICLE_SIZE:
        log(f"refused: plant protocol {pv} sizes {psz}+{pvs}, ours {VERSION} sizes {list(SIZES)}+{VEHICLE_SIZE}")
        t_end = time.monotonic() + 2.0          # stay until the plant's token is gone or 2 s
        while not plant_dead.is_set() and time.monotonic() < t_end:
            time.sleep(0.05)
        finish(4, "refused at the greeting (R1)")
    # Step 3, R2: the vehicle.
    veh = dict(zip(VEHICLE_FIELDS, VEHICLE.unpack(query(f"{base}/vehicle", VEHICLE.size, "vehicle"))))
    if veh["version"] != VERSION:
        finish(4, f"refused: vehicle of protocol {veh['version']}, ours {VERSION} (R2)")
    if veh["kind"] != KIND_PLANAR or veh["rotors"] != 2:
        finish(4, f"refused: vehicle kind {veh['kind']} with {veh['rotors']} rotors; this controller flies the planar one")
    law = PD(veh)
    # Step 4: the command publisher, matched to the plant's subscriber.
    pub = session.declare_publisher(f"{base}/command", express=True, priority=zenoh.Priority.REAL_TIME,
                                    congestion_control=zenoh.CongestionControl.DROP)
    while not pub.matching_status:
        if stop_signal.is_set() or plant_dead.is_set() or time.monotonic() > deadline:
            finish(5 if stop_signal.is_set() else 3 if plant_dead.is_set() else 4, "no plant subscriber on command")
        time.sleep(0.005)
    # Step 5: announce ourselves.
    session.put(hello_key, hello)

    def plant_now():                            # §11 "Clocks": the plant's timebase
        return st.stamp + (time.monotonic_ns() - st.rx)

    def answer(payload, rx):                    # called with mu held
        t0 = time.monotonic_ns()
        if len(payload) < SAMPLE.size:
            return log(f"sample of {len(payload)} bytes ignored")
        f = SAMPLE.unpack_from(payload)
        version, flags, tick, stamp = f[:4]
        st.stamp, st.rx = stamp, rx
        if flags & STOP:                        # R10: no answer, exit 0
            st.ending = (0, f"the plant's STOP (after {tick} ticks)")
        elif version != VERSION:
            st.ending = (1, f"sample of protocol {version}, ours {VERSION}: broken plant")
        else:
            y = f[4:17]                         # planar slots: x 0, z 2, ẋ 3, ż 5, θ 6, θ̇ 11
            ref = f[17:37]                      # rows x, y, z, ψ of 5
            state = (y[0], y[2], y[6], y[3], y[5], y[11])
            w1, w2, force, torque, sat, x_d, z_d = law(state, ref[0:5], ref[10:15])
            stamp_out = max(stamp, plant_now())  # R4: never before the sample
            pub.put(COMMAND.pack(VERSION, SATURATED if sat else 0, tick, stamp_out, w1, w2, *([0.0] * 6), force,
                                 0.0, torque, 0.0, 0.0, 0.0, 0.0, 0.0, x_d, 0.0, z_d, time.monotonic_ns() - t0))
            st.answered, st.last_tick = st.answered + 1, tick

    with mu:                                    # answer a sample that came during the handshake, if any
        st.ready, early = True, st.pending
        if early:
            answer(*early)
    log(f"joined plant pid {ppid}: {'real-time' if veh['flags'] & 1 else 'free'} pace, h {veh['h']} s, "
        f"budget {veh['budget_ns']} ns, ticks {veh['ticks']}"
        + ("; a sample came before our publisher" if early else ""))
    while True:
        time.sleep(0.02)
        with mu:
            if st.ending is None and stop_signal.is_set():
                tick = 0 if st.last_tick is None else st.last_tick + 1
                pub.put(COMMAND.pack(VERSION, STOP, tick, plant_now(), *([0.0] * 19), 0))
                st.ending = (5, f"stopped by signal (sent STOP for tick {tick})")
            if st.ending is None and plant_dead.is_set():
                st.ending = (3, "the plant died (its liveliness token is gone)")
            ending = st.ending
        if ending is not None:                  # outside the lock: undeclaring waits for a running callback
            finish(*ending, st.answered)


if __name__ == "__main__":
    main()
