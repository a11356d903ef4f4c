"""Fixtures of the feature tests: synthetic figures and the shared TUD people."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

# <repo>/../shared/data, beside the checkout (never copied into the repository).
SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
TUD_JSON = SHARED / "tud" / "tud-arms.json"


def _skip_or_fail(reason: str) -> None:
    # CI sets GBDB_STRICT=1: absent data must fail there, not pass as skipped.
    if os.environ.get("GBDB_STRICT") == "1":
        pytest.fail(f"GBDB_STRICT=1 and {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def tud_people() -> list[tuple[np.ndarray, np.ndarray]]:
    """The first four TUD people: (RGB image, silhouette) pairs."""
    if not TUD_JSON.is_file():
        _skip_or_fail(f"the shared TUD data is not at {TUD_JSON.resolve()}")
    meta = json.loads(TUD_JSON.read_text())
    images = {im["id"]: im for im in meta["images"]}
    out = []
    for ann in meta["annotations"][:4]:
        im = images[ann["image_id"]]
        bgr = cv2.imread(str(TUD_JSON.parent / im["file_name"]), cv2.IMREAD_COLOR)
        mask = cv2.imread(str(TUD_JSON.parent / ann["mask_file"]), cv2.IMREAD_GRAYSCALE)
        out.append((cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), mask > 127))
    return out


@pytest.fixture(scope="module")
def figure():
    from gbdb import synth

    return synth.render_figure(image_size=(400, 400), height=220.0, rng=0)
