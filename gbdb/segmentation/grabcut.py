"""OpenCV's GrabCut in a window around a box, seeded by a shape prior where there is one.

References
----------
C. Rother, V. Kolmogorov, A. Blake. "GrabCut": interactive foreground extraction using iterated
graph cuts. SIGGRAPH 2004.
"""

from __future__ import annotations

import cv2
import numpy as np

from gbdb.imageio import MIN_GRABCUT_SIDE, box_in_image
from gbdb.params import SegmentationParams
from gbdb.silhouette import largest_component

#: The settings' defaults, shared (they are frozen).
_DEFAULTS = SegmentationParams()


def grabcut_mask(
    image: np.ndarray,
    bbox: tuple[float, float, float, float],
    iterations: int | None = None,
    *,
    prior: np.ndarray | None = None,
    sure_foreground: np.ndarray | None = None,
    params: SegmentationParams = _DEFAULTS,
    largest: bool = True,
) -> np.ndarray:
    """Estimate a person's silhouette from a box with OpenCV's GrabCut.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB
    bbox : (x, y, w, h) in pixels; clipped to the image. Outside it is background.
    iterations : GrabCut's iterations (None: ``params.grabcut_iterations``)
    prior : (H, W) float in [0, 1], optional
        How likely each pixel is the person (``gbdb.segmentation.prior.place_prior``): above
        ``params.sure_foreground`` it is fixed as foreground, above
        ``params.probable_foreground`` it starts as probable foreground, below
        ``params.sure_background`` it is fixed as background and the rest of the box starts as
        probable background. Without a prior the whole box starts as probable foreground.
    sure_foreground : (H, W) bool, optional
        Pixels known to be the person (the labelled limbs), fixed as foreground.
    params : SegmentationParams
        Also ``grabcut_context``: GrabCut sees only the box and this fraction of its size
        around it on each side, so its background colours are those near the person.
    largest : bool
        Keep only the largest foreground component (False: all of them).

    Returns
    -------
    mask : (H, W) bool, the (largest) foreground component(s) inside the box.

    References
    ----------
    C. Rother, V. Kolmogorov, A. Blake. "GrabCut": interactive foreground extraction using
    iterated graph cuts. SIGGRAPH 2004.
    """
    context = params.grabcut_context
    iterations = params.grabcut_iterations if iterations is None else int(iterations)
    h, w = image.shape[:2]
    x0, y0, x1, y1 = box_in_image(bbox, (h, w), min_side=MIN_GRABCUT_SIDE)
    # The window GrabCut works in: the box and some context around it.
    if context is None:
        wx0, wy0, wx1, wy1 = 0, 0, w, h
    else:
        mx, my = context * (x1 - x0), context * (y1 - y0)
        wx0, wy0 = int(max(0, np.floor(x0 - mx))), int(max(0, np.floor(y0 - my)))
        wx1, wy1 = int(min(w, np.ceil(x1 + mx))), int(min(h, np.ceil(y1 + my)))
    window = (slice(wy0, wy1), slice(wx0, wx1))
    bgr = cv2.cvtColor(np.ascontiguousarray(image[window]), cv2.COLOR_RGB2BGR)
    gc = np.full(bgr.shape[:2], cv2.GC_BGD, np.uint8)
    inside = np.zeros(bgr.shape[:2], bool)
    inside[y0 - wy0 : y1 - wy0, x0 - wx0 : x1 - wx0] = True
    if prior is None:
        gc[inside] = cv2.GC_PR_FGD
    else:
        p = prior[window]
        gc[inside] = cv2.GC_PR_BGD
        gc[inside & (p < params.sure_background)] = cv2.GC_BGD
        gc[inside & (p > params.probable_foreground)] = cv2.GC_PR_FGD
        gc[inside & (p > params.sure_foreground)] = cv2.GC_FGD
    if sure_foreground is not None:
        gc[inside & sure_foreground[window]] = cv2.GC_FGD
    # GrabCut needs some background in its window; a box covering all of it has none.
    if inside.all():
        for edge in (gc[:2, :], gc[-2:, :], gc[:, :2], gc[:, -2:]):
            edge[edge != cv2.GC_FGD] = cv2.GC_BGD
    bgd = np.zeros((1, 65), np.float64)
    fgd = np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)  # GrabCut's GMM initialisation is random: keep results repeatable
    if (gc == cv2.GC_FGD).any() or (gc == cv2.GC_PR_FGD).any():
        cv2.grabCut(bgr, gc, None, bgd, fgd, iterations, cv2.GC_INIT_WITH_MASK)
    fg = np.zeros((h, w), bool)
    fg[window] = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
    return largest_component(fg) if largest else fg
