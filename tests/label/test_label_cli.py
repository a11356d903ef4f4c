"""``gbdb label`` on the command line: help, --joint and --labels for scripts, serving and ctrl-c."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from conftest import run_cli as run
from conftest import snapshot
from label_support import build_template, copy_library

from gbdb import pipeline, rle
from gbdb.store.database import open_database
from gbdb.store.library import Library


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    root = tmp_path_factory.mktemp("label-cli") / "db"
    return root, build_template(root, n=3, labelled=(1,))


@pytest.fixture
def db(template, tmp_path):
    root, _ = template
    copy_library(root, tmp_path / "db").db.dispose()
    return tmp_path / "db"


def library(db) -> Library:
    return Library(open_database(db))


def joints_of(db, exemplar_id) -> dict:
    lib = library(db)
    try:
        return {j.name: j for j in lib.get(exemplar_id).joints}
    finally:
        lib.db.dispose()


def test_label_help_has_an_example(capsys):
    code, out, _ = run(capsys, "label", "--help")
    assert code == 0
    assert any(line.strip().startswith("Example:") for line in out.splitlines())
    for option in (
        "--unlabeled",
        "--sequence",
        "--joint",
        "--labels",
        "--host",
        "--port",
        "--no-browser",
    ):
        assert option in out


def test_joint_options_set_those_joints_and_keep_the_others(capsys, db):
    code, out, err = run(
        capsys,
        "label",
        2,
        "--db",
        db,
        "--joint",
        "head=120,44",
        "--joint",
        "left_knee=101,230,occluded",
    )
    assert code == 0, err
    assert "labelled exemplar 2" in out
    joints = joints_of(db, 2)
    assert len(joints) == 14
    assert (joints["head"].x, joints["head"].y, joints["head"].visibility) == (120, 44, "visible")
    assert (joints["left_knee"].x, joints["left_knee"].visibility) == (101, "occluded")
    code, _, err = run(capsys, "label", 1, "--db", db, "--joint", "neck=absent")
    assert code == 0, err
    assert joints_of(db, 1) == {"neck": joints_of(db, 1)["neck"]}
    assert joints_of(db, 1)["neck"].visibility == "absent"


@pytest.mark.parametrize(
    "joint, code, message",
    [
        ("tail=1,2", 1, "unknown joint 'tail'"),
        ("head=900,2", 1, "outside the 240 x 320 image"),
        ("head=1,2,hidden", 2, "visible, occluded, absent"),
        ("head", 2, "NAME=X,Y"),
        ("head=a,b", 2, "numbers"),
    ],
)
def test_bad_joint_options_change_nothing(capsys, db, joint, code, message):
    before = snapshot(db)
    got, out, err = run(capsys, "label", 1, "--db", db, "--joint", joint)
    assert got == code
    assert message in " ".join(err.split())
    assert snapshot(db) == before


def test_labels_file_sets_joints_and_part_masks(capsys, db, tmp_path):
    torso = np.zeros((320, 240), bool)
    torso[100:140, 90:150] = True
    doc = {
        "format": "gbdb-labels",
        "version": 1,
        "template": "default14",
        "joints": [
            {"name": "head", "visibility": "visible", "x": 118.5, "y": 40},
            {"name": "left_wrist", "visibility": "absent"},
        ],
        "part_masks": {"torso": rle.encode(torso)},
    }
    path = tmp_path / "labels.json"
    path.write_text(json.dumps(doc))
    code, out, err = run(capsys, "label", 1, "--db", db, "--labels", path)
    assert code == 0, err
    assert "1 part masks" in out
    lib = library(db)
    try:
        info = lib.get(1)
        assert [j.to_dict() for j in info.joints] == doc["joints"]
        assert info.edited_parts == ["torso"]
        np.testing.assert_array_equal(pipeline.part_masks(lib, info)["torso"], torso)
    finally:
        lib.db.dispose()


def test_wrong_sized_mask_in_a_labels_file_is_refused(capsys, db, tmp_path):
    path = tmp_path / "labels.json"
    path.write_text(
        json.dumps({"joints": [], "part_masks": {"torso": rle.encode(np.ones((4, 4), bool))}})
    )
    before = snapshot(db)
    code, _, err = run(capsys, "label", 1, "--db", db, "--labels", path)
    assert code == 1 and "does not match" in err
    assert snapshot(db) == before


@pytest.mark.parametrize(
    "args",
    [
        ["--joint", "head=1,2", "--labels", "x.json"],
        ["--joint", "head=1,2"],  # no id
        [1, 2, "--joint", "head=1,2"],
        [1, "--unlabeled", "--joint", "head=1,2"],
    ],
    ids=["both", "no-id", "two-ids", "with-selection"],
)
def test_non_interactive_usage_errors(capsys, db, args):
    code, _, err = run(capsys, "label", "--db", db, *args)
    assert code == 2


def test_nothing_to_label_is_an_error(capsys, db):
    code, _, err = run(capsys, "label", "--db", db, "--sequence", "nope", "--no-browser")
    assert code == 1 and "no exemplars to label" in err
    code, _, err = run(capsys, "label", 7, "--db", db, "--no-browser")
    assert code == 1 and "no exemplar 7" in err


# Runs the CLI with every save slowed down, so that ctrl-c surely arrives in the middle of one.
SLOW_SAVES = """
import sys, time
from gbdb.store.library import Library
original = Library.set_labels
def slow(self, *a, **kw):
    time.sleep(SLOW)
    return original(self, *a, **kw)
Library.set_labels = slow
from gbdb.cli.app import main
sys.exit(main(sys.argv[1:]))
"""


def start(
    db, *args, slow_saves: float = 0.0, sigint_ignored: bool = False
) -> tuple[subprocess.Popen, str]:
    """``gbdb label`` in a process of its own; returns it and the token URL it printed.

    ``sigint_ignored`` starts it the way a shell without job control starts a background
    command: with SIGINT ignored.
    """
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("GBDB_DATABASE_URL", None)
    command = ["-m", "gbdb.cli.app"]
    if slow_saves:
        command = ["-c", SLOW_SAVES.replace("SLOW", repr(slow_saves), 1)]
    proc = subprocess.Popen(
        [sys.executable, *command, "label", "--db", str(db), "--no-browser", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        preexec_fn=(lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
        if sigint_ignored
        else None,
    )
    # Lines before the address (``--next`` prints what it chose) are skipped.
    match, line, proc.head = None, "", []
    for _ in range(50):
        line = proc.stdout.readline()
        proc.head.append(line)
        match = re.search(r"(http://\S+/\?token=\S+)", line)
        if match or not line:
            break
    if not match:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"no address printed: {line!r} {out!r} {err!r}")
    return proc, match.group(1)


def http(url: str, method: str = "GET", path: str = "/api/exemplars", body=None, token=True):
    import http.client
    from urllib.parse import urlsplit

    parts = urlsplit(url)
    port = parts.port
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        headers = {"Host": f"127.0.0.1:{port}"}
        if token:
            headers["X-Gbdb-Token"] = parts.query.split("=", 1)[1]
        data = None
        if body is not None:
            data = json.dumps(body).encode()
            headers["Content-Type"] = "application/json"
        conn.request(method, path, body=data, headers=headers)
        resp = conn.getresponse()
        return resp.status, resp.read()
    finally:
        conn.close()


def test_serves_until_ctrl_c_and_no_save_is_half_done(db, template):
    _, figs = template
    proc, url = start(db, "--unlabeled", slow_saves=1.5)
    try:
        assert url.startswith("http://127.0.0.1:")
        status, body = http(url)
        assert status == 200 and json.loads(body)["total"] == 2  # exemplar 2 is labelled
        assert http(url, token=False)[0] == 401
        names = json.loads(http(url, path="/api/exemplars/1")[1])["skeleton"]["joints"]
        doc = {
            "joints": [
                {"name": n, "x": float(x), "y": float(y)}
                for n, (x, y) in zip(names, figs[0].joints, strict=True)
            ],
            "expected_version": 1,
        }
        answers = []

        def send_save():
            try:
                answers.append(http(url, "PUT", "/api/exemplars/1/labels", doc))
            except OSError:  # the server stopped before it took the request: no save
                answers.append((None, b""))

        saver = threading.Thread(target=send_save)
        saver.start()
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)  # ctrl-c in the middle of the (slowed) save
        out, err = proc.communicate(timeout=30)
        saver.join(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "waiting for saves under way" in out and "stopped" in out
    lib = library(db)
    try:
        report = pipeline.check(lib)
        assert report.ok, report
        info = lib.get(1)
        # The save under way when ctrl-c came was finished and answered, not cut off.
        assert answers and answers[0][0] == 200
        assert (info.version, len(info.joints)) == (2, 14)
    finally:
        lib.db.dispose()


def serve_once_then_interrupt(proc: subprocess.Popen, url: str) -> tuple[str, str]:
    """One request to the server, then ctrl-c; its output (killed if it does not stop)."""
    try:
        assert http(url)[0] == 200
        proc.send_signal(signal.SIGINT)
        return proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_sigint_stops_the_server_even_when_started_with_it_ignored(db):
    proc, url = start(db, sigint_ignored=True)
    out, _ = serve_once_then_interrupt(proc, url)
    assert proc.returncode == 0 and "stopped" in out


def test_another_interface_is_served_with_a_warning(db):
    proc, url = start(db, "--host", "0.0.0.0")
    out, err = serve_once_then_interrupt(proc, url)
    assert "warning" in err and "0.0.0.0" in err
    assert proc.returncode == 0


def test_port_in_use_is_a_clear_error(capsys, db):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        code, _, err = run(capsys, "label", "--db", db, "--port", port, "--no-browser")
    assert code == 1 and f"cannot serve on 127.0.0.1:{port}" in err


def test_no_browser_is_opened_without_a_display(monkeypatch):
    from gbdb.cli import label as label_cli

    opened = []
    monkeypatch.setattr(label_cli.sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(label_cli.webbrowser, "get", lambda: opened.append("get"))
    assert label_cli._open_browser("http://127.0.0.1:1/") is False
    assert opened == []  # not even looked for: a console browser would take the terminal


def test_a_console_browser_is_not_started(monkeypatch):
    import webbrowser

    from gbdb.cli import label as label_cli

    monkeypatch.setenv("DISPLAY", ":0")
    console = webbrowser.GenericBrowser("lynx")
    monkeypatch.setattr(console, "open", lambda url: pytest.fail("lynx was started"))
    monkeypatch.setattr(label_cli.webbrowser, "get", lambda: console)
    assert label_cli._open_browser("http://127.0.0.1:1/") is False

    class Desktop(webbrowser.BackgroundBrowser):
        def open(self, url, new=0, autoraise=True):
            opened.append(url)
            return True

    opened = []
    monkeypatch.setattr(label_cli.webbrowser, "get", lambda: Desktop("firefox"))
    assert label_cli._open_browser("http://127.0.0.1:1/") is True
    assert opened == ["http://127.0.0.1:1/"]


def test_ctrl_c_stops_at_once_with_idle_connections_open(db):
    import socket
    from urllib.parse import urlsplit

    proc, url = start(db)
    socks = []
    try:
        port = urlsplit(url).port
        for _ in range(30):
            socks.append(socket.create_connection(("127.0.0.1", port), timeout=3))
        assert http(url)[0] == 200  # served beside them, and they have all been taken
        start_time = time.perf_counter()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
        elapsed = time.perf_counter() - start_time
    finally:
        for s in socks:
            s.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0 and "stopped" in out, err
    assert elapsed < 1.0, f"{elapsed:.2f} s to stop"
