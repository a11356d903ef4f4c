"""Descriptors of the mirrored image without recomputing them.

Flipping x sends a gradient channel at orientation phi to the one at pi - phi
(``|cos(phi) Ix + sin(phi) Iy|`` with ``Ix -> -Ix``) and a sampling direction a to pi - a. With
channels at 0, 45, 90 and 135 degrees and directions at multiples of 360 / O degrees both maps
are permutations, so the mirrored image's descriptor at the mirrored point is the stored one
with its entries reordered (up to the pixel grid's rounding).
"""

from __future__ import annotations

import numpy as np

from gbdb.errors import InputError
from gbdb.params import DEFAULT, DescriptorParams


def mirror_permutation(dp: DescriptorParams = DEFAULT.descriptor) -> np.ndarray:
    """Index array ``perm`` with ``mirrored = descriptors[:, perm]``, layout (channel, direction,
    radius).

    Raises
    ------
    InputError
        If the channel orientations are not closed under phi -> pi - phi.
    """
    angles = np.mod(np.asarray(dp.channel_angles_deg, float), 180.0)
    target = np.mod(180.0 - angles, 180.0)
    cmap = []
    for t in target:
        hit = np.flatnonzero(np.isclose(angles, t) | np.isclose(np.abs(angles - t), 180.0))
        if hit.size == 0:
            raise InputError("channel orientations are not symmetric: cannot mirror descriptors")
        cmap.append(int(hit[0]))
    n_o, n_r = dp.n_orientations, dp.n_radii
    if n_o % 2:
        raise InputError("an odd number of sampling directions cannot be mirrored exactly")
    omap = np.mod(n_o // 2 - np.arange(n_o), n_o)
    c = np.asarray(cmap)[:, None, None]
    o = omap[None, :, None]
    k = np.arange(n_r)[None, None, :]
    return ((c * n_o + o) * n_r + k).reshape(-1)


def mirror_descriptors(desc: np.ndarray, dp: DescriptorParams = DEFAULT.descriptor) -> np.ndarray:
    """(N, D) descriptors -> those of the left-right mirrored image at the mirrored points."""
    desc = np.asarray(desc)
    perm = mirror_permutation(dp)
    if desc.ndim != 2 or desc.shape[1] != len(perm):
        raise InputError(f"descriptors: expected shape (N, {len(perm)}), got {desc.shape}")
    return np.ascontiguousarray(desc[:, perm])
