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

Errors are JSON ``{"error": "one line"}`` with 400 (bad input), 401 (no token), 403 (another
origin or host), 404, 409 (a stale save; the body adds ``current_version``), 503 (no matcher).

Security, for a server that can write the database: a random token is required on every request,
as the ``X-Gbdb-Token`` header or the cookie the token URL sets; the ``Host`` header must name this
server (against DNS rebinding), and ``Origin`` and ``Sec-Fetch-Site``, when the browser sends them,
must say the request comes from the page itself (against other sites' forms and scripts). Paths
are matched against fixed patterns and images are found by exemplar id through the library, so no
part of a request path ever reaches the file system.

The server speaks HTTP/1.0 (one request per connection) on non-daemon threads, and
``server_close`` joins them: a save under way when ctrl-c arrives finishes before the process
exits, and the library's own ordering (files first, catalog last) covers a harder kill.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import re
import secrets
import socket
import threading
from collections.abc import Callable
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


class LabelServer(ThreadingHTTPServer):
    """A ThreadingHTTPServer serving one :class:`LabelSession`.

    Parameters
    ----------
    session : the exemplars and the library.
    host : interface to listen on; 127.0.0.1 unless a team shares the page.
    port : 0 picks a free port.
    token : the secret; a fresh random one by default.
    log : called with one line per request (the CLI passes a printer); silent by default.
    """

    daemon_threads = False  # a save under way must finish, not be cut off at exit
    block_on_close = True

    def __init__(
        self,
        session: LabelSession,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        token: str | None = None,
        log: Callable[[str], None] | None = None,
    ):
        host = host.strip("[]")
        if ":" in host:
            self.address_family = socket.AF_INET6
        self.session = session
        self.token = token or secrets.token_urlsafe(32)
        self.log = log
        self.static = static_files()
        self.host = host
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
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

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
        raw = self.rfile.read(length)
        try:
            return json.loads(raw)
        except (ValueError, UnicodeDecodeError) as exc:
            raise HttpError(HTTPStatus.BAD_REQUEST, f"body is not valid JSON ({exc})") from None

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
        except HttpError as exc:
            self._json(exc.status, {"error": str(exc), **exc.extra})
        except ConflictError as exc:
            self._json(
                HTTPStatus.CONFLICT, {"error": str(exc), "current_version": exc.current_version}
            )
        except NotFoundError as exc:
            self._json(HTTPStatus.NOT_FOUND, {"error": str(exc)})
        except InputError as exc:
            self._json(HTTPStatus.BAD_REQUEST, {"error": str(exc)})
        except GbdbError as exc:
            self._json(HTTPStatus.INTERNAL_SERVER_ERROR, {"error": str(exc)})
        except (BrokenPipeError, ConnectionResetError):
            pass  # the browser went away mid-answer; nothing to tell it
        except Exception as exc:  # the page shows the message instead of a silent failure
            self.log_error("internal error: %r", exc)
            self._json(HTTPStatus.INTERNAL_SERVER_ERROR, {"error": f"internal error: {exc}"})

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
        self._json(HTTPStatus.OK, self.server.session.save(int(exemplar_id), body))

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
