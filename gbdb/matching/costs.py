"""Matching and distortion costs of a correspondence (Chen et al., sections 3.1 and 3.2).

The distortion of a pair of correspondences compares the exemplar offset ``r = p_j - p_i`` with the
query offset ``s = q_j' - q_i'``:

    D(r, s) = gamma * C_rot(r, s) + (1 - gamma) * C_sc(r, s)
    C_rot = (alpha_d / (|r| |s|) + beta_d) * |arccos(r . s / (|r| |s|))|      (equation 2)
    C_sc  = ||r| - |s|| / (|r| + |s|)                                          (equation 3)

Units. ``alpha_d / (|r| |s|)`` is not scale free: the paper measured offsets in pixels of its
images. Here offsets are divided by ``unit`` first, the length that counts as one pixel of
equation 2; the matcher passes ``unit = person_scale * IQPParams.distortion_unit`` so that the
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
from gbdb.params import IQPParams

#: The settings' defaults, shared (they are frozen).
_DEFAULTS = IQPParams()

#: Offsets shorter than this many units count as zero (degenerate).
_ZERO = 1e-9


def distortion_unit(person_scale: float, params: IQPParams = _DEFAULTS) -> float:
    """The length that counts as one pixel of equation 2, for a person of the given scale.

    Parameters
    ----------
    person_scale : float
        The person's scale in the coordinates of the offsets (e.g. the square root of the
        silhouette's area, in pixels).
    params : IQPParams

    Returns
    -------
    float
        ``person_scale * params.distortion_unit``.
    """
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
    accurate for small angles, where arccos of a rounded cosine loses half the digits; the
    arctangent is a polynomial accurate to 5.2e-8 rad (see ``_angle``).
    """
    if not (np.isfinite(unit) and unit > 0):
        raise InputError(f"unit must be a positive length, got {unit!r}")
    r = np.asarray(r, dtype=np.float64)
    s = np.asarray(s, dtype=np.float64)
    if r.shape[-1:] != (2,) or s.shape[-1:] != (2,):
        raise InputError(f"offsets must have shape (..., 2), got r {r.shape} and s {s.shape}")
    out = distortion_xy(
        r[..., 0] / unit,
        r[..., 1] / unit,
        s[..., 0] / unit,
        s[..., 1] / unit,
        gamma=gamma,
        alpha_d=alpha_d,
        beta_d=beta_d,
    )
    return np.asarray(out, dtype=np.float64)


def distortion_xy(
    rx: np.ndarray,
    ry: np.ndarray,
    sx: np.ndarray,
    sy: np.ndarray,
    *,
    gamma: float = 0.1,
    alpha_d: float = 10.0,
    beta_d: float = 1.0,
) -> np.ndarray:
    """:func:`distortion` on offset components already measured in units.

    Avoids stacking and slicing ``(..., 2)`` arrays, which on large arrays costs more than the
    arithmetic.

    Parameters
    ----------
    rx, ry, sx, sy : array_like
        Components of the exemplar and query offsets; broadcast together.

    Returns
    -------
    D : ndarray
        Broadcast shape, float64.
    """
    rx, ry, sx, sy = (np.asarray(v, dtype=np.float64) for v in (rx, ry, sx, sy))
    shape = np.broadcast_shapes(rx.shape, ry.shape, sx.shape, sy.shape)
    if not shape:
        # In-place ufuncs need arrays, and NumPy turns 0-d results into scalars.
        rx, ry, sx, sy = (v.reshape(1) for v in (rx, ry, sx, sy))
    # In-place arithmetic throughout: on the matcher's blocks every fresh temporary costs more
    # than the operation that fills it.
    nr = np.sqrt(rx * rx + ry * ry)
    ns = sx * sx
    ns += sy * sy
    np.sqrt(ns, out=ns)
    # Every operation below is symmetric in (r, s) in floating point too: products and sums of
    # two terms commute exactly, and |r x s| is the same either way round.
    dot = rx * sx
    dot += ry * sy
    cross = rx * sy
    cross -= ry * sx
    np.abs(cross, out=cross)
    return _combine(nr, ns, dot, cross, gamma, alpha_d, beta_d).reshape(shape)


def distortion_in_frame(
    r_length: np.ndarray,
    along: np.ndarray,
    across: np.ndarray,
    *,
    gamma: float = 0.1,
    alpha_d: float = 10.0,
    beta_d: float = 1.0,
) -> np.ndarray:
    """:func:`distortion` with the query offset given in the exemplar offset's frame.

    The matcher's pairwise blocks project every candidate onto each edge's direction once
    (``2 m`` projections per edge) and then need only differences for the ``m^2`` label pairs,
    which saves most of the arithmetic of :func:`distortion_xy`. The result equals
    :func:`distortion` to rounding (about 1e-13) but is not bitwise symmetric.

    Parameters
    ----------
    r_length : array_like
        ``|r|`` in units.
    along, across : array_like
        Components of ``s`` along ``r / |r|`` and across it (either sign), in units.

    Returns
    -------
    D : ndarray
        Broadcast shape, float64.
    """
    r_length, along, across = (np.asarray(v, dtype=np.float64) for v in (r_length, along, across))
    shape = np.broadcast_shapes(r_length.shape, along.shape, across.shape)
    if not shape:
        r_length, along, across = (v.reshape(1) for v in (r_length, along, across))
    across = np.abs(across)
    ns = along * along
    ns += across * across
    np.sqrt(ns, out=ns)
    # atan2(|r x s|, r . s) = atan2(|r| across, |r| along): the common factor |r| drops out.
    return _combine(r_length, ns, along, across, gamma, alpha_d, beta_d).reshape(shape)


def _combine(
    nr: np.ndarray,
    ns: np.ndarray,
    dot: np.ndarray,
    cross: np.ndarray,
    gamma: float,
    alpha_d: float,
    beta_d: float,
) -> np.ndarray:
    """D from the lengths and from any positive multiple of (r . s, |r x s|)."""
    out = _angle(dot, cross)
    # Rotation: (alpha_d / max(|r||s|, 1) + beta_d) * angle, the product floored at one unit^2.
    prefactor = nr * ns
    np.maximum(prefactor, 1.0, out=prefactor)
    np.divide(alpha_d, prefactor, out=prefactor)
    prefactor += beta_d
    out *= prefactor
    out *= gamma
    # Scaling: ||r| - |s|| / (|r| + |s|); the sum is positive unless the pair is degenerate,
    # and degenerate entries are overwritten below.
    scaling = nr - ns
    np.abs(scaling, out=scaling)
    total = nr + ns
    np.maximum(total, _ZERO, out=total)
    scaling /= total
    scaling *= 1.0 - gamma
    out += scaling
    degenerate = (nr < _ZERO) | (ns < _ZERO)
    if degenerate.any():
        out[np.broadcast_to(degenerate, out.shape)] = max_distortion(gamma, alpha_d, beta_d)
    return out


# Least-squares fit (on 40001 Chebyshev nodes of [0, 1], made for gbdb) of
# arctan(t) = t * (1 + c1 t^2 + c2 t^4 + ... + c7 t^14): the absolute error is below 5.2e-8 rad
# and the constant term is exactly 1, so small angles keep their relative accuracy.
_ATAN_COEFFS = (
    1.0,
    -0.33331610040921483,
    0.199618601406872,
    -0.13971536401963558,
    0.0978005073046554,
    -0.057569239158027266,
    0.02289398647863842,
    -0.004314273384245837,
)


def _angle(dot: np.ndarray, cross: np.ndarray) -> np.ndarray:
    """``arctan2(cross, dot)`` for ``cross >= 0``, in [0, pi], as a new array.

    NumPy's arctan2 is not vectorised and dominated the time of the matcher's pairwise blocks;
    this octant reduction and polynomial uses only vectorised arithmetic.
    """
    a = np.abs(dot)
    steep = cross > a
    t = np.minimum(a, cross)
    t /= np.maximum(np.maximum(a, cross), 1e-300)
    u = t * t
    angle = np.full_like(u, _ATAN_COEFFS[-1])
    for c in _ATAN_COEFFS[-2::-1]:
        angle *= u
        angle += c
    angle *= t
    # Undo the reductions without np.where (slow on large arrays): past 45 degrees the legs
    # swap, angle -> pi/2 - angle; past 90 degrees (negative dot) angle -> pi - angle.
    u = np.pi / 2 - 2.0 * angle
    u *= steep
    angle += u
    u = np.pi - 2.0 * angle
    u *= dot < 0
    angle += u
    return angle


def distortion_from_params(
    r: np.ndarray, s: np.ndarray, params: IQPParams = _DEFAULTS, *, unit: float = 1.0
) -> np.ndarray:
    """:func:`distortion` with ``gamma``, ``alpha_d`` and ``beta_d`` from ``params``."""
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
