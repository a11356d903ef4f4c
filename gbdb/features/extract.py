"""Features of one image: sample points, their descriptors and the initialiser subset.

This is what an exemplar stores when it is added and what a query computes once: the unrotated
descriptors at points sampled along the foreground's edges. Rotated descriptors are read at match
time from :func:`gbdb.features.prepare_rotations` (see ``docs/decisions.md`` for why they are not
stored).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from gbdb.errors import InputError
from gbdb.features import blur, channels, sampling
from gbdb.featureset import Features, empty_features
from gbdb.params import DEFAULT, Params, descriptor_hash


def n_points(role: str, params: Params) -> int:
    """How many points an exemplar or a query gets."""
    sp = params.sampling
    if role == "exemplar":
        return int(sp.n_exemplar_points)
    if role == "query":
        return int(round(sp.n_exemplar_points * sp.query_density))
    raise InputError(f"role: expected 'exemplar' or 'query', got {role!r}")


def extract_features(
    image: np.ndarray,
    mask: np.ndarray | None,
    *,
    role: Literal["exemplar", "query"],
    params: Params = DEFAULT,
    rng=None,
    bbox: tuple[float, float, float, float] | None = None,
    scale: float | None = None,
) -> Features:
    """Sample points along the foreground's edges and compute their descriptors.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB or (H, W) uint8 ndarray
    mask : (H, W) bool ndarray or None
        The person's silhouette. None samples all edges of the image (or of ``bbox``).
    role : {"exemplar", "query"}
        Queries are sampled ``query_density`` times as densely.
    params : Params
    rng : numpy.random.Generator, int or None
        Picks the first sample point; the result is deterministic given it.
    bbox : (x, y, w, h), optional
        The person's box in original pixels, when there is no mask.
    scale : float, optional
        The person's scale in original pixels, instead of sqrt of the mask's area.

    Returns
    -------
    Features
        With N = 0 points for a blank image or an empty mask.

    Raises
    ------
    InputError
        For a malformed image or mask, or an unknown role.
    """
    n = n_points(role, params)
    grey, mask = channels.check_image(image, mask)
    norm = channels.normalise(
        grey, mask, params.descriptor, params.sampling, bbox=bbox, scale=scale
    )
    phash = descriptor_hash(params.descriptor, params.sampling)
    if norm.empty:
        return empty_features(norm.frame.scale, phash, dim=descriptor_dim(params))
    edges = sampling.edge_map(norm.grey, norm.support, params.sampling)
    local = sampling.sample_edge_points(edges, n, params.sampling, rng=rng)
    if len(local) == 0:
        return empty_features(norm.frame.scale, phash, dim=descriptor_dim(params))
    stack = blur.build_stack(norm, params, edges=edges)
    xy = norm.frame.to_original(local).astype(np.float32)
    desc = blur.descriptors(stack, xy)
    k = min(int(params.sampling.n_initial_points), len(xy))
    # The points come in farthest point order, whose every prefix is spread evenly.
    initial = np.arange(k, dtype=np.int64)
    return Features(xy, desc, initial, float(norm.frame.scale), phash)


def descriptor_dim(params: Params) -> int:
    """D = channels x orientations x radii."""
    dp = params.descriptor
    return len(dp.channel_angles_deg) * dp.n_orientations * dp.n_radii
