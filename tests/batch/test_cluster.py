"""Batches on a Dask ``LocalCluster`` of two worker processes give what the local pool gives:
batch match (people found in a photo alone among the queries), evaluation, and a COCO import
into PostgreSQL; the scheduler's address and the catalog are checked before anything runs."""

from __future__ import annotations

import json
import logging
import subprocess
import sys

import pytest
from batch_support import FAST, assert_same, write_people, write_queries
from conftest import REPO, skip_or_fail, snapshot
from conftest import run_cli as run

from gbdb.batch.cluster import is_local_scheduler, scheduler_host
from gbdb.demo import build_demo_database


def test_the_command_line_does_not_import_dask():
    code = "import sys, gbdb.cli.app; print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO
    )
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize(
    "address, host, local",
    [
        ("tcp://127.0.0.1:8786", "127.0.0.1", True),
        ("127.0.0.2:8786", "127.0.0.2", True),
        ("localhost:8786", "localhost", True),
        ("tcp://[::1]:8786", "::1", True),
        ("inproc://10.0.0.5/1234/1", "10.0.0.5", True),
        ("tcp://10.0.0.5:8786", "10.0.0.5", False),
        ("tls://head.example.org:8786", "head.example.org", False),
        ("tcp://[2001:db8::1]:8786", "2001:db8::1", False),
    ],
)
def test_which_schedulers_are_on_this_machine(address, host, local):
    assert not check_address_refuses(address)
    assert scheduler_host(address)[1] == host
    assert is_local_scheduler(address) is local


def needs_dask():
    """The distributed package, or a skip (a failure under GBDB_STRICT=1)."""
    try:
        import distributed
    except ImportError:
        skip_or_fail("Dask's distributed is not installed (pip install '.[cluster]')")
    return distributed


@pytest.fixture(scope="module")
def lib_root(tmp_path_factory):
    """24 labelled walkers (enough for the person detector) in a SQLite catalog."""
    root = tmp_path_factory.mktemp("cluster")
    lib, _, _ = build_demo_database(root / "db", n=24)
    lib.db.dispose()
    return root


@pytest.fixture(scope="module")
def cluster():
    """Two worker processes of one thread each on loopback."""
    distributed = needs_dask()
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",
        silence_logs=logging.ERROR,
    ) as c:
        yield c


@pytest.mark.parametrize("where", ["env", "option"])
def test_a_remote_scheduler_with_sqlite_is_one_line_and_changes_nothing(
    capsys, lib_root, tmp_path, monkeypatch, where
):
    queries = write_queries(tmp_path / "q", 1)
    before = snapshot(lib_root / "db")
    remote = "tcp://10.255.0.1:8786"
    args = ["match", "--coco", queries, "--results", tmp_path / "out.json", "--db", lib_root / "db"]
    if where == "env":
        monkeypatch.setenv("GBDB_SCHEDULER", remote)
    else:
        args += ["--scheduler", remote]
    code, out, err = run(capsys, *args)
    assert code == 1
    assert err.count("\n") == 1 and "SQLite catalog" in err and remote in err
    assert not (tmp_path / "out.json").exists()
    assert not (tmp_path / "out.json.partial.jsonl").exists()
    assert snapshot(lib_root / "db") == before
    code, _, err = run(capsys, "eval", "--db", lib_root / "db", "--scheduler", remote)
    assert code == 1 and "SQLite catalog" in err
    code, _, err = run(
        capsys, "import", "coco", queries, "--db", lib_root / "db", "--scheduler", remote
    )
    assert code == 1 and "SQLite catalog" in err
    assert snapshot(lib_root / "db") == before


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:notaport", "udp://head:8786", "tcp://:1"])
def test_a_malformed_address_is_one_line(capsys, lib_root, tmp_path, address):
    queries = write_queries(tmp_path / "q", 1)
    code, _, err = run(
        capsys, "match", "--coco", queries, "--results", tmp_path / "o.json",
        "--db", lib_root / "db", "--scheduler", address,
    )  # fmt: skip
    assert code == 1 and err.count("\n") == 1 and "is not a scheduler address" in err
    assert check_address_refuses(address)


def check_address_refuses(address: str) -> bool:
    from gbdb.batch.cluster import check_address
    from gbdb.errors import InputError

    try:
        check_address(address)
    except InputError:
        return True
    return False


def test_an_unreachable_scheduler_is_one_line(capsys, lib_root, tmp_path, monkeypatch):
    monkeypatch.setattr("gbdb.batch.cluster.CONNECT_TIMEOUT", 2)
    queries = write_queries(tmp_path / "q", 1)
    code, _, err = run(
        capsys, "match", "--coco", queries, "--results", tmp_path / "o.json",
        "--db", lib_root / "db", "--scheduler", "tcp://127.0.0.1:9",
    )  # fmt: skip
    assert code == 1 and err.startswith("gbdb: error: cannot reach the Dask scheduler")
    assert err.count("\n") == 1


@pytest.mark.slow  # 15-60 s: two batches, one with a photo whose detector may need learning
def test_batch_match_on_the_cluster_is_the_local_pools(capsys, lib_root, cluster, tmp_path):
    queries = write_queries(tmp_path / "q", 3, photo=True)
    db = ["--db", lib_root / "db", *FAST]
    local, remote = tmp_path / "local.json", tmp_path / "remote.json"
    code, out, err = run(
        capsys, "match", "--coco", queries, "--results", local, "--workers", "2", *db
    )
    assert code == 0, err
    code, out, err = run(
        capsys, "match", "--coco", queries, "--results", remote,
        "--scheduler", cluster.scheduler_address, *db,
    )  # fmt: skip
    assert code == 0, err
    assert "wrote 5 keypoint results for 4 queries" in out
    got, want = json.loads(remote.read_text()), json.loads(local.read_text())
    # In the input's order: the three masked walkers, then the two people of the photo.
    assert [e["image_id"] for e in got] == [10, 11, 12, 1, 1]
    assert_same(got, want)
    assert not (tmp_path / "remote.json.partial.jsonl").exists()


def test_one_worker_in_this_process_gives_the_same(capsys, lib_root, tmp_path):
    distributed = needs_dask()
    queries = write_queries(tmp_path / "q", 3)
    db = ["--db", lib_root / "db", *FAST]
    local, remote = tmp_path / "local.json", tmp_path / "remote.json"
    assert (
        run(capsys, "match", "--coco", queries, "--results", local, "--workers", "2", *db)[0] == 0
    )
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=":0"
    ) as c:
        assert c.scheduler_address.startswith("inproc://")
        code, _, err = run(
            capsys, "match", "--coco", queries, "--results", remote,
            "--scheduler", c.scheduler_address, *db,
        )  # fmt: skip
    assert code == 0, err
    assert_same(json.loads(remote.read_text()), json.loads(local.read_text()))


def test_eval_on_the_cluster_is_the_local_pools(capsys, lib_root, cluster):
    # Queries of one sequence, two exemplar draws: every part of the plan travels.
    args = ["eval", "--db", lib_root / "db", "--json", "--max-queries", "3", "--draws", "2"]
    args += ["--per-sequence", "4", "--sequence", "walker-0"]
    code, out, err = run(capsys, *args, "--workers", "2", *FAST)
    assert code == 0, err
    want = json.loads(out)
    code, out, err = run(capsys, *args, "--scheduler", cluster.scheduler_address, *FAST)
    assert code == 0, err
    got = json.loads(out)
    for doc in (got, want):
        doc.pop("seconds")
        for q in doc["per_query"]:
            q.pop("seconds")
    assert len(got["per_query"]) == 6 and len(got["draws"]) == 2
    assert all(q["best_exemplar"] is not None for q in got["per_query"])
    assert_same(got, want)


def catalog_of(db_root, lib) -> dict:
    """An imported database by what it holds, not by its ids, uids or times: each exemplar
    (by its source, the COCO file and annotation) with its content hashes, labels, catalog
    fields and descriptors."""
    import hashlib

    import numpy as np

    out = {}
    for info in lib.list():
        feats, parts, shape = lib.load_ready(info)
        digest = hashlib.sha256()
        for array in (feats.xy, feats.descriptors, parts):
            digest.update(np.ascontiguousarray(array).tobytes())
        out[info.source] = {
            "image": info.image_sha256,
            "mask": hashlib.sha256(info.mask_file.read_bytes()).hexdigest(),
            "bbox": info.bbox,
            "estimated": info.mask_estimated,
            "joints": [(j.name, j.visibility, j.x, j.y) for j in info.joints],
            "fields": (info.template, info.sequence, info.external_id, info.original_name),
            "extra": json.dumps(info.extra, sort_keys=True),
            "descriptors": digest.hexdigest(),
            "shape": None if shape is None else shape.box,
        }
    images = sorted(p.name for p in (db_root / "images").rglob("*") if p.is_file())
    return {"exemplars": out, "image files": images}


def test_import_into_postgresql_on_the_cluster_is_the_local_import(
    tmp_path, cluster, postgres_server
):
    """50 labelled people with masks, 2 given by a box alone (prepared here, in order: GrabCut
    uses the prior of the exemplars stored before them), one refused and one already there."""
    from distributed import Client

    from gbdb.batch.driver import prepare_runner
    from gbdb.formats.coco import import_coco
    from gbdb.pipeline import check
    from gbdb.store.database import init_database
    from gbdb.store.library import Library

    people = write_people(tmp_path / "people", 50, extras=True)
    got = {}
    for name in ("local", "cluster"):
        url = postgres_server.new_database(f"gbdb_cluster_import_{name}_{tmp_path.name[-8:]}")
        lib = Library(init_database(tmp_path / name, url))
        try:
            if name == "local":
                report = import_coco(lib, people)
            else:
                with Client(cluster.scheduler_address, set_as_default=False) as client:
                    prepare = prepare_runner(client, str(lib.db.root), lib.db.url, lib.params)
                    report = import_coco(lib, people, prepare_many=prepare)
            assert len(report.added) == 52
            assert sum(i.mask_estimated for i in report.added) == 2
            assert len(report.refused) == 1 and "missing.png" in report.refused[0][1]
            assert len(report.existing) == 1
            assert [i.source for i in report.added] == [f"people.json#{a}" for a in (
                [1000 + k for k in range(50)] + [2003, 2007]
            )]  # fmt: skip
            assert check(lib).ok
            got[name] = catalog_of(tmp_path / name, lib)
        finally:
            lib.db.dispose()
    assert len(got["cluster"]["exemplars"]) == 52
    assert got["cluster"] == got["local"]
