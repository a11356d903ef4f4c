"""Helpers of the feature tests: test data, rotating images exactly about a point, distances.

Kept out of a conftest.py: other tests import the root conftest by name, and a second module named
``conftest`` would shadow it.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

# <repo>/../shared/data, beside the checkout (never copied into the repository).
SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
TUD_JSON = SHARED / "tud" / "tud-arms.json"


def skip_or_fail(reason: str) -> None:
    """Skip, or fail under GBDB_STRICT=1 (CI), where absent data must not pass as skipped."""
    if os.environ.get("GBDB_STRICT") == "1":
        pytest.fail(f"GBDB_STRICT=1 and {reason}")
    pytest.skip(reason)


def load_tud_people(n: int = 4) -> list[tuple[np.ndarray, np.ndarray]]:
    """The first n TUD people of tud-arms.json as (RGB image, silhouette) pairs."""
    if not TUD_JSON.is_file():
        skip_or_fail(f"the shared TUD data is not at {TUD_JSON.resolve()}")
    meta = json.loads(TUD_JSON.read_text())
    images = {im["id"]: im for im in meta["images"]}
    out = []
    for ann in meta["annotations"][:n]:
        im = images[ann["image_id"]]
        bgr = cv2.imread(str(TUD_JSON.parent / im["file_name"]), cv2.IMREAD_COLOR)
        mask = cv2.imread(str(TUD_JSON.parent / ann["mask_file"]), cv2.IMREAD_GRAYSCALE)
        out.append((cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), mask > 127))
    return out


def make_figure():
    """The synthetic walker most tests use (gbdb.synth, seed 0, 220 px tall in 400 x 400)."""
    from gbdb import synth

    return synth.render_figure(image_size=(400, 400), height=220.0, rng=0)


def rotation(theta: float) -> np.ndarray:
    """(2, 2) matrix of y = R x in x-right, y-down pixel coordinates."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def rotate_about(
    image: np.ndarray, mask: np.ndarray, centre: np.ndarray, theta: float
) -> tuple[np.ndarray, np.ndarray]:
    """The image and mask turned by theta about ``centre`` (corner-origin pixels).

    A point x goes to ``R(theta) (x - centre) + centre``. OpenCV puts pixel centres at integer
    coordinates, so the affine map is shifted by half a pixel at that boundary.
    """
    r = rotation(theta)
    p = np.asarray(centre, np.float64) - 0.5
    m = np.hstack([r, (p - r @ p)[:, None]])
    h, w = mask.shape
    img = cv2.warpAffine(image, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    msk = cv2.warpAffine(mask.astype(np.uint8) * 255, m, (w, h), flags=cv2.INTER_LINEAR) >= 128
    return img, msk


def move(xy: np.ndarray, centre: np.ndarray, theta: float) -> np.ndarray:
    """Where points go under :func:`rotate_about`."""
    c = np.asarray(centre, np.float64)
    return (np.asarray(xy, np.float64) - c) @ rotation(theta).T + c


def unit_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Normalised L2 distance between rows (the default gb_costs), (N, D) x (N, D) -> (N,)."""
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-6)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-6)
    return np.linalg.norm(a - b, axis=-1)
