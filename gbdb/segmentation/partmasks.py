"""Default body-part masks implied by the joints and the silhouette.

Each part's core is the segment between its joints (a polygon for parts with more than two,
such as the torso). A silhouette pixel belongs to every part whose core lies within the limb
radius, and always to its nearest part, so parts may overlap (an arm over the torso in a side
view) and every foreground pixel has at least one part.
"""

from __future__ import annotations

import cv2
import numpy as np

from gbdb.params import SegmentationParams
from gbdb.skeleton import Skeleton


def part_cores(
    skeleton: Skeleton, joints_xy: np.ndarray, shape: tuple[int, int]
) -> dict[str, np.ndarray]:
    """Rasterised core geometry of each part that has at least one placed joint.

    Parameters
    ----------
    joints_xy : (J, 2) float, NaN for absent or unlabelled joints, template order.
    shape : (H, W)

    Returns
    -------
    dict part name -> (H, W) uint8, 1 on the core
    """
    out = {}
    for part in skeleton.parts:
        idx = [skeleton.joint_index(j) for j in part.joints]
        pts = joints_xy[idx]
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) == 0:
            continue
        canvas = np.zeros(shape, np.uint8)
        ipts = np.round(pts - 0.5).astype(np.int32)
        if len(ipts) >= 3:
            hull = cv2.convexHull(ipts.reshape(-1, 1, 2))
            cv2.fillConvexPoly(canvas, hull, 1)
        elif len(ipts) == 2:
            cv2.line(canvas, tuple(map(int, ipts[0])), tuple(map(int, ipts[1])), 1, 1)
        else:
            cv2.circle(canvas, tuple(map(int, ipts[0])), 1, 1, -1)
        out[part.name] = canvas
    return out


def default_part_masks(
    skeleton: Skeleton,
    joints_xy: np.ndarray,
    silhouette: np.ndarray,
    person_height: float | None = None,
    limb_radius: float = SegmentationParams.limb_radius,
) -> dict[str, np.ndarray]:
    """The part masks the joints and the silhouette imply.

    Parameters
    ----------
    joints_xy : (J, 2) float, NaN where a joint is not placed.
    silhouette : (H, W) bool
    person_height : float, defaults to the silhouette's box height.
    limb_radius : a part reaches this fraction of the person's height from its bones.

    Returns
    -------
    dict part name -> (H, W) bool; parts without placed joints are missing.
    """
    shape = silhouette.shape
    cores = part_cores(skeleton, np.asarray(joints_xy, float), shape)
    if not cores or not silhouette.any():
        return {name: np.zeros(shape, bool) for name in cores}
    if person_height is None:
        ys = np.nonzero(silhouette.any(axis=1))[0]
        person_height = float(ys.max() - ys.min() + 1)
    radius = max(2.0, limb_radius * person_height)
    names = list(cores)
    dist = np.stack(
        [cv2.distanceTransform((1 - cores[n]).astype(np.uint8), cv2.DIST_L2, 3) for n in names]
    )
    nearest = np.argmin(dist, axis=0)
    out = {}
    for k, n in enumerate(names):
        out[n] = silhouette & ((dist[k] <= radius) | (nearest == k))
    return out
