"""Helpers the label tests share: a database of walkers, a running server, raw HTTP, Chromium."""

from __future__ import annotations

import http.client
import json
import shutil
from contextlib import contextmanager
from pathlib import Path

from conftest import skip_or_fail

from gbdb import imageio, pipeline, synth
from gbdb.demo import figure_labels
from gbdb.label.api import LabelSession
from gbdb.label.server import LabelServer, serve_in_thread, stop
from gbdb.store.database import init_database, open_database
from gbdb.store.library import Library

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def make_library(root: Path, n: int = 3, labelled: tuple[int, ...] = ()):
    """A fresh database of ``n`` synthetic walkers; the 0-based indices in ``labelled`` get joints.

    Returns (library, figures); the caller disposes ``library.db``.
    """
    figures = synth.make_walkers(n, rng=11)
    lib = Library(init_database(root))
    for k, fig in enumerate(figures):
        joints = figure_labels(fig) if k in labelled else None
        pipeline.add_exemplar(lib, imageio.encode_png(fig.image), mask=fig.mask, joints=joints)
    return lib, figures


def build_template(root: Path, n: int = 3, labelled: tuple[int, ...] = ()):
    """A database to copy for each test (migrating and adding once is most of a test's time).

    Returns the figures; the database at ``root`` is closed.
    """
    lib, figures = make_library(root, n, labelled)
    lib.db.dispose()
    return figures


def copy_library(template: Path, dest: Path) -> Library:
    """An open Library on a fresh copy of a template database; the caller disposes ``.db``."""
    shutil.copytree(template, dest)
    return Library(open_database(dest))


def fake_suggest(figures, source: int = 2, confidence: float = 0.72, shift=(4.0, -3.0)):
    """A stand-in for the matcher: the right joints of each walker, moved by ``shift``."""
    from gbdb.skeleton import load_template

    names = load_template("default14").joints

    def suggest(library, exemplar_id):
        fig = figures[exemplar_id - 1]
        return {
            "exemplar": source,
            "cost": 0.5,
            "confidence": confidence,
            "joints": {
                n: {"x": float(x) + shift[0], "y": float(y) + shift[1], "confidence": 0.8}
                for n, (x, y) in zip(names, fig.joints, strict=True)
            },
        }

    return suggest


@contextmanager
def running(library: Library, ids: list[int] | None = None, suggest=None, **kw):
    """A LabelServer on a free port, served from a thread, stopped (and joined) afterwards."""
    ids = ids or [i.id for i in library.list()]
    server = LabelServer(LabelSession(library, ids, suggest=suggest), **kw)
    thread = serve_in_thread(server)
    try:
        yield server
    finally:
        stop(server, thread)


def request(
    server: LabelServer,
    method: str,
    path: str,
    *,
    body: object = None,
    headers: dict | None = None,
    token: bool = True,
) -> tuple[int, dict, bytes]:
    """One request sent as given (http.client does not clean the path). Returns status, headers
    and body; the connection is closed before returning."""
    conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10)
    try:
        h = {"Host": f"127.0.0.1:{server.port}"}
        if token:
            h["X-Gbdb-Token"] = server.token
        data = None
        if body is not None:
            data = body if isinstance(body, bytes) else json.dumps(body).encode()
            h["Content-Type"] = "application/json"
        h.update(headers or {})
        conn.putrequest(method, path, skip_host=True, skip_accept_encoding=True)
        for k, v in h.items():
            conn.putheader(k, v)
        if data is not None:
            conn.putheader("Content-Length", str(len(data)))
        conn.endheaders(data)
        resp = conn.getresponse()
        return resp.status, dict(resp.getheaders()), resp.read()
    finally:
        conn.close()


def request_json(server, method, path, **kw) -> tuple[int, dict]:
    status, _, body = request(server, method, path, **kw)
    return status, json.loads(body) if body else {}


@contextmanager
def chromium():
    """A headless Chromium driven by Playwright, closed afterwards; skip (or fail under
    GBDB_STRICT=1) when either is missing."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        skip_or_fail("the playwright package is not installed (pip install '.[test]')")
    if not Path(CHROMIUM).exists() and not shutil.which("chromium"):
        skip_or_fail(f"Chromium is not installed at {CHROMIUM} (apt-get install chromium)")
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()
