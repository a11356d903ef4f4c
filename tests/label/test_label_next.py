"""``gbdb label --next N``: the unlabelled exemplars whose estimated poses are least confident,
least first, offered by the page in that order."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import run_cli as run
from label_support import copy_library
from test_label_cli import http, start

from gbdb import imageio, pipeline, synth
from gbdb.demo import figure_labels


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    """Five labelled walkers; unlabelled: a sixth walker, the same walker's image turned upside
    down (no labelled pose is like it), and a copy of a labelled one shifted by a pixel."""
    from gbdb.store.database import init_database
    from gbdb.store.library import Library

    root = tmp_path_factory.mktemp("label-next") / "db"
    figures = synth.make_walkers(6, rng=11)
    lib = Library(init_database(root))
    for fig in figures[:5]:
        pipeline.add_exemplar(
            lib, imageio.encode_png(fig.image), mask=fig.mask, joints=figure_labels(fig)
        )
    odd = figures[5]
    ids = {}
    ids["walker"] = pipeline.add_exemplar(lib, imageio.encode_png(odd.image), mask=odd.mask).id
    flipped = np.ascontiguousarray(odd.image[::-1]), np.ascontiguousarray(odd.mask[::-1])
    ids["upside_down"] = pipeline.add_exemplar(
        lib, imageio.encode_png(flipped[0]), mask=flipped[1]
    ).id
    near = np.roll(figures[0].image, 1, axis=1), np.roll(figures[0].mask, 1, axis=1)
    ids["near_copy"] = pipeline.add_exemplar(lib, imageio.encode_png(near[0]), mask=near[1]).id
    lib.db.dispose()
    return root, ids


@pytest.fixture
def db(template, tmp_path):
    root, _ = template
    copy_library(root, tmp_path / "db").db.dispose()
    return tmp_path / "db"


def test_the_least_confident_come_first(template, tmp_path):
    root, ids = template
    lib = copy_library(root, tmp_path / "db")
    try:
        unlabelled = [i.id for i in lib.list() if not i.labelled]
        found = pipeline.least_confident(lib, unlabelled, 3)
    finally:
        lib.db.dispose()
    order = [eid for eid, _, _ in found]
    confidences = [c for _, c, _ in found]
    assert sorted(order) == sorted(ids.values())
    assert confidences == sorted(confidences)
    # A pose unlike every labelled one is the least sure; a near copy of one the most.
    assert order[0] == ids["upside_down"] and order[-1] == ids["near_copy"]
    assert all(got is not None and got["joints"] for _, _, got in found)


def test_label_next_prints_and_serves_them_in_that_order(db, template):
    _, ids = template
    proc, url = start(db, "--next", "2")
    try:
        status, body = http(url)
        assert status == 200
        listed = [e["id"] for e in json.loads(body)["exemplars"]]
        assert len(listed) == 2 and listed[0] == ids["upside_down"]
        assert ids["near_copy"] not in listed
        # The suggestion made to choose them is offered at once.
        status, body = http(url, path=f"/api/exemplars/{listed[0]}/suggestion")
        assert status == 200 and json.loads(body)["suggestion"]["joints"]
    finally:
        proc.terminate()
        out, err = proc.communicate(timeout=30)
    head = "".join(proc.head)
    assert "the 2 least confident of 3 unlabelled exemplars" in head, err
    assert head.index(f"  {ids['upside_down']:>6}  confidence") < head.index("labelling 2")


def test_label_next_usage_errors(capsys, db):
    assert run(capsys, "label", "--db", db, "--next", "0", "--no-browser")[0] == 2
    code = run(capsys, "label", "1", "--db", db, "--next", "1", "--joint", "head=1,2")[0]
    assert code == 2
