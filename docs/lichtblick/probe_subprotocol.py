#!/usr/bin/env python3
"""Try a WebSocket handshake offering each subprotocol; print the HTTP answer.  usage: probe_subprotocol.py HOST PORT"""
import socket, sys, base64, os
host, port = sys.argv[1], int(sys.argv[2])
for proto in ["foxglove.websocket.v1", "foxglove.sdk.v1", "foxglove.sdk.v1, foxglove.websocket.v1"]:
    s = socket.create_connection((host, port), timeout=5)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {proto}\r\n\r\n").encode())
    data = b""
    while b"\r\n\r\n" not in data:
        c = s.recv(4096)
        if not c: break
        data += c
    head, _, body = data.partition(b"\r\n\r\n")
    print(f"--- offered: {proto}\n{head.decode(errors='replace')}\n{body[:200]!r}\n")
    s.close()
