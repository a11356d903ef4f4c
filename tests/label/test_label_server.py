"""The label server over raw HTTP: token, origins, paths, saves, conflicts, suggestions, shutdown."""

from __future__ import annotations

import json
import select
import threading
import time

import numpy as np
import pytest
from conftest import snapshot
from label_support import (
    build_template,
    copy_library,
    fake_suggest,
    make_library,
    request,
    request_json,
    running,
)

from gbdb import pipeline, rle
from gbdb.joints import JointLabel, joints_array
from gbdb.segmentation.partmasks import default_part_masks


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    root = tmp_path_factory.mktemp("label-server") / "db"
    return root, build_template(root, n=3, labelled=(1,))


@pytest.fixture
def lib_figs(template, tmp_path):
    root, figs = template
    lib = copy_library(root, tmp_path / "db")
    yield lib, figs
    lib.db.dispose()


@pytest.fixture
def server(lib_figs):
    lib, figs = lib_figs
    with running(lib, suggest=fake_suggest(figs)) as srv:
        yield srv


def joints_doc(fig_joints, names, version, **extra):
    return {
        "format": "gbdb-labels",
        "version": 1,
        "joints": [
            {"name": n, "visibility": "visible", "x": float(x), "y": float(y)}
            for n, (x, y) in zip(names, fig_joints, strict=True)
        ],
        "expected_version": version,
        **extra,
    }


NAMES = (
    "head neck left_shoulder left_elbow left_wrist right_shoulder right_elbow right_wrist "
    "left_hip left_knee left_ankle right_hip right_knee right_ankle"
).split()


# -- the token -----------------------------------------------------------------------------------
def test_request_without_token_is_refused_and_with_it_succeeds(server):
    status, body = request_json(server, "GET", "/api/exemplars", token=False)
    assert status == 401 and "token" in body["error"]
    status, body = request_json(server, "GET", "/api/exemplars")
    assert status == 200 and body["total"] == 3 and body["labelled"] == 1
    status, _ = request_json(
        server, "GET", "/api/exemplars", token=False, headers={"X-Gbdb-Token": "x" * 43}
    )
    assert status == 401
    # Every route needs it, the page and its files included.
    for path in ["/", "/static/label.js", "/api/exemplars/1", "/api/exemplars/1/image"]:
        assert request(server, "GET", path, token=False)[0] == 401, path
        assert request(server, "GET", path)[0] == 200, path
    status, _ = request_json(
        server, "PUT", "/api/exemplars/1/labels", token=False, body={"expected_version": 1}
    )
    assert status == 401


def test_token_url_sets_a_cookie_that_then_works_alone(server):
    status, headers, _ = request(server, "GET", f"/?token={server.token}", token=False)
    assert status == 303 and headers["Location"] == "/"
    cookie = headers["Set-Cookie"]
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie
    pair = cookie.split(";")[0]
    status, headers, page = request(server, "GET", "/", token=False, headers={"Cookie": pair})
    assert status == 200 and b"gbdb label" in page
    assert headers["Content-Type"].startswith("text/html")
    status, _, _ = request(server, "GET", f"/?token={'y' * 43}", token=False)
    assert status == 401
    status, _, _ = request(server, "GET", "/", token=False, headers={"Cookie": "gbdb_token_1=nope"})
    assert status == 401


def test_static_files_and_their_types(server):
    for name, kind in [("label.js", "text/javascript"), ("label.css", "text/css")]:
        status, headers, body = request(server, "GET", f"/static/{name}")
        assert status == 200 and headers["Content-Type"].startswith(kind) and body
        assert headers["X-Content-Type-Options"] == "nosniff"
        assert "script-src 'self'" in headers["Content-Security-Policy"]


# -- origins -------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "headers",
    [
        {"Origin": "http://evil.example"},
        {"Origin": "null"},
        {"Sec-Fetch-Site": "cross-site"},
        {"Sec-Fetch-Site": "same-site"},
        {"Host": "evil.example"},
        {"Host": "rebound.example:1234"},
    ],
    ids=lambda h: next(iter(h.items()))[1],
)
def test_requests_from_other_origins_are_refused_even_with_the_token(server, headers):
    status, body = request_json(server, "GET", "/api/exemplars", headers=headers)
    assert status == 403, body
    status, body = request_json(
        server, "PUT", "/api/exemplars/1/labels", body={"joints": []}, headers=headers
    )
    assert status == 403


def test_the_page_own_origin_is_accepted(server):
    own = {"Origin": f"http://127.0.0.1:{server.port}", "Sec-Fetch-Site": "same-origin"}
    assert request_json(server, "GET", "/api/exemplars", headers=own)[0] == 200
    local = {"Host": f"localhost:{server.port}", "Origin": f"http://localhost:{server.port}"}
    assert request_json(server, "GET", "/api/exemplars", headers=local)[0] == 200


def test_a_form_post_of_another_type_is_refused(server):
    status, _, _ = request(
        server,
        "PUT",
        "/api/exemplars/1/labels",
        body=b"joints=1",
        headers={"Content-Type": "application/x-www-form-urlencoded"},
    )
    assert status == 415


# -- paths ---------------------------------------------------------------------------------------
def test_image_is_served_by_id_and_path_traversal_gets_404(server, lib_figs):
    lib, _ = lib_figs
    status, headers, body = request(server, "GET", "/api/exemplars/1/image")
    assert status == 200 and headers["Content-Type"] == "image/png"
    assert body == lib.get(1).image_file.read_bytes()
    for path in [
        "/api/exemplars/1/image/../../../catalog.sqlite",
        "/api/exemplars/../../../../etc/passwd",
        "/api/exemplars/1/%2e%2e%2f%2e%2e%2fcatalog.sqlite",
        "/api/exemplars/%2e%2e%2f1/image",
        "/api/exemplars/1%2f..%2f..%2fimage",
        "/static/../server.py",
        "/static/%2e%2e%2fserver.py",
        "/static/..%2f..%2fapi.py",
        "/static/%2e%2e/%2e%2e/store/library.py",
        "/../../../../etc/passwd",
        "/%2e%2e%2f%2e%2e%2fetc%2fpasswd",
        "/api/exemplars/01/image",
        "/api/exemplars/1.png/image",
        "/api/exemplars/-1/image",
    ]:
        status, _, body = request(server, "GET", path)
        assert status == 404, path
        assert b"root:" not in body and b"SQLite" not in body


def test_an_image_stored_in_another_format_is_served_as_png(lib_figs):
    import cv2

    from gbdb import imageio

    lib, figs = lib_figs
    ok, bmp = cv2.imencode(".bmp", figs[0].image[:, :, ::-1])
    assert ok
    info = pipeline.add_exemplar(lib, bmp.tobytes(), mask=figs[0].mask, sequence="bmp")
    assert info.image_file.suffix == ".img"
    with running(lib, ids=[info.id]) as srv:
        status, headers, body = request(srv, "GET", f"/api/exemplars/{info.id}/image")
    assert status == 200 and headers["Content-Type"] == "image/png"
    np.testing.assert_array_equal(imageio.decode_image(body), figs[0].image)


def test_exemplars_outside_the_run_are_not_reachable(lib_figs):
    lib, figs = lib_figs
    with running(lib, ids=[1, 3]) as srv:
        assert request_json(srv, "GET", "/api/exemplars")[1]["total"] == 2
        for path in ["/api/exemplars/2", "/api/exemplars/2/image", "/api/exemplars/9"]:
            assert request_json(srv, "GET", path)[0] == 404
        status, _ = request_json(
            srv, "PUT", "/api/exemplars/2/labels", body={"expected_version": 1}
        )
        assert status == 404


def test_wrong_method_is_405(server):
    assert request_json(server, "POST", "/api/exemplars/1", body={})[0] == 405


# -- reading -------------------------------------------------------------------------------------
def test_exemplar_has_template_labels_and_every_part_mask(server, lib_figs):
    lib, figs = lib_figs
    status, ex = request_json(server, "GET", "/api/exemplars/2")
    assert status == 200
    assert ex["id"] == 2 and ex["index"] == 1 and ex["count"] == 3
    assert "image" not in ex  # no server path in what the page gets
    assert ex["skeleton"]["joints"] == NAMES
    assert [j["name"] for j in ex["joints"]] == NAMES
    info = lib.get(2)
    want = pipeline.part_masks(lib, info)
    assert set(ex["part_masks"]) == set(want)
    for part, m in want.items():
        np.testing.assert_array_equal(rle.decode(ex["part_masks"][part], m.shape), m)


def test_default_masks_for_unsaved_joints(server, lib_figs):
    lib, figs = lib_figs
    joints = [
        {"name": n, "visibility": "visible", "x": float(x), "y": float(y)}
        for n, (x, y) in zip(NAMES, figs[0].joints, strict=True)
    ]
    status, body = request_json(
        server, "POST", "/api/exemplars/1/default-masks", body={"joints": joints}
    )
    assert status == 200
    info = lib.get(1)
    skel = lib.skeleton(info.template)
    xy, _ = joints_array([JointLabel(**j) for j in joints], skel)
    want = default_part_masks(skel, xy, lib.load_mask(info), info.bbox[3])
    assert set(body["part_masks"]) == set(want) and len(want) == 9
    for part, m in want.items():
        np.testing.assert_array_equal(rle.decode(body["part_masks"][part]), m)
    status, body = request_json(
        server,
        "POST",
        "/api/exemplars/1/default-masks",
        body={"joints": [{"name": "tail", "x": 1, "y": 1}]},
    )
    assert status == 400 and "tail" in body["error"]


# -- saving --------------------------------------------------------------------------------------
def test_save_updates_joints_and_masks_and_bumps_the_version(server, lib_figs):
    lib, figs = lib_figs
    torso = np.zeros((320, 240), bool)
    torso[100:150, 100:140] = True
    assert (lib.load_features(lib.get(1))[1] == -1).all()  # no joints yet, no parts
    doc = joints_doc(figs[0].joints, NAMES, 1, part_masks={"torso": rle.encode(torso)})
    status, ex = request_json(server, "PUT", "/api/exemplars/1/labels", body=doc)
    assert status == 200, ex
    assert ex["version"] == 2 and ex["edited_parts"] == ["torso"]
    info = lib.get(1)
    assert info.version == 2 and [j.name for j in info.joints] == NAMES
    # The sample points are labelled by part now (they had no part without joints).
    feats, point_parts = lib.load_features(info)
    assert (point_parts >= 0).mean() > 0.9
    torso_index = lib.skeleton(info.template).part_names.index("torso")
    rc = np.floor(feats.xy[:, ::-1]).astype(int)
    inside = torso[rc[:, 0].clip(0, 319), rc[:, 1].clip(0, 239)]
    assert inside.any() and (point_parts[inside] == torso_index).any()
    np.testing.assert_allclose([j.x for j in info.joints], figs[0].joints[:, 0])
    np.testing.assert_array_equal(pipeline.part_masks(lib, info)["torso"], torso)
    # A null mask resets the part to its default.
    doc = joints_doc(figs[0].joints, NAMES, 2, part_masks={"torso": None})
    status, ex = request_json(server, "PUT", "/api/exemplars/1/labels", body=doc)
    assert status == 200 and ex["edited_parts"] == [] and lib.get(1).edited_parts == []


def test_stale_save_gets_409_with_the_current_version_and_changes_nothing(
    server, lib_figs, tmp_path
):
    lib, figs = lib_figs
    first = joints_doc(figs[0].joints, NAMES, 1)
    assert request_json(server, "PUT", "/api/exemplars/1/labels", body=first)[0] == 200
    before = snapshot(tmp_path / "db")
    second = joints_doc(figs[0].joints[::-1], NAMES, 1)  # another page that started at version 1
    status, body = request_json(server, "PUT", "/api/exemplars/1/labels", body=second)
    assert status == 409 and body["current_version"] == 2
    assert "changed by someone else" in body["error"]
    assert snapshot(tmp_path / "db") == before
    # Overwriting means saving again from the version the 409 named.
    second["expected_version"] = body["current_version"]
    assert request_json(server, "PUT", "/api/exemplars/1/labels", body=second)[0] == 200
    assert lib.get(1).joints[0].x == pytest.approx(figs[0].joints[-1, 0])


@pytest.mark.parametrize(
    "change, message",
    [
        ({"joints": [{"name": "tail", "x": 1, "y": 1}]}, "unknown joint 'tail'"),
        ({"joints": [{"name": "head", "x": 500, "y": 1}]}, "outside the 240 x 320 image"),
        ({"joints": [{"name": "head", "visibility": "hidden", "x": 1, "y": 1}]}, "visibility"),
        ({"part_masks": {"torso": rle.encode(np.zeros((10, 10), bool))}}, "does not match"),
        ({"part_masks": {"wing": None}}, "no part 'wing'"),
        ({"expected_version": None}, "expected_version"),
        ({"format": "other"}, "format"),
    ],
    ids=[
        "unknown-joint",
        "outside",
        "visibility",
        "mask-size",
        "unknown-part",
        "no-version",
        "format",
    ],
)
def test_invalid_saves_are_refused_with_a_message_and_change_nothing(
    server, tmp_path, change, message
):
    before = snapshot(tmp_path / "db")
    doc = {"format": "gbdb-labels", "version": 1, "joints": [], "expected_version": 1, **change}
    status, body = request_json(server, "PUT", "/api/exemplars/1/labels", body=doc)
    assert status == 400, body
    assert message in body["error"] and "\n" not in body["error"]
    assert snapshot(tmp_path / "db") == before


def test_body_that_is_not_json_is_400(server):
    status, body = request_json(server, "PUT", "/api/exemplars/1/labels", body=b"{not json")
    assert status == 400 and "JSON" in body["error"]


# -- suggestions ---------------------------------------------------------------------------------
def test_suggestion_from_the_given_matcher(server, lib_figs):
    lib, figs = lib_figs
    status, body = request_json(server, "GET", "/api/exemplars/1/suggestion")
    assert status == 200
    s = body["suggestion"]
    assert s["exemplar"] == 2 and s["confidence"] == pytest.approx(0.72)
    assert set(s["joints"]) == set(NAMES)
    assert s["joints"]["head"]["x"] == pytest.approx(figs[0].joints[0, 0] + 4)


def test_suggestion_none_and_malformed_answers(lib_figs):
    lib, _ = lib_figs
    with running(lib, suggest=lambda library, i: None) as srv:
        assert request_json(srv, "GET", "/api/exemplars/1/suggestion") == (
            200,
            {"suggestion": None},
        )
    with running(lib, suggest=lambda library, i: {"joints": {}}) as srv:
        status, body = request_json(srv, "GET", "/api/exemplars/1/suggestion")
        assert status == 400 and "malformed" in body["error"]


def test_suggestion_from_the_real_matcher(tmp_path):
    lib, _ = make_library(tmp_path / "db", n=3, labelled=(1, 2))
    try:
        with running(lib) as srv:
            status, body = request_json(srv, "GET", "/api/exemplars/1/suggestion")
        assert status == 200, body
        s = body["suggestion"]
        assert s is not None, "the walkers 2 and 3 are labelled: one of them should match"
        assert s["exemplar"] in (2, 3) and 0 <= s["confidence"] <= 1
        assert s["joints"] and set(s["joints"]) <= set(NAMES)
        for j in s["joints"].values():
            assert 0 <= j["x"] <= 240 and 0 <= j["y"] <= 320
    finally:
        lib.db.dispose()


# -- shutdown ------------------------------------------------------------------------------------
def test_stopping_waits_for_a_save_under_way(lib_figs, monkeypatch):
    lib, figs = lib_figs
    started = threading.Event()
    original = lib.set_labels

    def slow_set_labels(*a, **kw):
        started.set()
        time.sleep(0.4)  # the server is told to stop in the middle of this save
        return original(*a, **kw)

    monkeypatch.setattr(lib, "set_labels", slow_set_labels)
    answers = []
    with running(lib) as srv:
        client = threading.Thread(
            target=lambda: answers.append(
                request_json(
                    srv, "PUT", "/api/exemplars/1/labels", body=joints_doc(figs[0].joints, NAMES, 1)
                )
            )
        )
        client.start()
        assert started.wait(5)
    # running() has shut the server down and joined its threads: the save is complete.
    client.join(5)
    assert answers and answers[0][0] == 200
    assert lib.get(1).version == 2 and len(lib.get(1).joints) == 14


# -- malformed bodies ----------------------------------------------------------------------------
BOMB = {"torso": {"size": [100_000, 100_000], "counts": [10_000_000_000]}}


@pytest.mark.parametrize(
    "path, body",
    [
        ("/api/exemplars/1/labels", b"[1, 2]"),
        ("/api/exemplars/1/labels", b'"labels"'),
        ("/api/exemplars/1/labels", b"null"),
        ("/api/exemplars/1/labels", b"\xff\xfe{}"),
        ("/api/exemplars/1/labels", b"[" * 100_000),
        ("/api/exemplars/1/labels", {"expected_version": "1"}),
        ("/api/exemplars/1/labels", {"expected_version": 1, "version": "one"}),
        ("/api/exemplars/1/labels", {"expected_version": 1, "template": 7}),
        ("/api/exemplars/1/labels", {"expected_version": 1, "template": "no-such-template"}),
        ("/api/exemplars/1/labels", {"expected_version": 1, "joints": "head"}),
        ("/api/exemplars/1/labels", {"expected_version": 1, "joints": [3]}),
        ("/api/exemplars/1/labels", {"expected_version": 1, "joints": {"head": 3}}),
        (
            "/api/exemplars/1/labels",
            {"expected_version": 1, "joints": [{"name": "head", "x": 1e400, "y": 1}]},
        ),
        ("/api/exemplars/1/labels", {"expected_version": 1, "part_masks": [1]}),
        ("/api/exemplars/1/labels", {"expected_version": 1, "part_masks": {"torso": "x"}}),
        ("/api/exemplars/1/labels", {"expected_version": 1, "part_masks": BOMB}),
        (
            "/api/exemplars/1/labels",
            {"expected_version": 1, "part_masks": {"torso": {"size": [320, 240], "counts": [-1]}}},
        ),
        (
            "/api/exemplars/1/labels",
            {"expected_version": 1, "part_masks": {"torso": {"size": [320, 240], "counts": "~~"}}},
        ),
        ("/api/exemplars/1/default-masks", b"[]"),
        ("/api/exemplars/1/default-masks", {"joints": "head"}),
        ("/api/exemplars/1/default-masks", {"joints": [{"name": "tail", "x": 1, "y": 1}]}),
        ("/api/exemplars/1/default-masks", {"joints": [{"name": "head", "x": [], "y": 1}]}),
    ],
)
def test_every_malformed_body_is_400_and_changes_nothing(server, tmp_path, path, body):
    before = snapshot(tmp_path / "db")
    method = "PUT" if path.endswith("labels") else "POST"
    start = time.perf_counter()
    status, answer = request_json(server, method, path, body=body)
    assert status == 400, answer
    assert answer["error"] and "\n" not in answer["error"]
    assert time.perf_counter() - start < 5
    assert snapshot(tmp_path / "db") == before


def test_any_json_body_gets_an_answer_never_a_500(lib_figs, tmp_path):
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    jsonish = st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
        lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner),
        max_leaves=12,
    )
    field = st.sampled_from(
        ["expected_version", "version", "format", "template", "joints", "part_masks"]
    )
    bodies = st.dictionaries(field, jsonish) | jsonish
    lib, _ = lib_figs
    statuses = set()
    with running(lib) as srv:

        @settings(
            max_examples=60,
            derandomize=True,
            deadline=None,
            database=None,
            suppress_health_check=[HealthCheck.too_slow],
        )
        @given(body=bodies, route=st.sampled_from(["labels", "default-masks"]))
        def send(body, route):
            method = "PUT" if route == "labels" else "POST"
            raw = json.dumps(body).encode()  # sent as bytes: null is a body too
            status, answer = request_json(srv, method, f"/api/exemplars/1/{route}", body=raw)
            assert status in (200, 400, 409), answer
            statuses.add(status)

        send()
    assert 400 in statuses


# -- idle connections and stopping ---------------------------------------------------------------
def _wait_for(condition, seconds: float) -> bool:
    """Poll ``condition`` every 10 ms for at most ``seconds``."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.01)
    return condition()


def _open_idle(port: int, n: int) -> list:
    import socket

    socks = []
    for _ in range(n):
        s = socket.create_connection(("127.0.0.1", port), timeout=3)
        socks.append(s)
    return socks


def test_stopping_drops_idle_connections_at_once(lib_figs):
    from gbdb.label.api import LabelSession
    from gbdb.label.server import LabelServer, serve_in_thread, stop

    lib, _ = lib_figs
    baseline = threading.active_count()
    server = LabelServer(LabelSession(lib, [1, 2, 3]), idle_timeout=60)
    thread = serve_in_thread(server)
    socks = _open_idle(server.port, 30)
    try:
        socks[0].sendall(b"PUT /api/exemplars/1/labels HTTP/1.0\r\n")  # one half a request
        assert _wait_for(lambda: threading.active_count() >= baseline + 31, 5)
        start = time.perf_counter()
        stop(server, thread)
        assert time.perf_counter() - start < 1.0
        assert _wait_for(lambda: threading.active_count() <= baseline, 1.0)
        for s in socks[:3]:
            assert s.recv(1) == b"", "the server closed its end"
    finally:
        for s in socks:
            s.close()


def test_an_idle_connection_is_closed_after_the_timeout(lib_figs):
    lib, _ = lib_figs
    with running(lib, idle_timeout=0.3) as srv:
        [sock] = _open_idle(srv.port, 1)
        try:
            start = time.perf_counter()
            assert sock.recv(1) == b""
            assert 0.2 < time.perf_counter() - start < 3
        finally:
            sock.close()
        assert request_json(srv, "GET", "/api/exemplars")[0] == 200  # still serving


def test_a_request_trickling_in_is_dropped_at_the_deadline(lib_figs):
    lib, _ = lib_figs
    with running(lib, idle_timeout=2, request_deadline=0.5) as srv:
        [sock] = _open_idle(srv.port, 1)
        try:
            head = (
                f"PUT /api/exemplars/1/labels HTTP/1.0\r\nHost: 127.0.0.1:{srv.port}\r\n"
                f"X-Gbdb-Token: {srv.token}\r\nContent-Type: application/json\r\n"
                "Content-Length: 100000\r\n\r\n"
            )
            sock.sendall(head.encode())
            start = time.perf_counter()
            dropped = False
            for _ in range(40):  # a byte every 0.05 s: never idle, never complete
                readable, _, _ = select.select([sock], [], [], 0.05)
                try:
                    if readable and not sock.recv(1):
                        dropped = True
                        break
                    sock.sendall(b" ")
                except OSError:
                    dropped = True
                    break
            assert dropped and time.perf_counter() - start < 1.8
        finally:
            sock.close()
    assert lib.get(1).version == 1


def test_a_save_still_arriving_when_the_server_stops_is_not_committed(lib_figs, tmp_path):
    from gbdb.label.api import LabelSession
    from gbdb.label.server import LabelServer, serve_in_thread, stop

    lib, figs = lib_figs
    before = snapshot(tmp_path / "db")
    server = LabelServer(LabelSession(lib, [1, 2, 3]))
    thread = serve_in_thread(server)
    [sock] = _open_idle(server.port, 1)
    try:
        body = json.dumps(joints_doc(figs[0].joints, NAMES, 1)).encode()
        head = (
            f"PUT /api/exemplars/1/labels HTTP/1.0\r\nHost: 127.0.0.1:{server.port}\r\n"
            f"X-Gbdb-Token: {server.token}\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(body)}\r\n\r\n"
        )
        sock.sendall(head.encode() + body[: len(body) // 2])
        time.sleep(0.2)  # the server is now reading the body
        start = time.perf_counter()
        stop(server, thread)
        assert time.perf_counter() - start < 1.0
    finally:
        sock.close()
    assert snapshot(tmp_path / "db") == before


def test_a_suggestion_being_computed_does_not_hold_the_stop(lib_figs):
    lib, figs = lib_figs
    computing, release = threading.Event(), threading.Event()
    suggest = fake_suggest(figs)

    def slow_suggest(library, exemplar_id):
        computing.set()
        release.wait(10)  # the matcher at work, for longer than stopping may take
        return suggest(library, exemplar_id)

    asked = []
    client = None
    try:
        with running(lib, suggest=slow_suggest) as srv:

            def ask():
                try:
                    asked.append(request_json(srv, "GET", "/api/exemplars/1/suggestion"))
                except OSError as exc:  # dropped by the stop: the expected outcome
                    asked.append(exc)

            client = threading.Thread(target=ask)
            client.start()
            assert computing.wait(5)
            start = time.perf_counter()
        assert time.perf_counter() - start < 1.0
    finally:
        release.set()
        if client is not None:
            client.join(5)
    assert asked and isinstance(asked[0], OSError)


def test_a_save_not_yet_started_when_the_server_stops_is_refused(lib_figs, tmp_path, monkeypatch):
    # The body has arrived and is being checked when the stop comes: the save must then not
    # start, since stopping waits only for saves already under way.
    from gbdb.label.api import LabelSession
    from gbdb.label.server import LabelServer, serve_in_thread, stop

    lib, figs = lib_figs
    before = snapshot(tmp_path / "db")
    session = LabelSession(lib, [1, 2, 3])
    checking, go_on = threading.Event(), threading.Event()
    original = session.parse_save

    def slow_parse(*a):
        checking.set()
        go_on.wait(5)
        return original(*a)

    monkeypatch.setattr(session, "parse_save", slow_parse)
    server = LabelServer(session)
    thread = serve_in_thread(server)
    answers = []

    def save():
        try:
            answers.append(
                request_json(
                    server,
                    "PUT",
                    "/api/exemplars/1/labels",
                    body=joints_doc(figs[0].joints, NAMES, 1),
                )
            )
        except OSError as exc:  # dropped by the stop
            answers.append(exc)

    client = threading.Thread(target=save)
    client.start()
    try:
        assert checking.wait(5)
        stopper = threading.Thread(target=stop, args=(server, thread))
        start = time.perf_counter()
        stopper.start()
        time.sleep(0.1)  # the stop has begun and dropped the connection
        go_on.set()
        stopper.join(5)
        assert not stopper.is_alive() and time.perf_counter() - start < 1.0
    finally:
        go_on.set()
        client.join(5)
    assert answers and isinstance(answers[0], OSError)
    assert snapshot(tmp_path / "db") == before
