"""The descriptor cost: the L2 distance between descriptors scaled to unit length.

Chen et al. (section 3.1) compare geometric blur descriptors by their L2 distance, the exemplar's
pre-rotated by theta. Scaled to unit length first, a descriptor's cost does not depend on how much
edge its region holds, and ``|a - b| = sqrt(2 - 2 a.b)`` turns every cost of a query into one
matrix product. Every stage that compares descriptors (the prefilter, the global match, the
refinement's rotated costs) goes through :func:`unit_rows` and :func:`unit_costs`, so their costs
are on one scale.

References
----------
.. [1] B. Chen, N. Nguyen, G. Mori. Human Pose Estimation with Rotated Geometric Blur.
.. [2] A. C. Berg, T. L. Berg, J. Malik. Shape matching and object recognition using low
       distortion correspondences. CVPR 2005.
"""

from __future__ import annotations

import numpy as np

from gbdb.errors import InputError

_EPS = np.float32(1e-6)


def unit_rows(d: np.ndarray) -> np.ndarray:
    """Descriptors scaled to unit length along the last axis; zero rows stay zero.

    Parameters
    ----------
    d : (..., D) float

    Returns
    -------
    (..., D) float32
    """
    d = np.asarray(d, np.float32)
    return d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), _EPS)


def unit_costs(similarity: np.ndarray) -> np.ndarray:
    """Normalised L2 costs ``sqrt(2 - 2 s)`` from cosines between unit descriptors, in [0, 2].

    Rounding can push a cosine of identical descriptors past one; the cost is then zero.
    """
    return np.sqrt(np.maximum(2.0 - 2.0 * similarity, 0.0))


def descriptor_costs(exemplar_desc: np.ndarray, query_desc: np.ndarray) -> np.ndarray:
    """The cost of every exemplar point to every query point.

    Parameters
    ----------
    exemplar_desc : (N, D), query_desc : (M, D)

    Returns
    -------
    (N, M) float32 in [0, 2]
    """
    return unit_costs(unit_rows(exemplar_desc) @ unit_rows(query_desc).T)


def gb_costs(
    rotated: np.ndarray,
    query_desc: np.ndarray,
    candidates: np.ndarray,
    *,
    normalised: bool = True,
) -> np.ndarray:
    """Costs of exemplar points, rotated by each angle, against their candidate query points.

    Parameters
    ----------
    rotated : (T, N, D) float ndarray
        Exemplar descriptors at T angles (:func:`gbdb.features.rotated_descriptors`).
    query_desc : (M, D) float ndarray
        Query descriptors.
    candidates : (N, k) int ndarray
        For each exemplar point, indices into ``query_desc``; a negative index is padding and
        costs ``inf``.
    normalised : bool
        Compare descriptors scaled to unit length (costs in [0, 2], independent of how much edge
        a region holds) rather than raw L2.

    Returns
    -------
    costs : (T, N, k) float32 ndarray
        ``costs[t, i, j]`` = L2 distance between exemplar point i's descriptor rotated by theta_t
        and the descriptor of query point ``candidates[i, j]``; a transposed view of (N, k, T)
        memory.
    """
    rotated = np.asarray(rotated, dtype=np.float32)
    query_desc = np.asarray(query_desc, dtype=np.float32)
    candidates = np.asarray(candidates)
    if rotated.ndim != 3:
        raise InputError(f"rotated: expected shape (T, N, D), got {rotated.shape}")
    t, n, d = rotated.shape
    if query_desc.ndim != 2 or query_desc.shape[1] != d:
        raise InputError(f"query_desc: expected shape (M, {d}), got {query_desc.shape}")
    if candidates.ndim != 2 or candidates.shape[0] != n:
        raise InputError(f"candidates: expected shape ({n}, k), got {candidates.shape}")
    if not np.issubdtype(candidates.dtype, np.integer):
        raise InputError(f"candidates: expected integer indices, got {candidates.dtype}")
    m = len(query_desc)
    if candidates.size and candidates.max() >= m:
        raise InputError(f"candidates: index {candidates.max()} out of range for {m} query points")
    k = candidates.shape[1]
    if t == 0 or n == 0 or k == 0:
        return np.zeros((t, n, k), np.float32)
    pad = candidates < 0
    safe = np.where(pad, 0, candidates) if pad.any() else candidates
    na = np.sqrt(np.einsum("tnd,tnd->nt", rotated, rotated))  # (N, T)
    nq = np.sqrt(np.einsum("md,md->m", query_desc, query_desc))  # (M,)
    if normalised:
        # Unit query rows once (M is small); the exemplar side is divided after the product.
        # A zero descriptor (no edges in reach) stays zero instead of dividing by zero.
        dq = np.maximum(nq, _EPS)
        query_desc = query_desc / dq[:, None]
        da = np.maximum(na, _EPS)
        sa, ea, eb = -2.0 / da, (na / da) ** 2, ((nq / dq) ** 2)[safe]
    else:
        sa, ea, eb = np.full_like(na, -2.0), na**2, (nq**2)[safe]
    qb = query_desc[safe]  # (N, k, D)
    # One batched product over points: (N, k, D) @ (N, D, T) -> (N, k, T).
    # No copy of the transposed operand: BLAS reads it in place (faster than copying it first).
    sq = np.matmul(qb, rotated.transpose(1, 2, 0))
    # |a - b|^2 = |a|^2 + |b|^2 - 2 a.b, in place on the (N, k, T) block.
    sq *= sa[:, None, :]
    sq += ea[:, None, :]
    sq += eb[:, :, None]
    np.maximum(sq, 0.0, out=sq)  # rounding can dip below zero for identical descriptors
    cost = np.sqrt(sq, out=sq).transpose(2, 0, 1)  # (T, N, k)
    if pad.any():
        cost[:, pad] = np.inf
    # A (T, N, k) view of the (N, k, T) block: copying it out would cost more than the sums.
    return cost
