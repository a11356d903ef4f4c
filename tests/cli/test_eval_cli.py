"""``gbdb eval``: the protocol's table, its JSON, and how it was scored."""

from __future__ import annotations

import json

import pytest
from conftest import run_cli as run

from gbdb.demo import build_demo_database

FAST = ["--workers", "1", "--refine", "none", "--top-k", "3", "--max-queries", "2"]


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    # Six walkers in two sequences: each query draws from the other sequence only.
    lib, _, _ = build_demo_database(tmp_path_factory.mktemp("eval-cli") / "db", n=6)
    lib.db.dispose()
    return lib.db.root


def test_eval_prints_exemplar_count_and_the_table(capsys, db):
    code, out, err = run(
        capsys, "eval", "--db", db, "--per-sequence", "2", "--sequences", "1", *FAST
    )
    assert code == 0, err
    assert "queries: 2" in out
    assert "exemplars per query, as drawn: mean 2.0" in out
    for group in ("head", "wrist", "ankle", "mean"):
        assert any(line.startswith(group) for line in out.splitlines()), group
    assert "PCK.05" in out and "95% CI" in out and "PCK.2T" in out and "strict" in out
    # default14 names true sides: no side-swap scoring unless asked.
    assert "side-swap" not in out


def test_eval_json_and_side_swap_on_request(capsys, db):
    code, out, err = run(capsys, "eval", "--db", db, "--all", "--side-swap", "--json", *FAST)
    assert code == 0, err
    report = json.loads(out)
    assert report["queries"] == 2 and report["side_swap"] is True
    # --all: every image of the other sequence (3 of the 6) is an exemplar.
    assert report["mean_exemplars"] == 3.0
    rows = {r["group"]: r for r in report["table"]}
    assert rows["mean"]["n"] == 2 * 14 and rows["mean"]["mean"] >= 0
    # Each query's joint confidences, and their rank correlation with the errors over all.
    assert all(len(q["confidence"]) == 14 for q in report["per_query"])
    rho = report["confidence_spearman"]
    assert rho is None or (-1 <= rho["rho"] <= 1 and rho["joints"] == 2 * 14)
    code, out, _ = run(capsys, "eval", "--db", db, "--all", "--side-swap", *FAST)
    assert "side-swap scoring" in out
    assert (rho is None) == ("joint confidence against error" not in out)


def test_the_confidence_correlation_is_spearmans_over_the_scored_joints():
    import numpy as np

    from gbdb.evaluate import EvalConfig, EvalReport, QueryOutcome

    def outcome(qid, errors, confidence):
        return QueryOutcome(
            query_id=qid,
            exemplar_ids=[1],
            best_exemplar=1,
            errors=np.array(errors, float),
            confidence=np.array(confidence, float),
            height=100.0,
            swapped=False,
            seconds=0.0,
        )

    report = EvalReport(
        joints=["a", "b", "c"],
        outcomes=[
            outcome(1, [1, 2, np.nan], [0.9, 0.8, 0.99]),
            outcome(2, [3, 4, 5], [0.7, 0.2, 0.1]),
        ],
        config=EvalConfig(),
    )
    # The unscored joint is left out; the other five fall in confidence as the error grows.
    assert report.confidence_spearman() == pytest.approx((-1.0, 5))
    report.outcomes[1].confidence[:] = [0.95, 0.2, 0.1]  # one rank pair out of order
    rho, n = report.confidence_spearman()
    assert n == 5 and -1 < rho < -0.5
    flat = EvalReport(
        joints=["a"], outcomes=[outcome(1, [1], [0.5]), outcome(2, [2], [0.5])], config=EvalConfig()
    )
    assert flat.confidence_spearman() is None  # too few joints, and no spread


def test_eval_queries_of_named_sequences(capsys, db):
    code, out, err = run(capsys, "eval", "--db", db, "--sequence", "walker-1", "--json", *FAST)
    assert code == 0, err
    report = json.loads(out)
    assert report["queries"] == 2
    # The queries are walker-1's; their exemplars the other sequence's.
    assert all(q["query"] % 2 == 0 for q in report["per_query"])
    code, _, err = run(capsys, "eval", "--db", db, "--sequence", "nowhere", *FAST)
    assert code == 1 and "nowhere" in err
    # The old name is gone rather than kept beside the shared one.
    assert run(capsys, "eval", "--db", db, "--queries", "walker-1", *FAST)[0] == 2


def test_eval_queries_of_a_sequence_range_and_strict_and_torso_scores(capsys, db):
    code, out, err = run(
        capsys,
        "eval",
        "--db",
        db,
        "--sequence",
        "walker-0..walker-1",
        "--side-swap",
        "--json",
        *FAST,
    )
    assert code == 0, err
    report = json.loads(out)
    assert report["queries"] == 2
    rows = {r["group"]: r for r in report["table"]}
    # Strict scoring never beats the better of the two side assignments.
    assert rows["mean"]["strict"] >= rows["mean"]["mean"] - 1e-9
    assert 0.0 <= rows["mean"]["pck_torso"] <= 1.0
    for q in report["per_query"]:
        assert q["torso"] > 0
        pairs = [
            (e, s) for e, s in zip(q["errors"], q["strict_errors"], strict=True) if e is not None
        ]
        assert pairs and sum(e for e, _ in pairs) <= sum(s for _, s in pairs) + 1e-6
    code, _, err = run(capsys, "eval", "--db", db, "--sequence", "walker-0..walker-7", *FAST)
    assert code == 1 and "no sequence 'walker-7'" in err


def test_eval_against_a_smaller_library(capsys, db):
    code, out, err = run(
        capsys, "eval", "--db", db, "--all", "--sequence", "walker-1",
        "--exemplar-sequence", "walker-0", "--json", *FAST,
    )  # fmt: skip
    assert code == 0, err
    report = json.loads(out)
    assert report["mean_exemplars"] == 3.0  # walker-0's three, as with --all alone
    code, out, err = run(
        capsys, "eval", "--db", db, "--all", "--exemplar-sequence", "walker-0", "--json", *FAST
    )
    # walker-0's own queries have no exemplar left in the library: scored as unanswered.
    per_query = json.loads(out)["per_query"]
    assert {q["exemplars"] for q in per_query} <= {0, 3} and 0 in {
        q["exemplars"] for q in per_query
    }
    code, _, err = run(capsys, "eval", "--db", db, "--exemplar-sequence", "walker-9", *FAST)
    assert code == 1 and "walker-9" in err


def test_eval_usage_errors(capsys, db):
    assert run(capsys, "eval", "--db", db, "--foreground", "magic")[0] == 2
    assert run(capsys, "eval", "--db", db, "--per-sequence", "0")[0] == 2
    assert run(capsys, "eval", "--db", db, "--top-k", "2", "--all-exemplars")[0] == 2


@pytest.mark.slow  # 4.5-5.3 s: four eval runs (two pooled draws, then each alone)
def test_eval_pools_several_exemplar_draws(capsys, db):
    """--draws 2 runs the seeds 0 and 1 and pools them: each draw's mean is what a run with
    that seed alone gives, and every query counts once per draw."""
    protocol = ["--per-sequence", "2", "--sequences", "1"]
    args = [*protocol, "--json", *FAST]
    code, out, err = run(capsys, "eval", "--db", db, "--draws", "2", *args)
    assert code == 0, err
    pooled = json.loads(out)
    assert pooled["queries"] == 4
    assert [d["seed"] for d in pooled["draws"]] == [0, 1]
    for seed, draw in zip((0, 1), pooled["draws"], strict=True):
        code, out, err = run(capsys, "eval", "--db", db, "--seed", str(seed), *args)
        assert code == 0, err
        single = json.loads(out)
        assert single["draws"] == []
        assert draw["mean"] == pytest.approx(
            {r["group"]: r for r in single["table"]}["mean"]["mean"], abs=1e-3
        )
    code, out, err = run(capsys, "eval", "--db", db, "--draws", "2", *protocol, *FAST)
    assert code == 0, err
    assert "seeds 0-1" in out and "2 exemplar draws pooled" in out
    assert run(capsys, "eval", "--db", db, "--draws", "0")[0] == 2
