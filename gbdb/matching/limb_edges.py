"""How well a pose's limbs lie along a photo's edges: a vote in the consensus for a query whose
silhouette is only estimated.

The matches and the appearance neighbours of a cluttered photo rank poses loosely: on the Leeds
Sports Pose tuning half the best of a query's members is 9.5 px off the truth, the top-ranked
one 17.9 px and their consensus 14.9 px. The photo itself says which of them fit: a limb's
outline runs along the limb, so at its two sides the image gradient points across it. A
member's support is the mean over its limbs of ``log(edge + EDGE_FLOOR)``, where a limb's
``edge`` is the mean across-limb gradient at points along both of its sides (at the best of a
few widths, since neither the limb's thickness nor the pose's scale is exact), over the
photo's mean gradient in the person's box. The consensus multiplies each member's vote by
``exp((support - best support) / scale)``.

This is the edge term of the limb likelihoods of pictorial structures (Felzenszwalb and
Huttenlocher, IJCV 2005; Ramanan, NIPS 2006), used to weigh whole exemplar poses rather than
to search for each limb. The log keeps one limb on a strong edge (a racket, a fence) from
outvoting the others.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from gbdb.skeleton import Skeleton

#: A limb's half width as a fraction of the person's height (head top to ankles), by the joint
#: that ends it: the lower arm's outline is nearer its axis than the thigh's.
HALF_WIDTH = {"wrist": 0.042, "elbow": 0.048, "ankle": 0.06, "knee": 0.072}
#: Widths tried around that, as multiples of it; each limb takes the one its edges fit best.
WIDTH_FACTORS = (0.6, 1.0, 1.5)
#: Where along a limb its sides are sampled (fractions from its first joint), away from the
#: joints, where the outline bends.
ALONG = np.linspace(0.15, 0.85, 8)
#: Added to a limb's relative edge strength before the log: a limb in a flat region costs a
#: bounded amount.
EDGE_FLOOR = 0.05
#: Fewer limbs than this say too little: with only the thighs of a side view (``tud11``) the
#: support is that of two overlapping segments, which the other leg and the street's
#: verticals give as readily as the person's own.
MIN_LIMBS = 6
#: Smoothing of the grey image before its gradient, pixels (sd).
SMOOTHING = 1.0


@dataclass(frozen=True)
class EdgeMap:
    """A photo's gradient, normalised by its mean magnitude around the person.

    Attributes
    ----------
    gx, gy : (H, W) float32, the gradient over its mean magnitude in the person's box
    """

    gx: np.ndarray
    gy: np.ndarray


def edge_map(image: np.ndarray, box: tuple[float, float, float, float] | None) -> EdgeMap:
    """The normalised gradient of an RGB photo (``box``: the person's, x, y, w, h).

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB
    box : where the mean gradient magnitude is taken (None: the whole photo)
    """
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
    grey = cv2.GaussianBlur(grey, (0, 0), SMOOTHING)
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)
    rows, cols = slice(None), slice(None)
    if box is not None:
        h, w = grey.shape
        x0, y0 = int(max(box[0], 0)), int(max(box[1], 0))
        x1, y1 = int(min(box[0] + box[2], w)), int(min(box[1] + box[3], h))
        if x1 > x0 and y1 > y0:
            rows, cols = slice(y0, y1), slice(x0, x1)
    # Only the box's magnitudes are needed, not the whole photo's.
    norm = float(np.hypot(gx[rows, cols], gy[rows, cols]).mean()) + 1e-6
    return EdgeMap(gx / norm, gy / norm)


def limb_bones(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """The skeleton's limbs: its parts of two joints that end at a wrist, elbow, ankle or knee.

    Returns
    -------
    bones : (L, 2) int, joint indices of each limb
    half_widths : (L,) float, fractions of the person's height
    """
    index = {name: i for i, name in enumerate(skeleton.joints)}
    bones, widths = [], []
    for part in skeleton.parts:
        if len(part.joints) != 2:
            continue
        width = next(
            (w for key, w in HALF_WIDTH.items() if any(key in j for j in part.joints)), None
        )
        if width is not None:
            bones.append([index[j] for j in part.joints])
            widths.append(width)
    return np.asarray(bones, np.int64).reshape(-1, 2), np.asarray(widths, np.float64)


def limb_support(
    edges: EdgeMap,
    poses: np.ndarray,
    bones: np.ndarray,
    half_widths: np.ndarray,
    height: float,
) -> np.ndarray:
    """Each pose's support from the photo's edges (higher: its limbs lie along edges).

    Parameters
    ----------
    edges : EdgeMap of the photo
    poses : (M, J, 2) float, joints in the photo's pixels, NaN where not placed
    bones, half_widths : from :func:`limb_bones`
    height : the person's height in pixels

    Returns
    -------
    (M,) float: the mean over a pose's placed limbs of ``log(edge + EDGE_FLOOR)``; a pose with
    no limb placed gets the lowest support of the others (0 when none has any)
    """
    poses = np.asarray(poses, np.float64)
    m = len(poses)
    if m == 0 or len(bones) == 0:
        return np.zeros(m)
    a, b = poses[:, bones[:, 0]], poses[:, bones[:, 1]]  # (M, L, 2)
    v = b - a
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    u = v / np.maximum(length, 1e-6)
    normal = np.stack([-u[..., 1], u[..., 0]], -1)  # (M, L, 2)
    axis = a[:, :, None] + v[:, :, None] * ALONG[None, None, :, None]  # (M, L, T, 2)
    h, w = edges.gx.shape
    best = np.full(a.shape[:2], -np.inf)
    for factor in WIDTH_FACTORS:
        offset = (half_widths * factor * height)[None, :, None, None] * normal[:, :, None]
        across = np.zeros(axis.shape[:3])
        for side in (-1.0, 1.0):
            pts = axis + side * offset
            x = np.clip(np.nan_to_num(pts[..., 0]), 0, w - 1).astype(np.float32).reshape(1, -1)
            y = np.clip(np.nan_to_num(pts[..., 1]), 0, h - 1).astype(np.float32).reshape(1, -1)
            sx = cv2.remap(edges.gx, x, y, cv2.INTER_LINEAR).reshape(axis.shape[:3])
            sy = cv2.remap(edges.gy, x, y, cv2.INTER_LINEAR).reshape(axis.shape[:3])
            across += np.abs(sx * normal[:, :, None, 0] + sy * normal[:, :, None, 1])
        best = np.maximum(best, across.mean(-1) / 2)
    per_limb = np.log(best + EDGE_FLOOR)
    placed = np.isfinite(a).all(-1) & np.isfinite(b).all(-1) & (length[..., 0] > 0)
    counts = placed.sum(1)
    support = np.where(placed, per_limb, 0.0).sum(1) / np.maximum(counts, 1)
    if (counts == 0).any():
        low = support[counts > 0].min() if (counts > 0).any() else 0.0
        support = np.where(counts > 0, support, low)
    return support


def edge_votes(support: np.ndarray, scale: float) -> np.ndarray:
    """Vote multipliers from supports: 1 for the best-supported member, less for the others.

    Parameters
    ----------
    support : (M,) float, :func:`limb_support`
    scale : support difference at which a member's vote falls by a factor of e
    """
    support = np.asarray(support, np.float64)
    if len(support) == 0:
        return support
    return np.exp((support - support.max()) / scale)
