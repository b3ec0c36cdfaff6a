#!/usr/bin/env python3
"""TCP proxy between a foxglove.websocket.v1 client (Lichtblick) and a foxglove.sdk.v1 server (Foxglove SDK 0.30).
Forwards all bytes unchanged, except: in the client's HTTP upgrade request the Sec-WebSocket-Protocol value
foxglove.websocket.v1 becomes foxglove.sdk.v1, and in the server's 101 answer foxglove.sdk.v1 becomes
foxglove.websocket.v1 again.  usage: [UPSTREAM_WAIT=S] subproto_proxy.py LISTEN_PORT UPSTREAM_HOST:UPSTREAM_PORT
"""
import asyncio, re, sys

LISTEN = int(sys.argv[1]); UH, UP = sys.argv[2].rsplit(":", 1); UP = int(UP)
# optional: hold a client for up to this many seconds until the upstream server is up (so a viewer
# that connects before the flight starts sees it from tick 0); default 0 = refuse at once
import os
UPSTREAM_WAIT = float(os.environ.get("UPSTREAM_WAIT", "0"))

def rewrite(head: bytes, old: bytes, new: bytes) -> bytes:
    def fix(m):
        return m.group(1) + m.group(2).replace(old, new)
    return re.sub(rb"(?im)^(sec-websocket-protocol:[ \t]*)([^\r\n]*)", fix, head)

CRLF = b"\r\n"
def first_line(h): return h.split(CRLF)[0].decode(errors="replace")
def proto_lines(h): return [l.decode() for l in h.split(CRLF) if l.lower().startswith(b"sec-websocket-protocol")]

async def read_head(r):
    buf = b""
    while b"\r\n\r\n" not in buf:
        c = await r.read(65536)
        if not c:
            return buf, b""
        buf += c
    head, _, rest = buf.partition(b"\r\n\r\n")
    return head + b"\r\n\r\n", rest

async def pump(r, w):
    try:
        while True:
            c = await r.read(65536)
            if not c: break
            w.write(c); await w.drain()
    except (ConnectionError, asyncio.CancelledError):
        pass
    finally:
        try: w.close()
        except Exception: pass

async def handle(cr, cw):
    peer = cw.get_extra_info("peername")
    deadline = asyncio.get_running_loop().time() + UPSTREAM_WAIT
    while True:
        try:
            ur, uw = await asyncio.open_connection(UH, UP)
            break
        except OSError as e:
            if asyncio.get_running_loop().time() >= deadline:
                print(f"{peer}: upstream {UH}:{UP} refused: {e}", flush=True); cw.close(); return
            await asyncio.sleep(0.02)
    head, rest = await read_head(cr)
    new = rewrite(head, b"foxglove.websocket.v1", b"foxglove.sdk.v1")
    print(f"{peer}: request  {first_line(head)} | {proto_lines(new)}", flush=True)
    uw.write(new + rest); await uw.drain()
    shead, srest = await read_head(ur)
    snew = rewrite(shead, b"foxglove.sdk.v1", b"foxglove.websocket.v1")
    print(f"{peer}: response {first_line(shead)} | {proto_lines(snew)}", flush=True)
    cw.write(snew + srest); await cw.drain()
    await asyncio.gather(pump(cr, uw), pump(ur, cw))
    print(f"{peer}: closed", flush=True)

async def main():
    srv = await asyncio.start_server(handle, "127.0.0.1", LISTEN)
    print(f"proxy ws://127.0.0.1:{LISTEN} -> {UH}:{UP}", flush=True)
    async with srv: await srv.serve_forever()

asyncio.run(main())
