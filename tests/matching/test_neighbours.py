"""The matcher's nearest-neighbour search: the same neighbours, distances and order as a k-d
tree (SciPy's, the oracle), ties included, and the radius convention of ``cKDTree.query``."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from gbdb.matching.neighbours import nearest


@settings(max_examples=150, deadline=None)
@given(
    n=st.integers(0, 60),
    s=st.integers(1, 60),
    k_frac=st.floats(0.0, 1.0),
    grid=st.booleans(),
    radius=st.one_of(st.just(np.inf), st.floats(0.05, 3.0)),
    seed=st.integers(0, 2**31),
)
def test_matches_a_kd_tree(n, s, k_frac, grid, radius, seed):
    rng = np.random.default_rng(seed)
    q, p = rng.normal(size=(n, 2)), rng.normal(size=(s, 2))
    if grid:  # many equal distances
        q, p = np.round(q * 2) / 2, np.round(p * 2) / 2
    k = 1 + int(k_frac * (s - 1))
    d_ref, i_ref = cKDTree(p).query(q, k=k, distance_upper_bound=radius)
    d_ref, i_ref = np.asarray(d_ref).reshape(n, k), np.asarray(i_ref).reshape(n, k)
    dist, idx = nearest(q, p, k, radius)
    assert dist.shape == idx.shape == (n, k)
    np.testing.assert_allclose(dist, d_ref, rtol=1e-12, atol=1e-12)
    assert (dist[:, 1:] >= dist[:, :-1]).all()
    # Ties may come out in another order than the tree's, so each index is checked on its own:
    # distinct sites, at the distance reported; below the k-th distance, the tree's very sites.
    far = np.isinf(dist)
    for row in range(n):
        near = idx[row][~far[row]]
        assert len(set(near.tolist())) == len(near)
        np.testing.assert_allclose(
            np.hypot(*(p[near] - q[row]).T), dist[row][~far[row]], rtol=1e-12, atol=1e-12
        )
        kth = dist[row, -1]
        assert set(idx[row][dist[row] < kth].tolist()) == set(i_ref[row][d_ref[row] < kth].tolist())
    assert (idx[far] == s).all() and (idx[~far] < s).all()


def test_exact_without_ties():
    rng = np.random.default_rng(4)
    q, p = rng.normal(size=(200, 2)), rng.normal(size=(120, 2))
    d_ref, i_ref = cKDTree(p).query(q, k=9)
    dist, idx = nearest(q, p, 9)
    np.testing.assert_array_equal(idx, i_ref)
    np.testing.assert_allclose(dist, d_ref, rtol=1e-12)


def test_refuses_bad_k_and_points():
    p = np.zeros((3, 2))
    with pytest.raises(ValueError, match="k must be"):
        nearest(p, p, 4)
    with pytest.raises(ValueError, match="finite"):
        nearest(np.array([[np.nan, 0.0]]), p, 1)
