"""A person's silhouette by background subtraction against an empty plate of the same scene."""

from __future__ import annotations

import cv2
import numpy as np

from gbdb.errors import InputError
from gbdb.params import SegmentationParams
from gbdb.silhouette import largest_component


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
        Colour distance (0-441) above which a pixel is foreground.

    Returns
    -------
    mask : (H, W) bool, the largest connected foreground blob after a small opening and closing.
    """
    if image.shape != background.shape:
        raise InputError(
            f"background plate size {background.shape[1]} x {background.shape[0]} does not match "
            f"the image's {image.shape[1]} x {image.shape[0]}"
        )
    diff = np.linalg.norm(image.astype(np.float32) - background.astype(np.float32), axis=2)
    fg = (cv2.GaussianBlur(diff, (5, 5), 0) > threshold).astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, kernel)
    fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, kernel)
    return largest_component(fg.astype(bool))
