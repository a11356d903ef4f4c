"""Which body part each sample point lies on.

Labels live outside the write-once descriptor file: when a user moves a joint or repaints a part
mask, the points are relabelled from the part masks without recomputing descriptors. Where part
masks overlap (an arm across the torso) the most distal part wins (the deepest in the skeleton's part
tree), since the point's edges most likely belong to the limb in front.
"""

from __future__ import annotations

import cv2
import numpy as np

from gbdb.errors import InputError
from gbdb.skeleton import Skeleton


def label_points(
    xy: np.ndarray,
    part_masks: dict[str, np.ndarray],
    skeleton: Skeleton,
    *,
    max_distance: float = 4.0,
) -> np.ndarray:
    """Part index of each point.

    Parameters
    ----------
    xy : (N, 2) float ndarray
        Points in image pixels (origin at the top-left pixel's corner).
    part_masks : dict of str to (H, W) bool ndarray
        One mask per part name of ``skeleton``; parts without a mask get no points.
    skeleton : gbdb.skeleton.Skeleton
    max_distance : float
        A point inside no part mask takes the nearest part within this many pixels: sample points
        on the outline can lie just outside the silhouette (the edge straddles it). 0 turns this off.

    Returns
    -------
    labels : (N,) int64 ndarray
        Index into ``skeleton.parts``, or -1 where no part is close enough.

    Raises
    ------
    InputError
        For a mask of an unknown part, masks of different shapes or points of the wrong shape.
    """
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise InputError(f"xy: expected shape (N, 2), got {xy.shape}")
    names = skeleton.part_names
    labels = np.full(len(xy), -1, np.int64)
    if not part_masks or len(xy) == 0:
        return labels
    shapes = {np.shape(m) for m in part_masks.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise InputError(f"part_masks: expected (H, W) masks of one shape, got {sorted(shapes)}")
    h, w = next(iter(shapes))
    for name in part_masks:
        if name not in names:
            raise InputError(
                f"part_masks: unknown part {name!r} for template {skeleton.name!r} "
                f"(parts: {', '.join(names)})"
            )
    # The pixel holding (x, y) is (floor(y), floor(x)); points off the image read nothing.
    col = np.floor(xy[:, 0]).astype(np.int64)
    row = np.floor(xy[:, 1]).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    rc, cc = np.clip(row, 0, h - 1), np.clip(col, 0, w - 1)
    # Visit parts from proximal to distal so a deeper part overwrites; ties keep template order.
    order = sorted(
        (names.index(n) for n in part_masks), key=lambda i: (skeleton.depth(names[i]), -i)
    )
    best = np.full(len(xy), np.inf)
    for i in order:
        m = np.asarray(part_masks[names[i]], dtype=bool)
        hit = inside & m[rc, cc]
        labels[hit] = i
        best[hit] = 0.0
        if max_distance > 0 and m.any():
            # Distance from each pixel to the part (0 inside), for points just outside every mask.
            dist = cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 3)
            dd = np.where(inside, dist[rc, cc], np.inf)
            near = (dd <= max_distance) & (dd < best) & (best > 0)
            labels[near] = i
            best[near] = dd[near]
    return labels
