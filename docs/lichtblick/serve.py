#!/usr/bin/env python3
"""Static server for the Lichtblick web build, with HTTP Range support (Lichtblick's remote-file
data source reads .mcap files with Range requests) and CORS.
usage: serve.py PORT WEBROOT [URLPREFIX=DIR ...]   e.g. serve.py 8080 web/.webpack data=/work/fox/data
"""
import os, re, sys, mimetypes
from http.server import ThreadingHTTPServer, SimpleHTTPRequestHandler
from urllib.parse import unquote, urlsplit

PORT = int(sys.argv[1]); ROOT = os.path.abspath(sys.argv[2])
MOUNTS = {}
for a in sys.argv[3:]:
    k, v = a.split("=", 1); MOUNTS[k.strip("/")] = os.path.abspath(v)
mimetypes.add_type("application/wasm", ".wasm")
mimetypes.add_type("text/javascript", ".js")

class H(SimpleHTTPRequestHandler):
    def translate_path(self, path):
        p = unquote(urlsplit(path).path).lstrip("/")
        first, _, rest = p.partition("/")
        if first in MOUNTS:
            return os.path.join(MOUNTS[first], os.path.normpath("/" + rest).lstrip("/"))
        return os.path.join(ROOT, os.path.normpath("/" + p).lstrip("/"))
    def end_headers(self):
        self.send_header("Access-Control-Allow-Origin", "*")
        self.send_header("Access-Control-Allow-Headers", "Range")
        self.send_header("Access-Control-Expose-Headers", "Content-Range, Content-Length, Accept-Ranges")
        self.send_header("Accept-Ranges", "bytes")
        self.send_header("Cache-Control", "no-store")
        super().end_headers()
    def do_OPTIONS(self):
        self.send_response(204); self.end_headers()
    def send_head(self):
        path = self.translate_path(self.path)
        if os.path.isdir(path):
            path = os.path.join(path, "index.html")
        rng = self.headers.get("Range")
        if not rng or not os.path.isfile(path):
            return super().send_head()
        m = re.match(r"bytes=(\d*)-(\d*)$", rng.strip())
        size = os.path.getsize(path)
        if not m:
            self.send_error(416); return None
        s, e = m.groups()
        if s == "":
            start = max(0, size - int(e)); end = size - 1
        else:
            start = int(s); end = min(size - 1, int(e)) if e else size - 1
        if start > end or start >= size:
            self.send_response(416); self.send_header("Content-Range", f"bytes */{size}"); self.end_headers(); return None
        f = open(path, "rb"); f.seek(start)
        self.send_response(206)
        self.send_header("Content-Type", self.guess_type(path))
        self.send_header("Content-Range", f"bytes {start}-{end}/{size}")
        self.send_header("Content-Length", str(end - start + 1))
        self.end_headers()
        self._remaining = end - start + 1
        return f
    def copyfile(self, src, dst):
        n = getattr(self, "_remaining", None)
        if n is None:
            return super().copyfile(src, dst)
        while n > 0:
            b = src.read(min(65536, n))
            if not b: break
            dst.write(b); n -= len(b)
        self._remaining = None
    def log_message(self, fmt, *args):
        sys.stderr.write("%s\n" % (fmt % args))

ThreadingHTTPServer(("127.0.0.1", PORT), H).serve_forever()
