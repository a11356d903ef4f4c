"""``gbdb demo``: builds a database, matches a held-out walker, scores it, writes pictures."""

from __future__ import annotations

import numpy as np
import pytest
from gbdb.cli.app import main

from gbdb.demo import build_demo_database, demo_figures, run_demo
from gbdb.errors import InputError
from gbdb.imageio import load_image
from gbdb.params import override
from gbdb.pipeline import settings_for


def test_held_out_walker_is_not_in_the_database():
    figures, held = demo_figures(6, rng=0)
    assert len(figures) == 6
    assert not any(np.array_equal(f.joints, held.joints) for f in figures)
    with pytest.raises(InputError):
        demo_figures(1)


def test_run_demo_scores_the_match_and_draws_it(tmp_path):
    params = override(settings_for("demo"), match__ranking__prefilter_top_k=6)
    result = run_demo(tmp_path / "db", tmp_path / "out", n=8, params=params)
    assert len(result.exemplars) == 8
    assert result.run.best is not None
    errors = result.errors
    assert errors.shape == (14,) and np.isfinite(errors).all()
    # A side view hides which leg is in front: score the better side assignment.
    best_mean = min(errors.mean(), result.swapped_errors.mean())
    assert best_mean < 0.12 * result.held_out.bbox[3]
    names = sorted(p.name for p in result.pictures)
    assert names == ["exemplars.png", "explain.png", "result.png"]
    h, w = result.held_out.image.shape[:2]
    assert load_image(tmp_path / "out" / "result.png").shape == (2 * h, 2 * w, 3)
    # Reusing the database folder adds nothing twice.
    lib, _, held = build_demo_database(tmp_path / "db", n=8)
    assert lib.count() == 8
    np.testing.assert_array_equal(held.joints, result.held_out.joints)


def test_demo_command_explains_itself(capsys, tmp_path):
    code = main(["demo", "--exemplars", "4", "--refine", "none", "--out", str(tmp_path / "pics")])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "Built a database of 4 synthetic walkers" in out
    assert "Best exemplar:" in out
    assert "mean" in out and "% of the walker's" in out
    assert "temporary folder" in out
    for name in ("result.png", "explain.png", "exemplars.png"):
        assert (tmp_path / "pics" / name).is_file()
        assert f"pics/{name}" in out


def test_demo_names_its_exemplar_count(capsys):
    # --exemplars, not a bare --n; and at least two of them.
    assert main(["demo", "--n", "4"]) == 2
    assert main(["demo", "--exemplars", "1"]) == 2
    assert "--exemplars" in capsys.readouterr().err
