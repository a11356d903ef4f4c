"""Per-part deformation of an exemplar onto a query (Chen et al., section 3.4).

Each rigid part's matched points give a least-squares similarity transform (Umeyama's closed form,
as in Mori and Malik), found inside a RANSAC whose inlier requirement is relaxed step by step after
a round of hypotheses all fail, "without presuming a fixed probability of inliers". A part whose
fit fails inherits its parent's transform; the root falls back to a fit over all points. Each
exemplar joint is then moved by the transforms of the parts it belongs to.

References
----------
.. [1] B. Chen, N. Nguyen, G. Mori. Human Pose Estimation with Rotated Geometric Blur.
.. [2] S. Umeyama. Least-squares estimation of transformation parameters between two point
       patterns. IEEE TPAMI 13(4):376-380, 1991.
.. [3] M. A. Fischler, R. C. Bolles. Random sample consensus. CACM 24(6):381-395, 1981.
.. [4] G. Mori, J. Malik. Recovering 3D human body configurations using shape contexts.
       IEEE TPAMI 28(7):1052-1062, 2006.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gbdb.errors import InputError
from gbdb.params import RansacParams
from gbdb.skeleton import Skeleton

#: The settings' defaults, shared (they are frozen).
_DEFAULTS = RansacParams()


@dataclass(frozen=True)
class Similarity:
    """``x -> scale * R(rotation) x + translation`` on (x, y) points.

    Attributes
    ----------
    scale : float
    rotation : float
        Radians; positive turns +x towards +y (clockwise on screen, where y points down).
    translation : (float, float)
    """

    scale: float = 1.0
    rotation: float = 0.0
    translation: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def identity(cls) -> Similarity:
        return cls()

    @classmethod
    def from_complex(cls, z: complex, t: complex) -> Similarity:
        """From ``x -> z x + t`` with points as complex numbers ``x + iy``."""
        return cls(float(abs(z)), float(np.angle(z)), (float(t.real), float(t.imag)))

    @property
    def matrix(self) -> np.ndarray:
        """The (2, 3) affine matrix ``[[a, -b, tx], [b, a, ty]]``, as ``cv2.warpAffine`` takes."""
        a = self.scale * math.cos(self.rotation)
        b = self.scale * math.sin(self.rotation)
        tx, ty = self.translation
        return np.array([[a, -b, tx], [b, a, ty]])

    def apply(self, xy: np.ndarray) -> np.ndarray:
        """Transform points.

        Parameters
        ----------
        xy : (N, 2) array_like

        Returns
        -------
        (N, 2) float64 ndarray
        """
        pts = np.asarray(xy, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise InputError(f"points must have shape (N, 2), got {pts.shape}")
        return pts @ self.matrix[:, :2].T + self.matrix[:, 2]

    def inverse(self) -> Similarity:
        z = self.scale * complex(math.cos(self.rotation), math.sin(self.rotation))
        if z == 0:
            raise InputError("a similarity of scale 0 has no inverse")
        t = complex(*self.translation)
        return Similarity.from_complex(1 / z, -t / z)


def _as_points(name: str, xy: np.ndarray) -> np.ndarray:
    pts = np.asarray(xy, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise InputError(f"{name} must have shape (N, 2), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise InputError(f"{name} must be finite")
    return pts


def _complex(xy: np.ndarray) -> np.ndarray:
    return xy[..., 0] + 1j * xy[..., 1]


def fit_similarity(
    src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None
) -> Similarity:
    """Least-squares similarity taking ``src`` onto ``dst`` (Umeyama 1991).

    In the plane, with points as complex numbers, Umeyama's closed form (rotation from the SVD of
    the covariance, with the reflection excluded) reduces to
    ``z = sum w conj(s - s0) (d - d0) / sum w |s - s0|^2`` about the weighted centroids ``s0`` and
    ``d0``, and ``t = d0 - z s0``.

    Parameters
    ----------
    src, dst : (N, 2) array_like
        Corresponding points, N >= 1.
    weights : (N,) array_like, optional
        Non-negative weights with a positive sum.

    Returns
    -------
    Similarity
        When the weighted source points all coincide, the rotation and scale are undetermined and
        the identity's are used (a pure translation).
    """
    s = _as_points("src", src)
    d = _as_points("dst", dst)
    if s.shape != d.shape or len(s) == 0:
        raise InputError(f"src and dst must be equal non-empty (N, 2), got {s.shape}, {d.shape}")
    if weights is None:
        w = np.ones(len(s))
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (len(s),) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
            raise InputError(f"weights must be ({len(s)},) non-negative with a positive sum")
    zs, zd = _complex(s), _complex(d)
    total = w.sum()
    s0, d0 = (w * zs).sum() / total, (w * zd).sum() / total
    cs, cd = zs - s0, zd - d0
    spread = float((w * (cs.real**2 + cs.imag**2)).sum())
    # Relative to the points' magnitude, so far-off but coincident points still count as one.
    size = max(float(np.abs(zs).max()), 1.0)
    z = complex((w * np.conj(cs) * cd).sum() / spread) if spread > 1e-24 * size**2 else 1.0 + 0j
    return Similarity.from_complex(z, complex(d0 - z * s0))


@dataclass(frozen=True)
class RansacResult:
    """Outcome of :func:`ransac_similarity`.

    Attributes
    ----------
    transform : Similarity or None
        The refitted transform, None when ``ok`` is False.
    inliers : (N,) bool ndarray
        Points within the tolerance of ``transform`` (all False on failure).
    ok : bool
    required_fraction : float
        The inlier fraction demanded when the fit was accepted, or the last one tried.
    """

    transform: Similarity | None
    inliers: np.ndarray
    ok: bool
    required_fraction: float


def _levels(params: RansacParams) -> list[float]:
    """Inlier requirements from the start down to the floor, in fixed steps."""
    start, floor, step = (
        params.start_inliers,
        params.min_inliers,
        params.step,
    )
    if not (0 < floor <= start <= 1 and step > 0):
        raise InputError(
            "RANSAC needs 0 < ransac_min_inliers <= ransac_start_inliers <= 1 and ransac_step > 0"
        )
    count = int(math.floor((start - floor) / step + 1e-9)) + 1
    return [round(start - k * step, 12) for k in range(count)]


def ransac_similarity(
    src: np.ndarray,
    dst: np.ndarray,
    *,
    inlier_tol: float,
    params: RansacParams = _DEFAULTS,
    rng: np.random.Generator | int | None = None,
    weights: np.ndarray | None = None,
) -> RansacResult:
    """A similarity from matches with outliers, relaxing the inlier requirement on failure.

    At each requirement ``f`` (``params.start_inliers`` down to
    ``params.min_inliers`` in steps of ``params.step``), ``params.trials``
    hypotheses are drawn from random pairs of points; the one with the most points within
    ``inlier_tol`` is accepted if they are at least ``f`` of all points, and is then refitted by
    least squares on its inliers until the inlier set stops changing. If no hypothesis reaches
    ``f``, the requirement drops a step; below the floor the fit fails.

    Parameters
    ----------
    src, dst : (N, 2) array_like
        Matched exemplar and query points.
    inlier_tol : float
        Largest residual of an inlier, in the units of ``dst``.
    params : RansacParams
    rng : numpy Generator, int or None
    weights : (N,) array_like, optional
        Weights of the least-squares refits (e.g. from match costs).

    Returns
    -------
    RansacResult
        ``ok`` is False when fewer than ``params.min_points`` points are given, the points
        coincide, or no requirement down to the floor is met.
    """
    s = _as_points("src", src)
    d = _as_points("dst", dst)
    if s.shape != d.shape:
        raise InputError(f"src and dst must have equal shapes, got {s.shape} and {d.shape}")
    if not (np.isfinite(inlier_tol) and inlier_tol > 0):
        raise InputError(f"inlier_tol must be positive, got {inlier_tol!r}")
    levels = _levels(params)
    rng = np.random.default_rng(rng)
    n = len(s)
    none = np.zeros(n, dtype=bool)
    if n < max(2, params.min_points):
        return RansacResult(None, none, False, levels[0])
    w = None if weights is None else np.asarray(weights, dtype=np.float64)
    zs, zd = _complex(s), _complex(d)
    scale = max(float(np.abs(zs - zs.mean()).max()), 1e-300)
    for level in levels:
        need = max(2, math.ceil(level * n - 1e-9))
        # Minimal samples: two distinct points fix a similarity, z = (d_j - d_i) / (s_j - s_i).
        i = rng.integers(0, n, size=params.trials)
        j = (i + rng.integers(1, n, size=params.trials)) % n
        ds = zs[j] - zs[i]
        usable = np.abs(ds) > 1e-12 * scale
        if not usable.any():
            continue
        i, j, ds = i[usable], j[usable], ds[usable]
        z = (zd[j] - zd[i]) / ds
        t = zd[i] - z * zs[i]
        residuals = np.abs(z[:, None] * zs[None, :] + t[:, None] - zd[None, :])
        counts = (residuals <= inlier_tol).sum(axis=1)
        best = int(counts.argmax())
        if counts[best] < need:
            continue
        inliers = residuals[best] <= inlier_tol
        # Refit on the inliers until they stop changing; the reported inliers are always those
        # of the returned transform.
        for _ in range(10):
            transform = fit_similarity(s[inliers], d[inliers], None if w is None else w[inliers])
            again = np.hypot(*(transform.apply(s) - d).T) <= inlier_tol
            settled = np.array_equal(again, inliers)
            inliers = again
            if settled or inliers.sum() < 2:
                break
        if inliers.sum() >= need:
            return RansacResult(transform, inliers, True, level)
    return RansacResult(None, none, False, levels[-1])


@dataclass(frozen=True)
class DeformResult:
    """Joints moved by the per-part transforms.

    Attributes
    ----------
    joints : (J, 2) float64 ndarray
        Deformed joints in template order (NaN where the exemplar joint was NaN).
    confidence : (J,) float64 ndarray
        In [0, 1]: the inlier fraction of the joint's parts times a match quality
        ``c0 / (c0 + mean inlier cost)``, ``c0`` the cost scale (0 where the joint was NaN).
    part_transforms : dict of str to Similarity
        The transform used for each part (its own, inherited, or the root's fallback).
    part_ok : dict of str to bool
        Whether the part's own RANSAC fit succeeded.
    inliers : (N,) bool ndarray
        Points within tolerance of their own part's transform.
    tol : float
        The inlier tolerance used.
    """

    joints: np.ndarray
    confidence: np.ndarray
    part_transforms: dict[str, Similarity]
    part_ok: dict[str, bool]
    inliers: np.ndarray = field(repr=False)
    tol: float = 0.0


def default_tolerance(dst: np.ndarray, params: RansacParams = _DEFAULTS) -> float:
    """``params.tol`` times the RMS radius of the query points about their centroid.

    For edge points of a whole person the RMS radius is within about 20 % of the person's scale
    (the square root of the silhouette's area), which ``ransac_tol`` is a fraction of.
    """
    d = _as_points("dst", dst)
    radius = float(np.sqrt(((d - d.mean(axis=0)) ** 2).sum(axis=1).mean())) if len(d) else 0.0
    if radius <= 0:
        raise InputError("cannot derive a tolerance from fewer than two distinct points")
    return params.tol * radius


def deform_joints(
    skeleton: Skeleton,
    joints_xy: np.ndarray,
    part_of_point: np.ndarray,
    src: np.ndarray,
    dst: np.ndarray,
    point_costs: np.ndarray,
    params: RansacParams = _DEFAULTS,
    rng: np.random.Generator | int | None = None,
    tol: float | None = None,
    cost_scale: float | None = None,
) -> DeformResult:
    """Move an exemplar's joints by per-part similarity transforms of its matched points.

    Parts are visited parents first. Each part's points are fitted by :func:`ransac_similarity`;
    a part that fails takes its parent's transform, and the root falls back to a RANSAC fit over
    all points, then to a least-squares fit over all points. A joint shared by several parts (the
    knee belongs to thigh and shin) is the average of their predictions weighted by each part's
    inlier count (the part's points within ``tol`` of the transform it uses), equal weights when
    all counts are zero.

    Parameters
    ----------
    skeleton : Skeleton
    joints_xy : (J, 2) array_like
        Exemplar joints in template order; NaN rows (unlabelled joints) stay NaN.
    part_of_point : (N,) int array_like
        Index into ``skeleton.parts`` of each matched point's part; -1 for none (such points
        count only in the root's fallback).
    src, dst : (N, 2) array_like
        Exemplar points and the query points they matched.
    point_costs : (N,) array_like
        Non-negative match cost of each point (e.g. its descriptor cost).
    params : RansacParams
    rng : numpy Generator, int or None
    tol : float, optional
        Inlier tolerance in query pixels; default :func:`default_tolerance`.
    cost_scale : float, optional
        The cost at which match quality is one half; default the median of ``point_costs``.

    Returns
    -------
    DeformResult
    """
    rng = np.random.default_rng(rng)
    joints = np.asarray(joints_xy, dtype=np.float64)
    n_joints = len(skeleton.joints)
    if joints.shape != (n_joints, 2):
        raise InputError(f"joints_xy must have shape ({n_joints}, 2), got {joints.shape}")
    s = _as_points("src", src)
    d = _as_points("dst", dst)
    n = len(s)
    if d.shape != s.shape or n == 0:
        raise InputError(f"src and dst must be equal non-empty (N, 2), got {s.shape}, {d.shape}")
    parts = np.asarray(part_of_point)
    if parts.shape != (n,) or not np.issubdtype(parts.dtype, np.integer):
        raise InputError(f"part_of_point must be an ({n},) integer array, got {parts.shape}")
    if parts.min() < -1 or parts.max() >= len(skeleton.parts):
        raise InputError(f"part_of_point must lie in -1..{len(skeleton.parts) - 1}")
    costs = np.asarray(point_costs, dtype=np.float64)
    if costs.shape != (n,) or not np.all(np.isfinite(costs)) or np.any(costs < 0):
        raise InputError(f"point_costs must be ({n},) finite and non-negative")
    tol = default_tolerance(d, params) if tol is None else float(tol)
    if not (np.isfinite(tol) and tol > 0):
        raise InputError(f"tol must be positive, got {tol!r}")
    c0 = float(np.median(costs)) if cost_scale is None else float(cost_scale)
    if not (np.isfinite(c0) and c0 >= 0):
        raise InputError(f"cost_scale must be non-negative, got {cost_scale!r}")

    transforms: dict[str, Similarity] = {}
    ok: dict[str, bool] = {}
    weight: dict[str, float] = {}
    quality: dict[str, float] = {}
    inliers = np.zeros(n, dtype=bool)
    for index, part in enumerate(skeleton.parts):
        mine = np.flatnonzero(parts == index)
        fit = ransac_similarity(s[mine], d[mine], inlier_tol=tol, params=params, rng=rng)
        ok[part.name] = fit.ok
        if fit.ok:
            assert fit.transform is not None
            transform = fit.transform
        elif part.parent is not None:
            transform = transforms[part.parent]
        else:
            everything = ransac_similarity(s, d, inlier_tol=tol, params=params, rng=rng)
            transform = everything.transform or fit_similarity(s, d)
        transforms[part.name] = transform
        good = np.hypot(*(transform.apply(s[mine]) - d[mine]).T) <= tol if len(mine) else mine
        inliers[mine] = good
        weight[part.name] = float(good.sum())
        if good.any():
            mean_cost = float(costs[mine][good].mean())
            match_quality = 1.0 if c0 + mean_cost == 0 else c0 / (c0 + mean_cost)
            quality[part.name] = float(good.mean()) * match_quality
        else:
            quality[part.name] = 0.0

    out = np.full((n_joints, 2), np.nan)
    confidence = np.zeros(n_joints)
    root = skeleton.root.name
    for k, name in enumerate(skeleton.joints):
        if not np.all(np.isfinite(joints[k])):
            continue
        owners = skeleton.joint_parts(name) or (root,)
        w = np.array([weight[p] for p in owners])
        if w.sum() == 0:
            w = np.ones(len(owners))
        w = w / w.sum()
        moved = np.array([transforms[p].apply(joints[k : k + 1])[0] for p in owners])
        out[k] = w @ moved
        confidence[k] = float(w @ np.array([quality[p] for p in owners]))
    return DeformResult(
        joints=out,
        confidence=np.clip(confidence, 0.0, 1.0),
        part_transforms=transforms,
        part_ok=ok,
        inliers=inliers,
        tol=tol,
    )
