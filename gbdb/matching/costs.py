"""Matching and distortion costs of a correspondence (Chen et al., sections 3.1 and 3.2).

The distortion of a pair of correspondences compares the exemplar offset ``r = p_j - p_i`` with the
query offset ``s = q_j' - q_i'``:

    D(r, s) = gamma * C_rot(r, s) + (1 - gamma) * C_sc(r, s)
    C_rot = (alpha_d / (|r| |s|) + beta_d) * |arccos(r . s / (|r| |s|))|      (equation 2)
    C_sc  = ||r| - |s|| / (|r| + |s|)                                          (equation 3)

Units. ``alpha_d / (|r| |s|)`` is not scale free: the paper measured offsets in pixels of its
images. Here offsets are divided by ``unit`` first, the length that counts as one pixel of
equation 2; the matcher passes ``unit = person_scale * MatchParams.distortion_unit`` so that the
costs mean the same for a person of any size in any image (see :func:`distortion_unit`).

Degenerate pairs. When either offset vanishes (two exemplar points matched to one query point, the
collapse the paper's arccos form is meant to punish, or two coincident exemplar points) the angle
is undefined; it is taken at its maximum pi, ``C_sc`` at its maximum 1, and ``|r| |s|`` is floored
at one unit squared, which is the largest value D takes anywhere (:func:`max_distortion`). Costs are
therefore finite, never NaN, and bounded.

References
----------
.. [1] B. Chen, N. Nguyen, G. Mori. Human Pose Estimation with Rotated Geometric Blur.
.. [2] A. C. Berg, T. L. Berg, J. Malik. Shape matching and object recognition using low
       distortion correspondences. CVPR 2005.
"""

from __future__ import annotations

import numpy as np

from gbdb.errors import InputError
from gbdb.params import MatchParams

#: Offsets shorter than this many units count as zero (degenerate).
_ZERO = 1e-9


def distortion_unit(person_scale: float, params: MatchParams | None = None) -> float:
    """The length that counts as one pixel of equation 2, for a person of the given scale.

    Parameters
    ----------
    person_scale : float
        The person's scale in the coordinates of the offsets (e.g. the square root of the
        silhouette's area, in pixels).
    params : MatchParams, optional

    Returns
    -------
    float
        ``person_scale * params.distortion_unit``.
    """
    params = params or MatchParams()
    if not (np.isfinite(person_scale) and person_scale > 0):
        raise InputError(f"person_scale must be a positive length, got {person_scale!r}")
    return float(person_scale) * params.distortion_unit


def max_distortion(gamma: float = 0.1, alpha_d: float = 10.0, beta_d: float = 1.0) -> float:
    """The largest value :func:`distortion` can take: the cost of a degenerate pair.

    Returns
    -------
    float
        ``gamma * (alpha_d + beta_d) * pi + (1 - gamma)``.
    """
    return gamma * (alpha_d + beta_d) * np.pi + (1.0 - gamma)


def distortion(
    r: np.ndarray,
    s: np.ndarray,
    *,
    gamma: float = 0.1,
    alpha_d: float = 10.0,
    beta_d: float = 1.0,
    unit: float = 1.0,
) -> np.ndarray:
    """Distortion cost D(r, s) of equations 2 and 3, symmetric and finite.

    Parameters
    ----------
    r, s : (..., 2) array_like
        Exemplar and query offset vectors; the leading shapes broadcast against each other.
    gamma : float
        Weight of the rotation cost against the scaling cost (paper: 0.1).
    alpha_d, beta_d : float
        Rotation cost ``alpha_d / (|r| |s|) + beta_d`` per radian (paper: 10 and 1).
    unit : float
        Length, in the offsets' coordinates, of one pixel of equation 2.

    Returns
    -------
    D : (...) float64 ndarray
        In ``[0, max_distortion(gamma, alpha_d, beta_d)]``; ``D(r, s) == D(s, r)`` exactly.

    Notes
    -----
    The angle is computed as ``arctan2(|r x s|, r . s)``, equal to the paper's arccos but
    accurate for small angles, where arccos of a rounded cosine loses half the digits.
    """
    if not (np.isfinite(unit) and unit > 0):
        raise InputError(f"unit must be a positive length, got {unit!r}")
    r = np.asarray(r, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)
    if r.shape[-1:] != (2,) or s.shape[-1:] != (2,):
        raise InputError(f"offsets must have shape (..., 2), got r {r.shape} and s {s.shape}")
    rx, ry = r[..., 0] / unit, r[..., 1] / unit
    sx, sy = s[..., 0] / unit, s[..., 1] / unit
    nr = np.hypot(rx, ry)
    ns = np.hypot(sx, sy)
    # Every operation below is symmetric in (r, s) in floating point too: products and sums of
    # two terms commute exactly, and |r x s| is the same either way round.
    dot = rx * sx + ry * sy
    cross = np.abs(rx * sy - ry * sx)
    angle = np.arctan2(cross, dot)
    prod = nr * ns
    total = nr + ns
    degenerate = (nr < _ZERO) | (ns < _ZERO)
    angle = np.where(degenerate, np.pi, angle)
    scaling = np.where(degenerate, 1.0, np.abs(nr - ns) / np.where(degenerate, 1.0, total))
    rotation = (alpha_d / np.maximum(prod, 1.0) + beta_d) * angle
    return gamma * rotation + (1.0 - gamma) * scaling


def distortion_from_params(
    r: np.ndarray, s: np.ndarray, params: MatchParams | None = None, *, unit: float = 1.0
) -> np.ndarray:
    """:func:`distortion` with ``gamma``, ``alpha_d`` and ``beta_d`` from ``params``."""
    params = params or MatchParams()
    return distortion(
        r, s, gamma=params.gamma, alpha_d=params.alpha_d, beta_d=params.beta_d, unit=unit
    )


def descriptor_cost(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geometric blur matching cost: the L2 distance between descriptors (section 3.1).

    Parameters
    ----------
    a : (n, d) array_like
        Exemplar descriptors (already rotated by theta for ``GBC_theta``).
    b : (k, d) array_like
        Query descriptors.

    Returns
    -------
    cost : (n, k) float64 ndarray
        ``cost[i, j] = |a_i - b_j|``.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise InputError(
            f"descriptors must be (n, d) and (k, d) with the same d, got {a.shape} and {b.shape}"
        )
    # |a|^2 + |b|^2 - 2 a.b is fast but cancels for near-equal descriptors; clipping at zero
    # keeps the square root real, and the error is far below the costs that decide a match.
    sq = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * (a @ b.T)
    return np.sqrt(np.maximum(sq, 0.0))
