"""Sequence ranges (``FIRST..LAST``) and the torso that LSP's PCK is measured against."""

from __future__ import annotations

import numpy as np
import pytest

from gbdb.errors import NotFoundError
from gbdb.evaluate import torso_joints, torso_length
from gbdb.sequences import expand_sequences
from gbdb.skeleton import load_template

HELD = [f"lsp-{i:04d}" for i in range(1, 13)] + ["walk-a"]


def test_a_range_holds_the_names_sorted_between_its_ends():
    got = expand_sequences(["lsp-0003..lsp-0006"], HELD)
    assert got == ["lsp-0003", "lsp-0004", "lsp-0005", "lsp-0006"]
    # Names and ranges mix; each name comes once, in the order selected.
    got = expand_sequences(["walk-a", "lsp-0011..lsp-0012", "lsp-0012"], HELD)
    assert got == ["walk-a", "lsp-0011", "lsp-0012"]
    # A single name is passed on as given: the caller decides what a missing one means.
    assert expand_sequences(["nowhere"], HELD) == ["nowhere"]


def test_a_range_with_a_missing_or_reversed_end_is_refused():
    with pytest.raises(NotFoundError, match="no sequence 'lsp-2000'"):
        expand_sequences(["lsp-0001..lsp-2000"], HELD)
    with pytest.raises(NotFoundError, match="sorts after"):
        expand_sequences(["lsp-0006..lsp-0003"], HELD)


def test_the_torso_is_the_left_shoulder_to_the_right_hip():
    skel = load_template("parse14")
    ls, rh = torso_joints(skel)
    assert skel.joints[ls] == "left_shoulder" and skel.joints[rh] == "right_hip"
    truth = np.full((len(skel.joints), 2), np.nan)
    truth[ls], truth[rh] = (10.0, 20.0), (13.0, 24.0)
    assert torso_length(truth, skel) == pytest.approx(5.0)
    truth[rh] = np.nan
    assert np.isnan(torso_length(truth, skel))


def test_sides_named_a_and_b_pair_a_shoulder_with_the_other_hip():
    skel = load_template("tud13")
    s, h = torso_joints(skel)
    assert "shoulder" in skel.joints[s] and "hip" in skel.joints[h]
    assert skel.joints[s][-2:] != skel.joints[h][-2:]
