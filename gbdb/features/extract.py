"""Features of one image: sample points, their descriptors and the initialiser subset.

This is what an exemplar stores when it is added and what a query computes once: the unrotated
descriptors at points sampled along the foreground's edges. Rotated descriptors are read at match
time from :func:`gbdb.features.prepare_rotations` (see ``benchmarks/README.md`` for why they are not
stored).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from gbdb.errors import InputError
from gbdb.features import blur, channels, sampling
from gbdb.params import DEFAULT, Params, descriptor_hash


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


def empty_features(scale: float, param_hash: str, *, dim: int = 192) -> Features:
    """A Features with no points."""
    return Features(
        np.zeros((0, 2), np.float32),
        np.zeros((0, dim), np.float32),
        np.zeros(0, np.int64),
        float(scale),
        param_hash,
    )
