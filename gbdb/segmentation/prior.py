"""Shape priors that tell GrabCut where a person probably is.

OpenCV's GrabCut started from a bare rectangle separates a person poorly when the colours of the
person and the scene overlap (small, low-contrast frames). Two priors fix most of that:

- The **exemplars' silhouettes** (box-normalised), averaged and laid into the person's box:
  where the mean is near certain the pixel is marked foreground, where it is likely the pixel
  starts as probable foreground, where hardly any silhouette reaches it is marked background,
  and the rest of the box starts as probable background. :class:`ShapePrior` keeps them and
  picks those shaped most like the box; ``gbdb.segmentation.person`` turns their mean to face
  the person's way. It improves as users add exemplars with real silhouettes; the silhouettes'
  overlap with hand-drawn ones is measured by ``benchmarks/bench_grabcut.py``.
- The **labelled skeleton**: when an exemplar's joints are known, the limbs between them are
  surely the person, so they are marked foreground.

References
----------
C. Rother, V. Kolmogorov, A. Blake. "GrabCut": interactive foreground extraction using iterated
graph cuts. SIGGRAPH 2004.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from gbdb.params import SegmentationParams
from gbdb.silhouette import crop_to_box

#: (width, height) of the normalised mean silhouette.
PRIOR_SIZE = (64, 128)
#: The margin a drawn box is taken to have around the person (``SegmentationParams``).
BOX_MARGIN = SegmentationParams.box_margin


def normalised_silhouette(mask: np.ndarray) -> np.ndarray | None:
    """A silhouette cropped to its box and resized to ``PRIOR_SIZE``.

    Parameters
    ----------
    mask : (H, W) bool

    Returns
    -------
    (128, 64) float32 in [0, 1], or None for an empty mask
    """
    crop = crop_to_box(mask)
    return None if crop is None else _resized(crop)


def _resized(crop: np.ndarray) -> np.ndarray:
    """A silhouette already cropped to its box, resized to ``PRIOR_SIZE`` (float32)."""
    return cv2.resize(crop.astype(np.float32), PRIOR_SIZE, interpolation=cv2.INTER_AREA)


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


@dataclass(frozen=True, eq=False)
class ShapePrior:
    """Box-normalised silhouettes of exemplars, to lay a prior into a query's box.

    Attributes
    ----------
    silhouettes : (N, 128, 64) float32 in [0, 1]
        :func:`normalised_silhouette` of each exemplar.
    aspects : (N,) float
        Width over height of each exemplar's silhouette box.
    """

    silhouettes: np.ndarray
    aspects: np.ndarray

    @classmethod
    def from_masks(cls, masks: Iterable[np.ndarray]) -> ShapePrior | None:
        """The prior of some silhouettes ((H, W) bool each); None when all are empty."""
        return cls.from_normalised(normalised_with_aspect(m) for m in masks)

    @classmethod
    def from_normalised(cls, items: Iterable[tuple[np.ndarray, float] | None]) -> ShapePrior | None:
        """The prior of (normalised silhouette, aspect) pairs; None entries are skipped."""
        kept = [it for it in items if it is not None]
        if not kept:
            return None
        return cls(
            np.stack([np.asarray(s, np.float32) for s, _ in kept]),
            np.array([a for _, a in kept], np.float64),
        )

    def __len__(self) -> int:
        return len(self.silhouettes)

    def mean(self) -> np.ndarray:
        """(128, 64) float32, the mean of all silhouettes and their mirror images."""
        return mean_of_normalised(self.silhouettes)

    def nearest(
        self,
        bbox: tuple[float, float, float, float],
        n: int = SegmentationParams.prior_nearest,
        margin: float = BOX_MARGIN,
    ):
        """The silhouettes whose box is most like the person's inside ``bbox`` (as drawn,
        ``margin`` larger than the person).

        Returns
        -------
        (n', 128, 64) float32, closest first, n' = min(n, N)
        """
        _, _, w, h = person_box(bbox, margin)
        aspect = max(w, 1e-6) / max(h, 1e-6)
        order = np.argsort(np.abs(np.log(np.maximum(self.aspects, 1e-6) / aspect)), kind="stable")
        return self.silhouettes[order[:n]]

    def for_box(
        self,
        bbox: tuple[float, float, float, float],
        n: int = SegmentationParams.prior_nearest,
        margin: float = BOX_MARGIN,
    ):
        """The two priors for a drawn box: symmetric, and facing one way.

        Returns
        -------
        symmetric : (128, 64) float32
            The mean of the ``n`` nearest silhouettes and their mirror images.
        facing : (128, 64) float32
            The mean of the same silhouettes, each turned (mirrored or not) to agree with the
            others (:func:`facing_mean`); its mirror image faces the other way.
        """
        near = self.nearest(bbox, n, margin)
        return mean_of_normalised(near), facing_mean(near)


def normalised_with_aspect(mask: np.ndarray) -> tuple[np.ndarray, float] | None:
    """:func:`normalised_silhouette` of an (H, W) bool mask and its box's width over height;
    None for an empty mask."""
    crop = crop_to_box(mask)
    if crop is None:
        return None
    return _resized(crop), crop.shape[1] / crop.shape[0]


def facing_mean(silhouettes: np.ndarray, iterations: int = 4) -> np.ndarray:
    """The mean of silhouettes each mirrored or not so that they all face the same way.

    A symmetric prior (a silhouette averaged with its mirror image) puts the head in the middle
    of the box even when a long stride puts it near one side; one that faces a way keeps it
    there. Starting from the first silhouette, each is flipped when its mirror image agrees
    better (a larger overlap) with the current mean, and the mean is taken again.

    Parameters
    ----------
    silhouettes : (N, 128, 64) float, N >= 1

    Returns
    -------
    (128, 64) float32
    """
    s = np.asarray(silhouettes, np.float32)
    ref = s[0]
    for _ in range(iterations):
        flip = (s * ref).sum((1, 2)) < (s[:, :, ::-1] * ref).sum((1, 2))
        turned = np.where(flip[:, None, None], s[:, :, ::-1], s)
        ref = turned.mean(0)
    return ref.astype(np.float32)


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
