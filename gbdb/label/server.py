"""The label page's local HTTP server: static files and a small JSON API, behind a token.

Routes (every one needs the token, see below)::

    GET  /                                   the page (``/?token=T`` sets the cookie, then redirects)
    GET  /static/<name>                      a file of gbdb/label/static (a fixed list)
    GET  /api/exemplars                      the run's exemplars and how many are labelled
    GET  /api/exemplars/<id>                 one exemplar: labels, template, part masks (RLE)
    GET  /api/exemplars/<id>/image           its stored image file
    POST /api/exemplars/<id>/default-masks   part masks implied by {"joints": [...]}
    PUT  /api/exemplars/<id>/labels          save a labels document with "expected_version"
    GET  /api/exemplars/<id>/suggestion      joints suggested by the matcher

Errors are JSON ``{"error": "one line"}`` with 400 (bad input: any body that is not a well-formed
document of the route, whatever is wrong with it), 401 (no token), 403 (another origin or host),
404 (no such route or exemplar), 408 (a request that took too long to arrive), 409 (a stale save;
the body adds ``current_version``), 503 (no matcher, or the server is stopping).

Security, for a server that can write the database: a random token is required on every request,
as the ``X-Gbdb-Token`` header or the cookie the token URL sets; the ``Host`` header must name this
server (against DNS rebinding), and ``Origin`` and ``Sec-Fetch-Site``, when the browser sends them,
must say the request comes from the page itself (against other sites' forms and scripts). Paths
are matched against fixed patterns and images are found by exemplar id through the library, so no
part of a request path ever reaches the file system.

The server speaks HTTP/1.0 (one request per connection), one thread per connection. A connection
idle for ``idle_timeout`` seconds, or whose request has not fully arrived after
``request_deadline`` seconds, is closed, so idle or slow clients cannot pile up threads.
``server_close`` stops accepting, drops every connection that is not in the middle of a save at
once, and waits for the saves under way: a save either finishes before the process exits or,
if its request had not fully arrived, is never started. The threads are daemons so that a
suggestion being computed for a dropped connection cannot keep the process alive; the saves are
waited for explicitly instead, and the library's own ordering (files first, catalog last) covers
a harder kill.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import re
import secrets
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from http import HTTPStatus
from http.cookies import CookieError, SimpleCookie
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from urllib.parse import parse_qs, urlsplit

from gbdb.errors import GbdbError, InputError, NotFoundError
from gbdb.label.api import LabelSession
from gbdb.store.library import ConflictError

#: The header scripts may send the token in (the page itself relies on the cookie).
TOKEN_HEADER = "X-Gbdb-Token"
#: Largest request body accepted: a labels document of a large image's masks fits easily.
MAX_BODY = 64 * 1024 * 1024
#: Seconds a connection may stay silent (no byte of a request, or a client not reading the answer).
IDLE_TIMEOUT = 5.0
#: Seconds a request may take to arrive whole: a client trickling bytes cannot hold a thread.
REQUEST_DEADLINE = 30.0
#: Seconds ``server_close`` gives the dropped connections' threads to end (saves are not bounded).
CLOSE_GRACE = 0.5

STATIC_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".svg": "image/svg+xml",
    ".png": "image/png",
}

#: Headers on every answer: nothing is cached (the page must see saves), nothing is framed, the
#: token URL never leaks as a referrer, and the page may load only its own scripts and images.
SECURITY_HEADERS = {
    "Cache-Control": "no-store",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
    "Content-Security-Policy": (
        "default-src 'self'; img-src 'self' blob: data:; style-src 'self'; script-src 'self'; "
        "connect-src 'self'; frame-ancestors 'none'; form-action 'none'; base-uri 'none'"
    ),
}

_ID = r"/api/exemplars/([1-9][0-9]{0,17})"
ROUTES: list[tuple[str, re.Pattern, str]] = [
    ("GET", re.compile(r"/"), "page"),
    ("GET", re.compile(r"/static/([A-Za-z0-9_-]+\.[a-z]+)"), "static"),
    ("GET", re.compile(r"/api/exemplars"), "listing"),
    ("GET", re.compile(_ID), "exemplar"),
    ("GET", re.compile(_ID + r"/image"), "image"),
    ("POST", re.compile(_ID + r"/default-masks"), "default_masks"),
    ("PUT", re.compile(_ID + r"/labels"), "save"),
    ("GET", re.compile(_ID + r"/suggestion"), "suggestion"),
]


class HttpError(Exception):
    """An answer other than 200, raised inside a handler and sent as JSON."""

    def __init__(self, status: int, message: str, **extra):
        super().__init__(message)
        self.status = status
        self.extra = extra


def static_files() -> dict[str, tuple[bytes, str]]:
    """The page's files, read once: name -> (content, media type)."""
    out = {}
    for entry in (resources.files("gbdb.label") / "static").iterdir():
        ext = "." + entry.name.rsplit(".", 1)[-1] if "." in entry.name else ""
        if entry.is_file() and ext in STATIC_TYPES:
            out[entry.name] = (entry.read_bytes(), STATIC_TYPES[ext])
    return out


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address) only reaches this machine."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def is_wildcard(host: str) -> bool:
    return host in ("", "0.0.0.0", "::")


class ClientGone(Exception):
    """The connection failed or was dropped; nobody is left to answer."""


class Stopping(Exception):
    """The server is stopping: a save that had not started yet is refused."""


@dataclass
class _Connection:
    thread: threading.Thread
    opened: float
    #: Whether the whole request has arrived (from then on only the idle timeout applies).
    arrived: bool = False
    saving: bool = False


class LabelServer(ThreadingHTTPServer):
    """A ThreadingHTTPServer serving one :class:`LabelSession`.

    Parameters
    ----------
    session : the exemplars and the library.
    host : interface to listen on; 127.0.0.1 unless a team shares the page.
    port : 0 picks a free port.
    token : the secret; a fresh random one by default.
    log : called with one line per request (the CLI passes a printer); silent by default.
    idle_timeout : seconds a connection may stay silent before it is closed.
    request_deadline : seconds a request may take to arrive whole before it is closed.
    """

    # Daemons, so that no computation for a dropped connection keeps the process alive; the
    # saves under way are waited for by server_close instead (see the module's docstring).
    daemon_threads = True
    block_on_close = False
    # A page opens several connections at once; a full backlog would make the next ones wait
    # for TCP's one-second retry.
    request_queue_size = 64

    def __init__(
        self,
        session: LabelSession,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        token: str | None = None,
        log: Callable[[str], None] | None = None,
        idle_timeout: float = IDLE_TIMEOUT,
        request_deadline: float = REQUEST_DEADLINE,
    ):
        host = host.strip("[]")
        if ":" in host:
            self.address_family = socket.AF_INET6
        self.session = session
        self.token = token or secrets.token_urlsafe(32)
        self.log = log
        self.static = static_files()
        self.host = host
        self.idle_timeout = idle_timeout
        self.request_deadline = request_deadline
        self._connections: dict[socket.socket, _Connection] = {}
        self._changed = threading.Condition()
        self._closing = False
        super().__init__((host, port), LabelHandler)
        self.port = self.server_address[1]
        self.cookie_name = f"gbdb_token_{self.port}"  # cookies ignore ports: one per server
        self.allowed_hosts = self._allowed_hosts()

    def _allowed_hosts(self) -> set[str] | None:
        """``Host`` header values that name this server; None accepts any (a wildcard bind)."""
        if is_wildcard(self.host):
            return None
        names = {self.host, self.server_address[0]}  # the name given and what it resolved to
        if is_loopback(self.host):
            names |= {"127.0.0.1", "localhost", "::1"}
        names = {f"[{n}]" if ":" in n else n for n in names}
        allowed = {f"{n}:{self.port}" for n in names}
        return allowed | names if self.port == 80 else allowed  # Host may omit the default port

    # -- connections ---------------------------------------------------------------------------
    def process_request(self, request, client_address) -> None:
        """Serve one connection on a thread of its own, registered so that stopping can drop it."""
        thread = threading.Thread(
            target=self.process_request_thread,
            args=(request, client_address),
            name="gbdb-label-request",
            daemon=True,
        )
        with self._changed:
            if self._closing:
                self.shutdown_request(request)
                return
            self._connections[request] = _Connection(thread, time.monotonic())
        thread.start()

    def shutdown_request(self, request) -> None:
        with self._changed:
            self._connections.pop(request, None)
            self._changed.notify_all()
        super().shutdown_request(request)

    def handle_error(self, request, client_address) -> None:
        # The handler answers every error itself; what reaches here is a connection that broke
        # in the base class's own reading, which deserves a log line, not a traceback.
        if self.log is not None:
            self.log(f"{client_address[0]} connection error")

    def arrived(self, request) -> None:
        """Mark a connection's request as fully read: the request deadline no longer applies."""
        with self._changed:
            if request in self._connections:
                self._connections[request].arrived = True

    @contextmanager
    def saving(self, request) -> Iterator[None]:
        """Hold a save: ``server_close`` waits for it. Raises Stopping once the server stops."""
        with self._changed:
            conn = self._connections.get(request)
            if self._closing or conn is None:
                raise Stopping("the server is stopping: the labels were not saved")
            conn.saving = True
        try:
            yield
        finally:
            with self._changed:
                conn.saving = False
                self._changed.notify_all()

    @staticmethod
    def _drop(request: socket.socket) -> None:
        # shutdown, not close: the handler thread still owns the socket, and a blocked read or
        # write in it returns (or fails) at once instead of waiting for the timeout.
        try:
            request.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass

    def service_actions(self) -> None:
        """Between polls of serve_forever: drop requests that are taking too long to arrive."""
        now = time.monotonic()
        with self._changed:
            late = [
                r
                for r, c in self._connections.items()
                if not c.arrived and now - c.opened > self.request_deadline
            ]
        for request in late:
            self._drop(request)

    def server_close(self) -> None:
        """Stop accepting, drop every connection not in a save, wait for the saves, then return.

        Connections dropped while their request is still arriving never start a save; answers
        being computed (a suggestion) go nowhere. Only saves under way are waited for, however
        long they take; the other threads get ``CLOSE_GRACE`` seconds to end.
        """
        with self._changed:
            self._closing = True
        super().server_close()  # the listening socket: nothing new is accepted
        with self._changed:
            for request, conn in self._connections.items():
                if not conn.saving:
                    self._drop(request)
            while any(c.saving for c in self._connections.values()):
                self._changed.wait(0.1)
            threads = [c.thread for c in self._connections.values()]
        deadline = time.monotonic() + CLOSE_GRACE
        for thread in threads:
            thread.join(max(0.0, deadline - time.monotonic()))

    @property
    def url(self) -> str:
        host = self.host
        if is_wildcard(host):
            host = socket.gethostname()
        elif ":" in host:
            host = f"[{host}]"
        return f"http://{host}:{self.port}/"

    @property
    def token_url(self) -> str:
        """The address to open: it carries the token once, and the page then keeps a cookie."""
        return f"{self.url}?token={self.token}"


class LabelHandler(BaseHTTPRequestHandler):
    server: LabelServer
    protocol_version = "HTTP/1.0"
    server_version = "gbdb-label"
    sys_version = ""

    # -- plumbing ------------------------------------------------------------------------------
    def setup(self) -> None:
        self.timeout = self.server.idle_timeout  # StreamRequestHandler sets it on the socket
        super().setup()

    def log_message(self, format: str, *args) -> None:  # noqa: A002 (the base class's name)
        if self.server.log is not None:
            line = f"{self.address_string()} {format % args}"
            self.server.log(line.replace(self.server.token, "<token>"))

    def do_GET(self) -> None:
        self._handle("GET")

    def do_POST(self) -> None:
        self._handle("POST")

    def do_PUT(self) -> None:
        self._handle("PUT")

    def _send(self, status: int, body: bytes, content_type: str, headers: dict | None = None):
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        for k, v in {**SECURITY_HEADERS, **(headers or {})}.items():
            self.send_header(k, v)
        try:
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(body)
        except OSError as exc:  # the client went away, stopped reading, or was dropped
            raise ClientGone(str(exc)) from None

    def _json(self, status: int, data: dict) -> None:
        self._send(status, json.dumps(data).encode(), "application/json")

    def _body(self) -> object:
        if self.headers.get_content_type() != "application/json":
            # Forms of other sites cannot send this type without asking first (CORS preflight).
            raise HttpError(HTTPStatus.UNSUPPORTED_MEDIA_TYPE, "send application/json")
        try:
            length = int(self.headers.get("Content-Length", ""))
        except ValueError:
            raise HttpError(HTTPStatus.LENGTH_REQUIRED, "Content-Length is required") from None
        if length < 0 or length > MAX_BODY:
            raise HttpError(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, "request body is too large")
        try:
            raw = self.rfile.read(length)
        except TimeoutError:
            raise HttpError(
                HTTPStatus.REQUEST_TIMEOUT, "the request body stopped arriving"
            ) from None
        except OSError as exc:
            raise ClientGone(str(exc)) from None
        if len(raw) < length:
            raise ClientGone("the connection closed before the whole body arrived")
        self.server.arrived(self.connection)
        try:
            data = json.loads(raw)
        except (ValueError, UnicodeDecodeError, RecursionError) as exc:
            raise HttpError(HTTPStatus.BAD_REQUEST, f"body is not valid JSON ({exc})") from None
        if not isinstance(data, dict):
            raise HttpError(HTTPStatus.BAD_REQUEST, "body must be a JSON object")
        return data

    # -- the checks every request passes -------------------------------------------------------
    def _check_origin(self) -> None:
        host = self.headers.get("Host", "")
        allowed = self.server.allowed_hosts
        if allowed is not None and host not in allowed:
            raise HttpError(HTTPStatus.FORBIDDEN, f"this server does not answer for host {host!r}")
        origin = self.headers.get("Origin")
        if origin is not None and origin != f"http://{host}":
            raise HttpError(HTTPStatus.FORBIDDEN, "requests from other origins are refused")
        site = self.headers.get("Sec-Fetch-Site")
        if site is not None and site not in ("same-origin", "none"):
            raise HttpError(HTTPStatus.FORBIDDEN, "requests from other sites are refused")

    def _given_token(self) -> str | None:
        header = self.headers.get(TOKEN_HEADER)
        if header:
            return header
        try:
            cookies = SimpleCookie(self.headers.get("Cookie", ""))
        except CookieError:
            return None
        morsel = cookies.get(self.server.cookie_name)
        return morsel.value if morsel else None

    def _token_ok(self, given: str | None) -> bool:
        return given is not None and hmac.compare_digest(given.encode(), self.server.token.encode())

    # -- dispatch ------------------------------------------------------------------------------
    def _handle(self, method: str) -> None:
        if method == "GET":
            self.server.arrived(self.connection)  # the headers were the whole request
        try:
            self._check_origin()
            split = urlsplit(self.path)
            path = split.path
            if method == "GET" and path == "/" and "token" in parse_qs(split.query):
                self._login(parse_qs(split.query)["token"][0])
                return
            if not self._token_ok(self._given_token()):
                raise HttpError(
                    HTTPStatus.UNAUTHORIZED,
                    "missing or wrong token: open the address `gbdb label` printed",
                )
            wrong_method = False
            for route_method, pattern, name in ROUTES:
                match = pattern.fullmatch(path)
                if match and route_method == method:
                    getattr(self, f"_route_{name}")(*match.groups())
                    return
                wrong_method |= match is not None
            if wrong_method:
                raise HttpError(HTTPStatus.METHOD_NOT_ALLOWED, f"{method} is not for {path}")
            raise HttpError(HTTPStatus.NOT_FOUND, f"no such page: {path}")
        except ClientGone:
            self.close_connection = True
        except HttpError as exc:
            self._answer_error(exc.status, {"error": str(exc), **exc.extra})
        except Stopping as exc:
            self._answer_error(HTTPStatus.SERVICE_UNAVAILABLE, {"error": str(exc)})
        except ConflictError as exc:
            self._answer_error(
                HTTPStatus.CONFLICT, {"error": str(exc), "current_version": exc.current_version}
            )
        except NotFoundError as exc:
            self._answer_error(HTTPStatus.NOT_FOUND, {"error": str(exc)})
        except InputError as exc:
            self._answer_error(HTTPStatus.BAD_REQUEST, {"error": str(exc)})
        except GbdbError as exc:
            self._answer_error(HTTPStatus.INTERNAL_SERVER_ERROR, {"error": str(exc)})
        except Exception as exc:  # the page shows the message instead of a silent failure
            self.log_error("internal error: %r", exc)
            self._answer_error(
                HTTPStatus.INTERNAL_SERVER_ERROR, {"error": f"internal error: {exc}"}
            )

    def _answer_error(self, status: int, data: dict) -> None:
        try:
            self._json(status, data)
        except ClientGone:
            self.close_connection = True

    def _login(self, token: str) -> None:
        """Trade the token in the URL for a cookie, and drop it from the address bar."""
        if not self._token_ok(token):
            raise HttpError(HTTPStatus.UNAUTHORIZED, "wrong token: open the address printed")
        cookie = f"{self.server.cookie_name}={self.server.token}; Path=/; HttpOnly; SameSite=Strict"
        self._send(HTTPStatus.SEE_OTHER, b"", "text/plain", {"Location": "/", "Set-Cookie": cookie})

    # -- routes --------------------------------------------------------------------------------
    def _route_page(self) -> None:
        self._route_static("index.html")

    def _route_static(self, name: str) -> None:
        if name not in self.server.static:
            raise HttpError(HTTPStatus.NOT_FOUND, f"no such file: {name}")
        body, content_type = self.server.static[name]
        self._send(HTTPStatus.OK, body, content_type)

    def _route_listing(self) -> None:
        self._json(HTTPStatus.OK, self.server.session.listing())

    def _route_exemplar(self, exemplar_id: str) -> None:
        self._json(HTTPStatus.OK, self.server.session.exemplar(int(exemplar_id)))

    def _route_image(self, exemplar_id: str) -> None:
        body, content_type = self.server.session.image(int(exemplar_id))
        self._send(HTTPStatus.OK, body, content_type)

    def _route_default_masks(self, exemplar_id: str) -> None:
        body = self._body()
        self._json(HTTPStatus.OK, self.server.session.default_masks(int(exemplar_id), body))

    def _route_save(self, exemplar_id: str) -> None:
        body = self._body()
        session = self.server.session
        doc = session.parse_save(int(exemplar_id), body)
        with self.server.saving(self.connection):
            session.save_parsed(int(exemplar_id), doc)
        self._json(HTTPStatus.OK, session.exemplar(int(exemplar_id)))

    def _route_suggestion(self, exemplar_id: str) -> None:
        self._json(HTTPStatus.OK, self.server.session.suggestion(int(exemplar_id)))


def serve_in_thread(server: LabelServer) -> threading.Thread:
    """Run ``server`` on a background thread (tests); stop it with ``stop(server, thread)``."""
    # A short poll keeps shutdown() quick; the CLI's serve_forever keeps the default.
    thread = threading.Thread(
        target=server.serve_forever, kwargs={"poll_interval": 0.05}, name="gbdb-label", daemon=True
    )
    thread.start()
    return thread


def stop(server: LabelServer, thread: threading.Thread | None = None) -> None:
    """Stop serving, wait for requests under way (saves included), and close the socket."""
    if thread is not None:
        server.shutdown()
        thread.join()
    server.server_close()
