"""The command center's live site map: an HTTP server in the command-center process.

    GET /                 the map page (command_center/static/: no script from elsewhere)
    GET /api/site         the site: origin, floor, the plan's walls and doors, run id
    GET /api/state        everything the page draws, now (anchors, robots, victims, warnings)
    GET /api/stream       the same, live, as server-sent events (text/event-stream)
    GET /api/evidence     the fusion's floor image (evidence per cell)
    GET /api/export?format=geojson|kml|csv   the run's victims, tracks and anchors, WGS84

docs/protocol.md describes every document.  The stream coalesces: each event has a
key (a robot, an anchor, the victims, the warnings, the evidence) and a client that
falls behind gets only the newest event of each key, so a slow page never makes the
server queue.  With ``users`` (the secured profile) the server runs over TLS and
every path but the login page needs a session cookie from ``POST /login``.
"""

from __future__ import annotations

import json
import logging
import secrets
import ssl
import threading
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from common.edge.secure import check_password

__all__ = ["LiveHub", "WebMap", "load_users", "parse_listen"]

log = logging.getLogger("cc.web")
STATIC = Path(__file__).resolve().parent / "static"
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
          ".css": "text/css; charset=utf-8", ".png": "image/png", ".svg": "image/svg+xml"}
_SESSION_S = 12 * 3600


def parse_listen(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6) -> (host, port); a clear error otherwise."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"web listen address {text!r}: give HOST:PORT, e.g. 127.0.0.1:8470")
    return host, int(port)


def load_users(path: str | Path) -> dict[str, str]:
    """``user:hash`` lines (:func:`hash_password`); a clear error for a bad file."""
    users = {}
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        user, sep, h = line.partition(":")
        if not sep or not user or not h.startswith("pbkdf2_sha256$"):
            raise ValueError(f"{path}:{n}: expected 'user:pbkdf2_sha256$...'")
        users[user] = h
    if not users:
        raise ValueError(f"{path}: no users")
    return users


class LiveHub:
    """The newest event of each key, numbered; clients wait for numbers they have not sent."""

    def __init__(self):
        self._cond = threading.Condition()
        self._seq = 0
        self._latest: dict[str, tuple[int, str, str]] = {}     # key -> (seq, event name, JSON text)
        self.closed = False

    def publish(self, key: str, event: str, data) -> None:
        text = json.dumps(data, separators=(",", ":"), allow_nan=False)
        with self._cond:
            self._seq += 1
            self._latest[key] = (self._seq, event, text)
            self._cond.notify_all()

    def since(self, seq: int, timeout: float) -> tuple[int, list[tuple[str, str]]]:
        """Events newer than ``seq`` (oldest first; waits up to ``timeout`` for one) and the newest
        number."""
        with self._cond:
            if self._seq <= seq and not self.closed:
                self._cond.wait(timeout)
            out = sorted((s, e, t) for s, e, t in self._latest.values() if s > seq)
            return self._seq, [(e, t) for _, e, t in out]

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._cond.notify_all()


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True


class WebMap:
    """Serve the map of ``source`` (an object with ``web_site()``, ``web_state()``,
    ``web_evidence()`` and ``web_export(fmt) -> (bytes, content type, file name)``)."""

    def __init__(self, source, hub: LiveHub, listen: str, tls: tuple[Path, Path] | None = None,
                 users: dict[str, str] | None = None):
        host, port = parse_listen(listen)
        self.source, self.hub, self.users = source, hub, users
        self.sessions: dict[str, tuple[str, float]] = {}
        self._lock = threading.Lock()
        handler = type("Handler", (_Handler,), {"web": self})
        self.httpd = _Server((host, port), handler)
        self.tls = tls is not None
        if tls is not None:
            ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
            ctx.minimum_version = ssl.TLSVersion.TLSv1_2
            ctx.load_cert_chain(str(tls[0]), str(tls[1]))
            self.httpd.socket = ctx.wrap_socket(self.httpd.socket, server_side=True)
        h, p = self.httpd.server_address[:2]
        shown = f"[{h}]" if ":" in h else h
        self.url = f"{'https' if self.tls else 'http'}://{shown}:{p}/"
        self._thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.2},
                                        daemon=True, name="web")

    def start(self) -> "WebMap":
        self._thread.start()
        return self

    def close(self) -> None:
        self.hub.close()
        self.httpd.shutdown()
        self.httpd.server_close()

    # sessions (secured profile)
    def login(self, user: str, password: str) -> str | None:
        stored = (self.users or {}).get(user)
        if stored is None or not check_password(password, stored):
            return None
        token = secrets.token_urlsafe(32)
        with self._lock:
            now = time.time()
            self.sessions = {k: v for k, v in self.sessions.items() if v[1] > now}
            self.sessions[token] = (user, now + _SESSION_S)
        return token

    def session_user(self, cookie_header: str | None) -> str | None:
        if self.users is None:
            return "anyone"
        for part in (cookie_header or "").split(";"):
            name, _, value = part.strip().partition("=")
            if name == "uwb_session":
                with self._lock:
                    s = self.sessions.get(value)
                if s is not None and s[1] > time.time():
                    return s[0]
        return None


_LOGIN = """<!doctype html><html><head><meta charset="utf-8"><title>UWB site map: log in</title>
<link rel="stylesheet" href="/style.css"><link rel="icon" href="/favicon.svg" type="image/svg+xml"></head><body class="login"><form method="post" action="/login">
<h1>UWB rescue site</h1><p>{msg}</p>
<label>user <input name="user" id="user" autocomplete="username"></label>
<label>password <input name="password" id="password" type="password" autocomplete="current-password"></label>
<button type="submit" id="login">log in</button></form></body></html>"""


class _Handler(BaseHTTPRequestHandler):
    web: WebMap
    protocol_version = "HTTP/1.1"
    server_version = "uwb-cc"

    def log_message(self, fmt, *args):        # noqa: D401  (quiet: the node log says what matters)
        log.debug("%s %s", self.address_string(), fmt % args)

    def _send(self, status: int, body: bytes, ctype: str, headers: dict | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Content-Security-Policy", "default-src 'self'; img-src 'self' data:; "
                         "style-src 'self'; script-src 'self'")
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, data, status: int = 200) -> None:
        self._send(status, json.dumps(data, separators=(",", ":"), allow_nan=False).encode(),
                   "application/json")

    def _error(self, status: int, msg: str) -> None:
        self._json({"error": msg}, status)

    def _authorised(self, path: str) -> bool:
        if self.web.session_user(self.headers.get("Cookie")) is not None:
            return True
        if path in ("/", "/index.html"):
            self._send(HTTPStatus.SEE_OTHER, b"", "text/plain", {"Location": "/login"})
        else:
            self._error(HTTPStatus.UNAUTHORIZED, "log in first (POST /login)")
        return False

    def do_HEAD(self):
        self.do_GET()

    def do_GET(self):
        try:
            url = urlsplit(self.path)
            path = url.path
            if path == "/login":
                if self.web.users is None:
                    return self._send(HTTPStatus.SEE_OTHER, b"", "text/plain", {"Location": "/"})
                return self._send(200, _LOGIN.format(msg="Log in to see the site.").encode(), _TYPES[".html"])
            if path in ("/style.css", "/favicon.svg", "/favicon.ico"):
                return self._static("favicon.svg" if path.startswith("/favicon") else "style.css")
            if not self._authorised(path):
                return None
            if path in ("/", "/index.html"):
                return self._static("index.html")
            if path == "/app.js":
                return self._static("app.js")
            if path == "/api/site":
                return self._json(self.web.source.web_site())
            if path == "/api/state":
                return self._json(self.web.source.web_state())
            if path == "/api/evidence":
                return self._json(self.web.source.web_evidence())
            if path == "/api/export":
                fmt = parse_qs(url.query).get("format", ["geojson"])[0]
                try:
                    body, ctype, name = self.web.source.web_export(fmt)
                except ValueError as exc:
                    return self._error(HTTPStatus.BAD_REQUEST, str(exc))
                return self._send(200, body, ctype, {"Content-Disposition": f'attachment; filename="{name}"'})
            if path == "/api/stream":
                return self._stream()
            return self._error(HTTPStatus.NOT_FOUND, f"no such page: {path}")
        except (BrokenPipeError, ConnectionResetError, ssl.SSLError):
            return None
        except Exception as exc:          # a bug here must not take the command center down
            log.exception("web: %s failed", self.path)
            try:
                self._error(HTTPStatus.INTERNAL_SERVER_ERROR, f"{type(exc).__name__}: {exc}")
            except OSError:
                pass
            return None

    def do_POST(self):
        if urlsplit(self.path).path != "/login" or self.web.users is None:
            return self._error(HTTPStatus.NOT_FOUND, "no such form")
        try:
            n = min(int(self.headers.get("Content-Length", "0")), 4096)
        except ValueError:
            n = 0
        form = parse_qs(self.rfile.read(n).decode("utf-8", "replace"))
        token = self.web.login(form.get("user", [""])[0], form.get("password", [""])[0])
        if token is None:
            log.warning("web: failed login from %s", self.address_string())
            return self._send(HTTPStatus.UNAUTHORIZED, _LOGIN.format(msg="Wrong user or password.").encode(),
                              _TYPES[".html"])
        cookie = f"uwb_session={token}; HttpOnly; SameSite=Strict; Path=/; Max-Age={_SESSION_S}"
        if self.web.tls:
            cookie += "; Secure"
        return self._send(HTTPStatus.SEE_OTHER, b"", "text/plain", {"Location": "/", "Set-Cookie": cookie})

    def _static(self, name: str) -> None:
        f = STATIC / name
        self._send(200, f.read_bytes(), _TYPES.get(f.suffix, "application/octet-stream"))

    def _stream(self) -> None:
        self.send_response(200)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-store")
        self.send_header("Connection", "close")
        self.end_headers()
        self.close_connection = True
        # the snapshot first, then every newer event of each key
        seq, _ = self.web.hub.since(1 << 62, 0)
        self.wfile.write(b"event: state\ndata: " + json.dumps(self.web.source.web_state(),
                                                             separators=(",", ":")).encode() + b"\n\n")
        self.wfile.flush()
        last_beat = time.monotonic()
        while not self.web.hub.closed:
            seq, events = self.web.hub.since(seq, 5.0)
            out = b"".join(f"event: {e}\ndata: {t}\n\n".encode() for e, t in events)
            if not out and time.monotonic() - last_beat > 15:
                out = b": keep-alive\n\n"
            if out:
                self.wfile.write(out)
                self.wfile.flush()
                last_beat = time.monotonic()
