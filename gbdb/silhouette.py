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


#: The retrieval index's coarse shape: the shape code pooled over 4 x 4 cells (24 rows x 12
#: columns, 36 bytes packed), which ranks exemplars as well as the full code and costs a
#: sixteenth of it to store and compare at 100,000 exemplars.
COARSE_POOL = 4
COARSE_BYTES = (SHAPE_SIZE[0] // COARSE_POOL) * (SHAPE_SIZE[1] // COARSE_POOL) // 8
_POPCOUNT = np.array([bin(v).count("1") for v in range(256)], np.uint8)


def coarse_shape(code: np.ndarray) -> np.ndarray:
    """A shape code (:func:`shape_code`, (96, 48) bool) pooled by majority over 4 x 4 cells and
    packed: (36,) uint8."""
    code = np.asarray(code, bool)
    rows, cols = SHAPE_SIZE[1], SHAPE_SIZE[0]
    if code.shape != (rows, cols):
        raise ValueError(f"a shape code is {rows} x {cols}, got {code.shape}")
    f = COARSE_POOL
    cells = code.reshape(rows // f, f, cols // f, f).mean(axis=(1, 3)) >= 0.5
    return np.packbits(cells.ravel())


def coarse_overlaps(shapes: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Intersection over union of many coarse shapes (:func:`coarse_shape`) with a few.

    Parameters
    ----------
    shapes : (N, 36) uint8
    queries : (S, 36) uint8, or (36,) for one

    Returns
    -------
    (N, S) float32 in [0, 1], or (N,) for one query; 0 where both are empty
    """
    shapes = np.asarray(shapes, np.uint8)
    queries = np.asarray(queries, np.uint8)
    one = queries.ndim == 1
    queries = queries.reshape(-1, COARSE_BYTES)
    # 36 bytes are nine 32-bit words: counting bits of words is several times faster, and so is
    # adding the nine columns one by one rather than reducing along the short axis.
    words = np.ascontiguousarray(shapes).view(np.uint32)
    own = _row_sums(_bit_count(words))
    out = np.empty((len(shapes), len(queries)), np.float32)
    for col, q in enumerate(queries):
        qw = np.ascontiguousarray(q).view(np.uint32)
        inter = _row_sums(_bit_count(words & qw))
        union = own + np.int16(_bit_count(qw).sum()) - inter
        np.divide(inter, np.maximum(union, 1), out=out[:, col], casting="unsafe")
    return out[:, 0] if one else out


def _row_sums(counts: np.ndarray) -> np.ndarray:
    """(N, 9) bit counts of a coarse shape's words summed per row: (N,) int16 (at most 288)."""
    total = counts[:, 0].astype(np.int16)
    for j in range(1, counts.shape[1]):
        total += counts[:, j]
    return total


def _bit_count(words: np.ndarray) -> np.ndarray:
    """Set bits of each uint32 (numpy's own count where it has one, numpy >= 2)."""
    if hasattr(np, "bitwise_count"):
        return np.bitwise_count(words)
    as_bytes = words.view(np.uint8).reshape(*words.shape, 4)
    return _POPCOUNT[as_bytes].sum(axis=-1, dtype=np.uint8)
