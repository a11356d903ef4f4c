"""Shape priors that tell GrabCut where a person probably is.

OpenCV's GrabCut started from a bare rectangle separates a person poorly when the colours of the
person and the scene overlap: on the TUD frames (small, low contrast) a rectangle alone gave a
silhouette IoU of 0.09 on average against the hand-drawn masks. Two priors fix most of that:

- The **mean silhouette** of the library's exemplars (box-normalised, averaged with its mirror
  image), laid into the person's box: where it is near certain the pixel is marked foreground,
  where it is likely the pixel starts as probable foreground, and the rest of the box as probable
  background. On tud-arms this lifted the IoU from 0.09 to 0.65 (``benchmarks/README.md``). It
  improves as users add exemplars with real silhouettes.
- The **labelled skeleton**: when an exemplar's joints are known, the limbs between them are
  surely the person, so they are marked foreground.

References
----------
C. Rother, V. Kolmogorov, A. Blake. "GrabCut": interactive foreground extraction using iterated
graph cuts. SIGGRAPH 2004.
"""

from __future__ import annotations

from collections.abc import Iterable

import cv2
import numpy as np

#: (width, height) of the normalised mean silhouette.
PRIOR_SIZE = (64, 128)
#: A box given for GrabCut is taken to be this fraction of the person's size larger on each
#: side (the protocol's estimated-silhouette setting uses exactly this margin).
BOX_MARGIN = 0.10
#: Prior probability above which a pixel is marked surely foreground, and above which probably.
SURE_FOREGROUND = 0.8
PROBABLE_FOREGROUND = 0.15


def normalised_silhouette(mask: np.ndarray) -> np.ndarray | None:
    """A silhouette cropped to its box and resized to ``PRIOR_SIZE``.

    Parameters
    ----------
    mask : (H, W) bool

    Returns
    -------
    (128, 64) float32 in [0, 1], or None for an empty mask
    """
    crop = _crop(mask)
    if crop is None:
        return None
    return cv2.resize(crop.astype(np.float32), PRIOR_SIZE, interpolation=cv2.INTER_AREA)


def _crop(mask: np.ndarray) -> np.ndarray | None:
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
    crop = _crop(mask)
    if crop is None:
        return None
    return cv2.resize(crop.astype(np.uint8), SHAPE_SIZE, interpolation=cv2.INTER_AREA) > 0


def shape_overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two shape codes (:func:`shape_code`), in [0, 1]."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


def mean_silhouette(masks: Iterable[np.ndarray]) -> np.ndarray | None:
    """The mean of box-normalised silhouettes and their mirror images.

    Mirroring makes the prior symmetric: people face both ways.

    Returns
    -------
    (128, 64) float32 in [0, 1], or None when no mask has any foreground
    """
    return mean_of_normalised(normalised_silhouette(m) for m in masks)


def mean_of_normalised(silhouettes: Iterable[np.ndarray | None]) -> np.ndarray | None:
    """:func:`mean_silhouette` of silhouettes already normalised (None entries are skipped)."""
    total = np.zeros(PRIOR_SIZE[::-1], np.float64)
    n = 0
    for s in silhouettes:
        if s is None:
            continue
        total += s + s[:, ::-1]
        n += 2
    if n == 0:
        return None
    return (total / n).astype(np.float32)


def drawn_box(person: tuple[float, float, float, float], margin: float = BOX_MARGIN):
    """The box a user draws around a person: ``margin`` of their size larger on each side
    (the inverse of :func:`person_box`)."""
    x, y, w, h = person
    return (x - margin * w, y - margin * h, w * (1 + 2 * margin), h * (1 + 2 * margin))


def person_box(bbox: tuple[float, float, float, float], margin: float = BOX_MARGIN):
    """The person's own box inside a box drawn ``margin`` of their size larger on each side."""
    x, y, w, h = bbox
    pw, ph = w / (1 + 2 * margin), h / (1 + 2 * margin)
    return (x + margin * pw, y + margin * ph, pw, ph)


def place_prior(
    prior: np.ndarray,
    bbox: tuple[float, float, float, float],
    shape: tuple[int, int],
    margin: float = BOX_MARGIN,
) -> np.ndarray:
    """Lay a normalised prior into an image over a person's box.

    Parameters
    ----------
    prior : (h, w) float, a normalised silhouette probability
    bbox : (x, y, w, h), the box as drawn (``margin`` larger than the person on each side)
    shape : (H, W) of the image

    Returns
    -------
    (H, W) float32, zero outside the person's box
    """
    H, W = shape
    px, py, pw, ph = person_box(bbox, margin)
    out = np.zeros((H, W), np.float32)
    w_px, h_px = max(int(round(pw)), 1), max(int(round(ph)), 1)
    resized = cv2.resize(prior.astype(np.float32), (w_px, h_px), interpolation=cv2.INTER_LINEAR)
    x0, y0 = int(round(px)), int(round(py))
    xs0, ys0 = max(x0, 0), max(y0, 0)
    xs1, ys1 = min(x0 + w_px, W), min(y0 + h_px, H)
    if xs1 > xs0 and ys1 > ys0:
        out[ys0:ys1, xs0:xs1] = resized[ys0 - y0 : ys1 - y0, xs0 - x0 : xs1 - x0]
    return out


def skeleton_foreground(
    joints: np.ndarray, limbs: Iterable[tuple[int, int]], shape: tuple[int, int], height: float
) -> np.ndarray:
    """Pixels on the lines between connected labelled joints.

    Parameters
    ----------
    joints : (J, 2) float, NaN where unlabelled
    limbs : pairs of joint indices
    shape : (H, W)
    height : the person's height in pixels; the lines are 2 % of it thick

    Returns
    -------
    (H, W) bool
    """
    out = np.zeros(shape, np.uint8)
    thickness = max(1, int(round(0.02 * height)))
    for a, b in limbs:
        pa, pb = joints[a], joints[b]
        if not (np.isfinite(pa).all() and np.isfinite(pb).all()):
            continue
        cv2.line(
            out,
            (int(round(pa[0])), int(round(pa[1]))),
            (int(round(pb[0])), int(round(pb[1]))),
            1,
            thickness,
        )
    return out.astype(bool)
