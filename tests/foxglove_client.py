"""A Foxglove WebSocket viewer that is not quadstep's code, for the live-view tests.

Written from the Foxglove WebSocket protocol specification (ws-protocol, docs/spec.md), with the
`websockets` package: the server's first text message is `serverInfo`, then `advertise` messages
list the channels; the client sends `subscribe` with ids of its choosing; data arrives as binary
`messageData` frames: opcode 0x01, u32 subscription id, u64 log time (ns), payload, little-endian.

The Foxglove SDK 0.30 negotiates the subprotocol `foxglove.sdk.v1` (the same message set as the
specification's `foxglove.websocket.v1`, which it no longer accepts); both are offered.

Prints one JSON object per line on stdout, flushed, so the test can wait for each step:
  {"event": "connected", "subprotocol": ...}
  {"event": "advertised", "channels": [{"topic", "encoding", "schemaName", "schemaEncoding"}]}
  {"event": "subscribed", "topics": [...]}
  {"event": "stalled"}                                  (--stall: never reads again)
  {"event": "done", "received": {topic: n}, "truth": {...}, "tf_frames": [...]}
"""

import argparse
import asyncio
import json
import struct
import sys

import websockets

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def say(**fields):
    sys.stdout.write(json.dumps(fields) + "\n")
    sys.stdout.flush()


def protobuf_strings(data):
    """The length-delimited fields of a protobuf message, recursively, that decode as UTF-8 text.

    Enough to read the frame ids of foxglove.FrameTransforms without a protobuf library.
    """
    out = []
    i = 0
    while i < len(data):
        key, i = varint(data, i)
        wire = key & 7
        if wire == 0:
            _, i = varint(data, i)
        elif wire == 1:
            i += 8
        elif wire == 5:
            i += 4
        elif wire == 2:
            n, i = varint(data, i)
            if i + n > len(data):
                raise ValueError("field past the end")
            chunk = data[i : i + n]
            i += n
            inner = None
            try:
                inner = protobuf_strings(chunk)
            except (IndexError, ValueError):
                inner = None
            if inner:
                out.extend(inner)
            else:
                try:
                    text = chunk.decode("utf-8")
                    if text.isprintable() and text:
                        out.append(text)
                except UnicodeDecodeError:
                    pass
        else:
            raise ValueError("wire type %d" % wire)
    return out


def varint(data, i):
    shift = 0
    value = 0
    while True:
        b = data[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7
        if shift > 63:
            raise ValueError("varint too long")


async def main():
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    p.add_argument("--subscribe", default="/truth,/tf", help="comma-separated topics")
    p.add_argument("--count", type=int, default=20, help="messages to receive per subscribed topic")
    p.add_argument("--timeout", type=float, default=60.0)
    p.add_argument("--stall", action="store_true", help="subscribe to every channel, then never read")
    p.add_argument("--subprotocols", default=",".join(SUBPROTOCOLS),
                   help="comma-separated subprotocols to offer (Lichtblick offers only foxglove.websocket.v1)")
    a = p.parse_args()
    wanted = [t for t in a.subscribe.split(",") if t]

    # --stall: a receive queue of one message, so the library stops reading the socket at once.
    async with websockets.connect(
        a.url, subprotocols=a.subprotocols.split(","), max_queue=1 if a.stall else 64, open_timeout=a.timeout
    ) as ws:
        say(event="connected", subprotocol=ws.subprotocol)
        info = json.loads(await ws.recv())
        if info.get("op") != "serverInfo":
            raise SystemExit("first message is not serverInfo: %r" % info)
        channels = {}
        while a.stall or not all(t in {c["topic"] for c in channels.values()} for t in wanted):
            msg = await asyncio.wait_for(ws.recv(), a.timeout)
            if isinstance(msg, bytes):
                continue
            m = json.loads(msg)
            if m.get("op") == "advertise":
                for c in m["channels"]:
                    channels[c["id"]] = c
                if a.stall and channels:
                    break
        say(
            event="advertised",
            server=info.get("name"),
            channels=[
                {k: c.get(k) for k in ("topic", "encoding", "schemaName", "schemaEncoding")}
                for c in channels.values()
            ],
        )
        topics = list({c["topic"] for c in channels.values()}) if a.stall else wanted
        by_topic = {c["topic"]: cid for cid, c in channels.items()}
        subs = [{"id": i, "channelId": by_topic[t]} for i, t in enumerate(topics)]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        say(event="subscribed", topics=topics)
        if a.stall:
            say(event="stalled")
            # Never read again: the library's one-message queue fills and it stops reading the
            # socket, so the server's writes back up. Ends when the test closes our stdin.
            await asyncio.get_running_loop().run_in_executor(None, sys.stdin.read)
            return

        received = {t: 0 for t in topics}
        truth_ticks = []
        tf_frames = set()
        while min(received.values()) < a.count:
            msg = await asyncio.wait_for(ws.recv(), a.timeout)
            if not isinstance(msg, bytes):
                continue
            if msg[0] != 0x01:
                continue
            sub_id, log_time = struct.unpack_from("<IQ", msg, 1)
            payload = msg[13:]
            topic = topics[sub_id]
            received[topic] += 1
            if topic == "/truth":
                v = json.loads(payload)
                truth_ticks.append(v["tick"])
                if abs(v["t"] * 1e9 - log_time) > 1e3:
                    raise SystemExit("log time %d is not the truth's t %r" % (log_time, v["t"]))
            elif topic == "/tf":
                tf_frames.update(protobuf_strings(payload))
        say(
            event="done",
            received=received,
            truth={"first_tick": truth_ticks[0], "last_tick": truth_ticks[-1], "increasing": truth_ticks == sorted(truth_ticks)},
            tf_frames=sorted(tf_frames),
        )


asyncio.run(main())
