"""Where descriptors are computed: points spread evenly along the edges of the foreground.

Chen et al. (section 3.3) sample "evenly on the edge map obtained from Canny edge detection and
background subtraction", more densely for the query. Here the Canny edges of the normalised crop,
restricted to the dilated silhouette, are thinned by farthest point sampling: each new point is the
edge pixel farthest from those already chosen, which spaces the points evenly along the edges and
keeps a minimum distance between them. Any prefix of a farthest point order is itself spread evenly,
so the initialiser subset P0 (section 3.3.1) is simply the first points of the order.

References
----------
.. [1] B. Chen, N. Nguyen, G. Mori. Human Pose Estimation with Rotated Geometric Blur.
.. [2] Y. Eldar, M. Lindenbaum, M. Porat, Y. Y. Zeevi. The farthest point strategy for progressive
       image sampling. IEEE Trans. Image Processing 6(9), 1997.
"""

from __future__ import annotations

import cv2
import numpy as np

from gbdb.params import SamplingParams


def edge_map(grey: np.ndarray, support: np.ndarray, sp: SamplingParams) -> np.ndarray:
    """Canny edges inside the support.

    Parameters
    ----------
    grey : (h, w) uint8 ndarray
    support : (h, w) bool ndarray
    sp : SamplingParams

    Returns
    -------
    edges : (h, w) bool ndarray
    """
    if grey.size == 0:
        return np.zeros(grey.shape, bool)
    e = cv2.Canny(grey, sp.canny_low, sp.canny_high, L2gradient=True)
    return (e > 0) & support


def farthest_point_order(
    xy: np.ndarray, n: int, *, min_distance: float = 0.0, rng=None
) -> np.ndarray:
    """Farthest point sampling.

    Parameters
    ----------
    xy : (E, 2) float ndarray
        Candidate points.
    n : int
        At most this many are chosen.
    min_distance : float
        Stop early once no candidate is farther than this from the chosen ones.
    rng : numpy.random.Generator, int or None
        Picks the first point; the rest follows deterministically.

    Returns
    -------
    order : (K,) int64 ndarray
        Indices into ``xy``, K <= n; every prefix is spread evenly.
    """
    e = len(xy)
    n = min(int(n), e)
    if n <= 0:
        return np.zeros(0, np.int64)
    rng = np.random.default_rng(rng)
    # Points as complex numbers: one subtraction and one abs per step give every distance to the
    # new point, and this loop is the whole cost of sampling (numpy call overhead dominates).
    z = np.asarray(xy[:, 0], np.float32) + 1j * np.asarray(xy[:, 1], np.float32)
    z = z.astype(np.complex64)
    order = np.empty(n, np.int64)
    i = int(rng.integers(e))
    order[0] = i
    d = np.abs(z - z[i])
    buf = np.empty_like(z)
    dist = np.empty_like(d)
    k = 1
    while k < n:
        i = int(d.argmax())
        if d[i] < min_distance or d[i] == 0:
            break
        order[k] = i
        k += 1
        np.subtract(z, z[i], out=buf)
        np.abs(buf, out=dist)
        np.minimum(d, dist, out=d)
    return order[:k]


def sample_edge_points(edges: np.ndarray, n: int, sp: SamplingParams, *, rng=None) -> np.ndarray:
    """Up to ``n`` points spread evenly along the edges.

    Parameters
    ----------
    edges : (h, w) bool ndarray
    n : int
    sp : SamplingParams
        ``min_distance`` (crop pixels) is used.
    rng : numpy.random.Generator, int or None

    Returns
    -------
    xy : (K, 2) float64 ndarray
        Pixel centres ``(col + 0.5, row + 0.5)`` in crop coordinates, in farthest point order.
    """
    rows, cols = np.nonzero(edges)
    if len(rows) == 0:
        return np.zeros((0, 2))
    xy = np.stack([cols + 0.5, rows + 0.5], axis=1)
    order = farthest_point_order(xy, n, min_distance=sp.min_distance, rng=rng)
    return xy[order]
