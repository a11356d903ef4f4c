"""A person's silhouette by background subtraction against an empty plate of the same scene.

A single threshold on the colour difference loses a person's low-contrast parts (grey trousers
over a grey road, a white shirt against the sky) and, set lower, takes in the shadow under
their feet. So the difference is thresholded twice (hysteresis): pixels far from the plate's
colour are surely the person, and pixels only a little different join them where they connect
to those. A pixel that is the plate's own colour darkened (its brightness a fraction of the
plate's, its chromaticity unchanged) is shadow, never the person, as in Horprasert et al.
The largest blob, closed and with its holes filled, is the silhouette.
``tests/test_plate.py`` measures it on TUD people pasted onto INRIA photos with a soft shadow
under the feet and camera noise.

References
----------
T. Horprasert, D. Harwood, L. S. Davis. A statistical approach for real-time robust background
subtraction and shadow detection. ICCV Frame-Rate Workshop 1999.
"""

from __future__ import annotations

import cv2
import numpy as np

from gbdb.errors import InputError
from gbdb.params import SegmentationParams
from gbdb.silhouette import largest_component

#: Pixels whose difference exceeds this fraction of the threshold join the person where they
#: connect to surely different ones (camera noise of a few grey levels stays below it).
LOW_FRACTION = 0.2
#: A darkened pixel is shadow when its brightness is between these fractions of the plate's
#: and its colour, the plate's scaled to that brightness, differs by less than SHADOW_CHROMA.
SHADOW_DARKEST = 0.6
SHADOW_BRIGHTEST = 0.98
SHADOW_CHROMA = 5.0


def mask_from_background(
    image: np.ndarray,
    background: np.ndarray,
    threshold: float = SegmentationParams.plate_threshold,
):
    """Foreground by background subtraction against an empty plate of the same scene.

    Parameters
    ----------
    image, background : (H, W, 3) uint8
    threshold : float
        Colour distance (0-441) above which a pixel is surely foreground; pixels above
        ``LOW_FRACTION`` of it are foreground where they connect to those.

    Returns
    -------
    mask : (H, W) bool, the largest connected foreground blob, closed, its holes filled.
    """
    if image.shape != background.shape:
        raise InputError(
            f"background plate size {background.shape[1]} x {background.shape[0]} does not match "
            f"the image's {image.shape[1]} x {image.shape[0]}"
        )
    img = cv2.GaussianBlur(image.astype(np.float32), (3, 3), 0)
    bg = cv2.GaussianBlur(background.astype(np.float32), (3, 3), 0)
    diff = np.linalg.norm(img - bg, axis=2)
    # Brightness of each pixel as a fraction of the plate's, and what is left of its colour.
    ratio = (img * bg).sum(axis=2) / np.maximum((bg * bg).sum(axis=2), 1.0)
    chroma = np.linalg.norm(img - ratio[..., None] * bg, axis=2)
    shadow = (ratio > SHADOW_DARKEST) & (ratio < SHADOW_BRIGHTEST) & (chroma < SHADOW_CHROMA)
    small = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    strong = cv2.morphologyEx(
        ((diff > threshold) & ~shadow).astype(np.uint8), cv2.MORPH_OPEN, small
    )
    weak = (diff > LOW_FRACTION * threshold) & ~shadow
    n, labels = cv2.connectedComponents(weak.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    keep[np.unique(labels[strong > 0])] = True
    keep[0] = False
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    fg = cv2.morphologyEx(keep[labels].astype(np.uint8), cv2.MORPH_CLOSE, kernel)
    return fill_holes(largest_component(fg.astype(bool)))


def fill_holes(mask: np.ndarray) -> np.ndarray:
    """A (H, W) bool mask with every background region it encloses filled."""
    h, w = mask.shape
    outside = np.ones((h + 2, w + 2), np.uint8)
    outside[1:-1, 1:-1][mask] = 0
    # Flood the background from the padded border: whatever it cannot reach is a hole.
    cv2.floodFill(outside, None, (0, 0), 2)
    return mask | (outside[1:-1, 1:-1] == 1)
