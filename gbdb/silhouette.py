"""Plain geometry of a silhouette: its box, its largest blob, its box-normalised shape.

Every stage uses these (segmentation, matching, the store's checks), so they sit in the core and
know nothing of where a silhouette came from.
"""

from __future__ import annotations

import cv2
import numpy as np


def mask_bbox(mask: np.ndarray) -> tuple[float, float, float, float] | None:
    """(x, y, w, h) of a mask's foreground, or None when it is empty."""
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return None
    return (
        float(xs.min()),
        float(ys.min()),
        float(xs.max() + 1 - xs.min()),
        float(ys.max() + 1 - ys.min()),
    )


def largest_component(mask: np.ndarray) -> np.ndarray:
    """The largest 8-connected component of a (H, W) bool mask (empty stays empty)."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == best


def crop_to_box(mask: np.ndarray) -> np.ndarray | None:
    """``mask`` cropped to its bounding box, None when empty."""
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return None
    return mask[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1]


#: (width, height) of the box-normalised silhouettes compared for ranking.
SHAPE_SIZE = (48, 96)


def shape_code(mask: np.ndarray) -> np.ndarray | None:
    """A silhouette cropped to its box and resized to ``SHAPE_SIZE``, for comparing shapes.

    A cell is set when any of its pixels is foreground, so thin limbs survive the resize.

    Parameters
    ----------
    mask : (H, W) bool

    Returns
    -------
    (96, 48) bool, or None for an empty mask
    """
    crop = crop_to_box(mask)
    if crop is None:
        return None
    return cv2.resize(crop.astype(np.uint8), SHAPE_SIZE, interpolation=cv2.INTER_AREA) > 0


def shape_overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two shape codes (:func:`shape_code`), in [0, 1]."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0
