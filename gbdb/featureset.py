"""The features of one image as plain data: sample points, their descriptors, the initialiser
subset. What the vision side computes, the store keeps and the matcher reads."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Features:
    """Sample points and geometric blur descriptors of one image.

    Attributes
    ----------
    xy : (N, 2) float32 ndarray
        Sample points in original image pixels (origin at the top-left pixel's corner).
    descriptors : (N, D) float32 ndarray
        Unrotated descriptors, D = channels x orientations x radii (4 x 12 x 4 = 192).
    initial : (K,) int64 ndarray
        Indices into ``xy`` of the initialiser subset P0, spread evenly (K <= N).
    scale : float
        The person's scale in original pixels (sqrt of the silhouette's area); 0 for an empty mask.
    param_hash : str
        :func:`gbdb.params.descriptor_hash` of the settings that made them.
    """

    xy: np.ndarray
    descriptors: np.ndarray
    initial: np.ndarray
    scale: float
    param_hash: str

    def __len__(self) -> int:
        return len(self.xy)

    @property
    def empty(self) -> bool:
        """No sample points (blank image or empty mask)."""
        return len(self.xy) == 0


def empty_features(scale: float, param_hash: str, *, dim: int = 192) -> Features:
    """A Features with no points."""
    return Features(
        np.zeros((0, 2), np.float32),
        np.zeros((0, dim), np.float32),
        np.zeros(0, np.int64),
        float(scale),
        param_hash,
    )


@dataclass(frozen=True, eq=False)
class SilhouetteShape:
    """What the matcher needs of an exemplar's silhouette, computed once when it is stored, so
    that matching decodes no mask.

    Attributes
    ----------
    box : (x, y, w, h) float, the silhouette's box
    code : (96, 48) bool, the box-normalised silhouette (``gbdb.silhouette.shape_code``)
    centres : (H,) float64, the silhouette's mean column on each image row
        (``gbdb.matching.centres.row_centres`` at the default band), NaN where none
    """

    box: tuple[float, float, float, float]
    code: np.ndarray
    centres: np.ndarray
