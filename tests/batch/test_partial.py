"""A batch keeps each finished query in OUT.partial.jsonl and ``--resume`` goes on from it
(here with the local pool; tests/batch/test_cluster_processes.py does it on a cluster)."""

from __future__ import annotations

import json

import pytest
from batch_support import FAST, assert_same, write_queries
from conftest import run_cli as run

import gbdb.batch.driver
from gbdb.demo import build_demo_database

REAL_MATCH_QUERY = gbdb.batch.driver.match_query


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("partial")
    lib, _, _ = build_demo_database(root / "db", n=6)
    lib.db.dispose()
    queries = write_queries(root / "q", 4)
    args = ["match", "--coco", queries, "--db", root / "db", "--workers", "1", *FAST]
    whole = root / "whole.json"
    code, _, err = run_cli_quiet(args + ["--results", whole])
    assert code == 0, err
    return root, args, json.loads(whole.read_text())


def run_cli_quiet(args):
    from gbdb.cli.app import main

    return main([str(a) for a in args]), "", ""


def counting(monkeypatch, stop_after: int | None = None) -> list:
    """Count the queries matched; with ``stop_after``, ctrl-c after so many."""
    calls = []
    real = REAL_MATCH_QUERY

    def wrapper(*args, **kw):
        if stop_after is not None and len(calls) == stop_after:
            raise KeyboardInterrupt
        calls.append(args[3])
        return real(*args, **kw)

    monkeypatch.setattr(gbdb.batch.driver, "match_query", wrapper)
    return calls


def test_an_interrupted_batch_resumes_with_only_the_rest(capsys, setup, tmp_path, monkeypatch):
    root, args, whole = setup
    out = tmp_path / "out.json"
    partial = tmp_path / "out.json.partial.jsonl"
    counting(monkeypatch, stop_after=2)
    code, _, err = run(capsys, *args, "--results", out)
    assert code == 130, err
    assert not out.exists()
    lines = partial.read_text().splitlines()
    assert len(lines) == 3 and [json.loads(x)["index"] for x in lines[1:]] == [0, 1]
    calls = counting(monkeypatch)
    code, _, err = run(capsys, *args, "--results", out, "--resume")
    assert code == 0, err
    assert calls == [2, 3]
    assert_same(json.loads(out.read_text()), whole)
    assert not partial.exists()


def test_a_line_cut_short_is_matched_again(capsys, setup, tmp_path, monkeypatch):
    root, args, whole = setup
    out = tmp_path / "out.json"
    partial = tmp_path / "out.json.partial.jsonl"
    counting(monkeypatch, stop_after=3)
    assert run(capsys, *args, "--results", out)[0] == 130
    lines = partial.read_text().splitlines()
    partial.write_text("\n".join(lines[:3]) + "\n" + lines[3][: len(lines[3]) // 2])
    calls = counting(monkeypatch)
    code, _, err = run(capsys, *args, "--results", out, "--resume")
    assert code == 0, err
    assert calls == [2, 3]
    assert_same(json.loads(out.read_text()), whole)


def test_without_resume_a_batch_starts_afresh(capsys, setup, tmp_path, monkeypatch):
    root, args, whole = setup
    out = tmp_path / "out.json"
    counting(monkeypatch, stop_after=1)
    assert run(capsys, *args, "--results", out)[0] == 130
    calls = counting(monkeypatch)
    assert run(capsys, *args, "--results", out)[0] == 0
    assert calls == [0, 1, 2, 3]


def test_the_partial_file_of_another_batch_is_refused(capsys, setup, tmp_path, monkeypatch):
    root, args, _ = setup
    out = tmp_path / "out.json"
    partial = tmp_path / "out.json.partial.jsonl"
    counting(monkeypatch, stop_after=2)
    assert run(capsys, *args, "--results", out)[0] == 130
    held = partial.read_bytes()
    calls = counting(monkeypatch)
    code, _, err = run(capsys, *args, "--results", out, "--resume", "--seed", "1")
    assert code == 1 and err.count("\n") == 1 and "is of another batch" in err
    assert calls == [] and partial.read_bytes() == held and not out.exists()


@pytest.mark.parametrize("flag", [["--resume"], ["--scheduler", "tcp://127.0.0.1:8786"]])
def test_resume_and_scheduler_belong_to_a_batch(capsys, setup, flag):
    root, _, _ = setup
    code, _, err = run(capsys, "match", root / "q" / "q0.png", "--db", root / "db", *flag)
    assert code == 2 and "--results" in err
