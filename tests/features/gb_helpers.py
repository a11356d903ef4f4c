"""Helpers of the feature tests: rotating images exactly about a point, descriptor distances."""

from __future__ import annotations

import math

import cv2
import numpy as np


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
