"""A controller that opens its Zenoh ports slowly (PROTOCOL.md §11), to check the plant's handshake:
it subscribes to the samples, answers the greeting queries, reads the vehicle, then waits 1 s before
declaring its command publisher and 1 s more before publishing its Hello. The plant must publish no
sample before that Hello (§11 step 4); the counts are printed for tests/zenoh.rs.

    python zenoh_late_ports.py INSTANCE ENDPOINT
"""
import sys, time, struct, secrets, zenoh, os
inst, ep = sys.argv[1], sys.argv[2]; base = f"quadstep/{inst}"
conf = zenoh.Config(); conf.insert_json5("mode", '"peer"'); conf.insert_json5("connect/endpoints", f'["{ep}"]')
conf.insert_json5("listen/endpoints", "[]"); conf.insert_json5("scouting/multicast/enabled", "false")
s = zenoh.open(conf); tag = secrets.token_hex(8)
ev = []
def P(*a): print(f"{time.monotonic():.3f}", *a, flush=True)
s.liveliness().declare_subscriber(f"{base}/alive/**", zenoh.handlers.Callback(lambda x: P("alive", x.kind, x.key_expr)), history=True)
s.declare_subscriber(f"{base}/hello/**", zenoh.handlers.Callback(lambda x: P("hello pub", x.key_expr, x.payload.to_bytes().hex())))
tok = s.liveliness().declare_token(f"{base}/alive/ctrl/{tag}")
cnt = [0]; first = []
def on_s(x):
    cnt[0] += 1
    if not first: first.append(1); p = x.payload.to_bytes(); P("first sample", len(p), struct.unpack_from("<IIQQ", p), x.priority, x.express, x.congestion_control, x.encoding)
s.declare_subscriber(f"{base}/sample", zenoh.handlers.Callback(on_s))
hello = struct.pack("<II3II", 3, os.getpid(), 288, 184, 240, 512)  # protocol v3 sizes
hk = f"{base}/hello/ctrl/{tag}"
s.declare_queryable(hk, zenoh.handlers.Callback(lambda q: (P("queried", q.selector), q.reply(hk, hello))))
P("my zid", s.zid(), "tag", tag)
while True:
    rs = list(s.get(f"{base}/hello/plant/*", timeout=1))
    if rs: break
for r in rs: P("plant hello reply", r.ok.key_expr, r.ok.payload.to_bytes().hex(), r.ok.encoding)
P("peers", s.info.peers_zid())
for r in s.get(f"{base}/vehicle", timeout=1): P("vehicle reply", r.ok.key_expr, len(r.ok.payload.to_bytes()), r.ok.encoding)
time.sleep(1.0); P("samples before publisher", cnt[0])
pub = s.declare_publisher(f"{base}/command", express=True, priority=zenoh.Priority.REAL_TIME, congestion_control=zenoh.CongestionControl.DROP)
while not pub.matching_status: time.sleep(0.001)
P("matched")
time.sleep(1.0); P("samples before hello put", cnt[0])
s.put(hk, hello)
deadline = time.monotonic() + 10
while cnt[0] == 0 and time.monotonic() < deadline:
    time.sleep(0.001)
P("samples after hello put", cnt[0])
tok.undeclare(); s.close()
