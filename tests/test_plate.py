"""Background plates: TUD people pasted onto INRIA photos with a soft shadow under the feet and
camera noise, the unshadowed photo as the plate; the silhouette found must overlap the pasted
one at IoU >= 0.9 on at least 95 % of them (legs and feet included)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from conftest import SHARED_DATA, skip_or_fail
from PIL import Image

#: Composites the test makes (one TUD person each, on one INRIA photo each).
N_COMPOSITES = 60


def composites(n: int = N_COMPOSITES, seed: int = 0):
    """(image, plate, silhouette) triples: a TUD person and their mask pasted at a random
    place of a random INRIA photo, with a soft elliptical shadow under the feet (darker by up
    to 35 %) and Gaussian camera noise (sigma 3 grey levels) on the image only.

    Yields
    ------
    image, plate : (H, W, 3) uint8
    silhouette : (H, W) bool
    """
    tud = SHARED_DATA / "tud"
    inria = sorted((SHARED_DATA / "backgrounds" / "inria").iterdir())
    doc = json.loads((tud / "tud-dev.json").read_text())
    anns = [a for a in doc["annotations"] if a.get("mask_file")]
    files = {im["id"]: im["file_name"] for im in doc["images"]}
    rng = np.random.default_rng(seed)
    for k in range(n):
        a = anns[int(rng.integers(len(anns)))]
        person = np.asarray(Image.open(tud / files[a["image_id"]]).convert("RGB"))
        mask = np.asarray(Image.open(tud / a["mask_file"]).convert("L")) > 127
        ys, xs = np.nonzero(mask)
        y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        crop, cmask = person[y0:y1, x0:x1], mask[y0:y1, x0:x1]
        plate = np.asarray(Image.open(inria[k % len(inria)]).convert("RGB")).copy()
        H, W = plate.shape[:2]
        ch, cw = cmask.shape
        if ch + 20 > H or cw + 20 > W:  # a small photo: shrink the person to fit
            f = 0.8 * min(H / ch, W / cw)
            crop = cv2.resize(crop, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
            cmask = cv2.resize(cmask.astype(np.uint8), None, fx=f, fy=f) > 0
            ch, cw = cmask.shape
        px = int(rng.integers(5, W - cw - 5))
        py = int(rng.integers(5, H - ch - 5))
        truth = np.zeros((H, W), bool)
        truth[py : py + ch, px : px + cw] = cmask
        image = plate.astype(np.float32)
        # A soft shadow on the ground under the feet, as a person standing in daylight casts.
        shadow = np.zeros((H, W), np.float32)
        centre = (px + cw // 2, py + ch - 2)
        cv2.ellipse(shadow, centre, (int(0.7 * cw), max(3, ch // 14)), 0, 0, 360, 1.0, -1)
        shadow = cv2.GaussianBlur(shadow, (0, 0), max(2.0, ch / 40))
        image *= 1 - float(rng.uniform(0.2, 0.35)) * shadow[..., None]
        image[truth] = crop[cmask]
        image += rng.normal(0, 3.0, image.shape)
        yield np.clip(image, 0, 255).astype(np.uint8), plate, truth


@pytest.mark.slow
def test_plate_silhouettes_keep_the_legs_and_drop_the_shadow():
    from gbdb.segmentation.plate import mask_from_background

    if not (SHARED_DATA / "backgrounds" / "inria").is_dir():
        skip_or_fail(f"the shared data is not at {SHARED_DATA}")
    ious = []
    # Seed 1: the settings were chosen on the draw of seed 0 (93 % there, docs/decisions.md).
    for image, plate, truth in composites(seed=1):
        found = mask_from_background(image, plate)
        ious.append((found & truth).sum() / max((found | truth).sum(), 1))
    ious = np.array(ious)
    assert (ious >= 0.9).mean() >= 0.95, np.sort(ious)[:5]
