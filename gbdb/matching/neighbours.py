"""Exact k nearest neighbours among a few hundred 2-D points, by one distance matrix.

The matcher's neighbour searches (the IQP's neighbour graph, the seeds that carry each point)
run over one person's sample points: at most a few hundred sites and queries. At that size a
full squared-distance matrix and ``argpartition`` cost well under a millisecond, and they spare
every fresh process importing a k-d tree (SciPy's spatial package and its sparse dependencies
take about 0.4 s to import, a tenth of a one-shot ``gbdb match``).
"""

from __future__ import annotations

import numpy as np


def nearest(
    queries: np.ndarray, sites: np.ndarray, k: int, radius: float = np.inf
) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` nearest sites of each query point, nearest first.

    Parameters
    ----------
    queries : (n, 2) float
    sites : (s, 2) float, s >= 1
    k : int
        Neighbours per query, at most ``s``.
    radius : float
        Sites at this distance or farther are not neighbours: their distance is ``inf`` and
        their index ``s`` (the convention of SciPy's ``cKDTree.query``).

    Returns
    -------
    dist : (n, k) float64
        Euclidean distances, ascending along each row.
    idx : (n, k) int64
        Indices into ``sites``.
    """
    q = np.asarray(queries, dtype=np.float64).reshape(-1, 2)
    s = np.asarray(sites, dtype=np.float64).reshape(-1, 2)
    if not 1 <= k <= len(s):
        raise ValueError(f"k must be within 1..{len(s)}, got {k}")
    if not (np.isfinite(q).all() and np.isfinite(s).all()):
        raise ValueError("points must be finite")
    # Per coordinate, not through an (n, s, 2) difference array: a third of the time.
    d2 = np.square(q[:, 0, None] - s[None, :, 0]) + np.square(q[:, 1, None] - s[None, :, 1])
    # The k-th smallest distance of each row by a partition of values (several times faster
    # than ``argpartition``), then only the entries within it sorted: row, distance, index.
    kth = np.partition(d2, k - 1, axis=1)[:, k - 1]
    rows, cols = np.nonzero(d2 <= kth[:, None])
    vals = d2[rows, cols]
    order = np.lexsort((cols, vals, rows))
    counts = np.bincount(rows, minlength=len(q))
    starts = np.cumsum(counts) - counts
    take = order[starts[:, None] + np.arange(k)]
    idx = cols[take].astype(np.int64)
    dist = np.sqrt(vals[take])
    far = ~(dist < radius)
    dist[far] = np.inf
    idx[far] = len(s)
    return dist, idx
