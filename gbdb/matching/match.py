"""Match one query to one exemplar: seeding, correspondence, deformation (Chen et al. 3.3-3.4).

1. Descriptor costs between every exemplar point and every query point
   (:func:`gbdb.features.distance.descriptor_costs`).
2. Seeding (3.3.1): the initialiser subset P0 with its top ``m`` candidates, one IQP. Its
   matches put each exemplar point somewhere in the query (the median of its nearest seeds'
   offsets); the point's candidates are then the ``m`` best query points within the seed radius
   of that place. Restricting candidates to where a coarse alignment puts them is what keeps
   left and right limbs, front and back edges apart (``../shared/CALIBRATION.md``).
3. The correspondence IQP over all exemplar points with those candidates.
4. Deformation (3.4): per-part similarity transforms by relaxing RANSAC; joints moved by their
   parts' transforms, but never more than ``deform_guard`` of the person's height from where
   the whole-body alignment (the exemplar's silhouette box onto the query's, the upper body by
   the silhouettes' row middles) puts them: a part with few true matches otherwise throws its
   joints far off (``docs/architecture.md``). By default (``joint_transfer="local"``) a joint
   is moved not by its part's similarity but by the median offset of the RANSAC inliers near
   it (:func:`local_joints`).

The ranking combines the matches of one query (``retrieve.py``), and the estimate is the
per-joint weighted geometric median of the best few (``consensus.py``).

The refinement with per-part rotation (3.3.2) plugs in between 3 and 4 (``refine.py``).

Coordinates handed to the IQP are divided by each person's scale (the square root of the
silhouette's area), so the distortion compares shapes, not sizes, and one ``distortion_unit``
means the same for every pair.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from gbdb.features import ChannelStack
from gbdb.features.distance import descriptor_costs
from gbdb.featureset import Features
from gbdb.matching import iqp, neighbours
from gbdb.matching.centres import centre_upper_body
from gbdb.matching.deform import deform_joints, fit_similarity, ransac_similarity
from gbdb.params import DEFAULT, Params
from gbdb.silhouette import shape_overlap
from gbdb.skeleton import Skeleton

#: How a query's search area was found: a given silhouette, background subtraction against a
#: plate, GrabCut from a box, or none (the whole image).
Foreground = Literal["mask", "background", "box", "none"]


@dataclass
class Query:
    """A query image's features and what is known of its person.

    Attributes
    ----------
    features : Features (dense sampling)
    image : (H, W, 3) uint8
    mask : (H, W) bool or None, the search area (a given or estimated silhouette)
    foreground : Foreground, how the search area was found
    height : float
        The person's height in pixels (box height), for the seed radius.
    bbox : (x, y, w, h) of the person, or None
    shape_code : (96, 48) bool or None
        The box-normalised silhouette (``gbdb.silhouette.shape_code``) when the silhouette was
        given or GrabCut estimated it (ranked with less weight, ``RankingParams``); None for
        background subtraction (not measured) or no foreground, and then it does not rank.
    centres : (H,) float or None
        The silhouette's mean column on each row, averaged over a band of rows, in pixel
        coordinates (GrabCut's own silhouette for a box, not the wider search area;
        ``gbdb.matching.centres.row_centres``).
    box_detected : bool
        The box came from the person detector (a photo alone), not from a user: it is off
        the person by a few pixels, so the matches may move joints further from where the
        box's alignment puts them (``TransferParams.detected_deform_guard``).
    """

    features: Features
    image: np.ndarray
    mask: np.ndarray | None
    foreground: Foreground
    height: float
    bbox: tuple[float, float, float, float] | None = None
    shape_code: np.ndarray | None = None
    centres: np.ndarray | None = None
    box_detected: bool = False


@dataclass
class Exemplar:
    """What the matcher needs of one exemplar, as its loader handed it over.

    Attributes
    ----------
    id : int
    skeleton : Skeleton
    joints : (J, 2) float, NaN where absent or unlabelled
    features : Features
    point_parts : (N,) int, part index per point (-1 none)
    height : float, the person's box height in pixels
    mirrored : bool, whether this is the exemplar flipped left-right
    sequence : str or None
    image_size : (H, W) of the exemplar's image
    box : (x, y, w, h) of the silhouette, or None when unknown
    shape_code : (96, 48) bool, the box-normalised silhouette (``gbdb.silhouette.shape_code``),
        or None
    centres : (H,) float, the silhouette's middle column on each image row
        (``gbdb.matching.centres.row_centres``), or None when unknown
    rotations : callable or None
        ``rotations(params) -> ChannelStack``: the exemplar's channel stack for rotated
        descriptors (``gbdb.features.prepare_rotations``), built by the loader from the image
        as matched (flipped for a mirrored exemplar) and cached there; the refinement needs it.
    """

    id: int
    skeleton: Skeleton
    joints: np.ndarray
    features: Features
    point_parts: np.ndarray
    height: float
    mirrored: bool = False
    sequence: str | None = None
    image_size: tuple[int, int] = (0, 0)
    box: tuple[float, float, float, float] | None = None
    shape_code: np.ndarray | None = None
    centres: np.ndarray | None = None
    rotations: Callable[[Params], ChannelStack] | None = None


@dataclass
class MatchResult:
    """The outcome of matching one exemplar to a query.

    ``ok`` False with a ``reason`` when the match could not be made (expected failure is a
    value). ``joints`` are the exemplar's joints deformed onto the query, template order.
    """

    exemplar_id: int
    ok: bool
    reason: str = ""
    cost: float = float("inf")
    #: What results are ranked by (lower is better); see MatchParams.rank_*.
    score: float = float("inf")
    match_cost: float = float("nan")
    dist_cost: float = float("nan")
    joints: np.ndarray | None = None
    confidence: np.ndarray | None = None
    src: np.ndarray | None = None
    dst: np.ndarray | None = None
    inliers: np.ndarray | None = None
    point_parts: np.ndarray | None = None
    seeds_src: np.ndarray | None = None
    seeds_dst: np.ndarray | None = None
    part_rotations: dict[str, float] = field(default_factory=dict)
    part_ok: dict[str, bool] = field(default_factory=dict)
    #: (J,) bool, joints the part transforms would have moved past the guard, so they keep the
    #: whole-body position.
    guarded: np.ndarray | None = None
    #: IoU of the query's and the exemplar's box-normalised silhouettes (NaN without both).
    shape_overlap: float = float("nan")
    mirrored: bool = False
    timings: dict[str, float] = field(default_factory=dict)


def top_candidates(costs: np.ndarray, allowed: np.ndarray | None, m: int) -> np.ndarray:
    """Each row's ``m`` cheapest columns among the allowed ones (-1 where fewer exist).

    Parameters
    ----------
    costs : (N, M), allowed : (N, M) bool or None

    Returns
    -------
    (N, m) int, sorted by cost
    """
    c = costs if allowed is None else np.where(allowed, costs, np.inf)
    m_eff = min(m, c.shape[1])
    idx = np.argpartition(c, m_eff - 1, axis=1)[:, :m_eff]
    order = np.argsort(np.take_along_axis(c, idx, axis=1), axis=1)
    idx = np.take_along_axis(idx, order, axis=1)
    bad = ~np.isfinite(np.take_along_axis(c, idx, axis=1))
    idx = np.where(bad, -1, idx)
    if m_eff < m:
        idx = np.pad(idx, ((0, 0), (0, m - m_eff)), constant_values=-1)
    return idx


def build_problem(
    points: np.ndarray,
    query_points: np.ndarray,
    costs: np.ndarray,
    cand: np.ndarray,
    params: Params,
    *,
    extra: np.ndarray | None = None,
    theta: float = 0.0,
) -> iqp.IQPProblem:
    """An IQP over exemplar ``points`` (scale-normalised) with candidate indices ``cand``.

    Parameters
    ----------
    points : (n, 2) normalised exemplar coordinates
    query_points : (M, 2) normalised query coordinates
    costs : (n, M) descriptor costs
    cand : (n, m) int indices into the query points, -1 for none
    """
    mp = params.match.iqp
    safe = np.maximum(cand, 0)
    unary = np.take_along_axis(costs, safe, axis=1).astype(np.float64)
    unary[cand < 0] = np.inf
    coords = query_points[safe]
    edges = iqp.neighbour_graph(points, k=mp.n_neighbours, radius=mp.neighbour_radius)
    return iqp.IQPProblem(
        unary=unary,
        candidates=coords,
        points=points,
        edges=edges,
        extra=extra,
        theta=theta,
        unit=mp.distortion_unit,
        params=mp,
    )


def predict_positions(
    points: np.ndarray, seeds_src: np.ndarray, seeds_dst: np.ndarray, k: int
) -> np.ndarray:
    """Where each exemplar point lies in the query, from the seeds' matches.

    Each point is carried by the offsets of its ``k`` nearest seeds (in the exemplar) and the
    median of those predictions taken, which a few wrong seeds do not move.

    Parameters
    ----------
    points : (n, 2), seeds_src : (s, 2), seeds_dst : (s, 2), all scale-normalised

    Returns
    -------
    (n, 2) predicted normalised query positions
    """
    k = min(k, len(seeds_src))
    _, idx = neighbours.nearest(points, seeds_src, k)
    pred = seeds_dst[idx] + (points[:, None, :] - seeds_src[idx])
    return np.median(pred, axis=1)


def whole_body_map(
    exemplar: Exemplar,
    query: Query,
    src: np.ndarray,
    dst: np.ndarray,
    params: Params = DEFAULT,
    rng: np.random.Generator | int | None = 0,
):
    """One alignment of the whole person, from exemplar pixels to query pixels.

    With both silhouettes' boxes known, the exemplar's box is mapped onto the query's (a scale
    per axis and a shift): this alone places joints better on average than the per-part
    transforms, because it cannot be thrown by a part's outlier matches. Near the top of the person (above
    ``params.match.transfer.upper_body_centred`` of the box) x is carried instead about the two
    silhouettes' row middles, at the vertical scale, since the box's width follows the stride
    and the arms, not the head and shoulders (``gbdb.matching.centres``). Without a query
    silhouette, one similarity fitted by RANSAC to all matched points stands in for it.

    Parameters
    ----------
    src, dst : (N, 2) matched exemplar and query points, pixels

    Returns
    -------
    callable taking (K, 2) exemplar points to (K, 2) query points (NaN stays NaN)
    """
    qbox, ebox = query.bbox, exemplar.box
    if query.mask is not None and qbox is not None and ebox is not None:
        ex, ey, ew, eh = ebox
        qx, qy, qw, qh = qbox
        sx, sy = qw / max(ew, 1e-6), qh / max(eh, 1e-6)
        upper = params.match.transfer.upper_body_centred
        centred = query.centres is not None and exemplar.centres is not None

        def by_box(xy: np.ndarray) -> np.ndarray:
            out = np.stack([(xy[:, 0] - ex) * sx + qx, (xy[:, 1] - ey) * sy + qy], axis=1)
            if not centred:
                return out
            ramp = params.match.transfer.centre_ramp
            return centre_upper_body(
                xy, out, ebox, exemplar.centres, query.centres, sy, upper, ramp
            )

        return by_box
    tol = params.match.ransac.tol * max(query.features.scale, 1e-6)
    fit = ransac_similarity(src, dst, inlier_tol=tol, params=params.match.ransac, rng=rng)
    transform = fit.transform if fit.ok else fit_similarity(src, dst)
    return transform.apply


def local_joints(
    joints: np.ndarray,
    base: np.ndarray,
    src: np.ndarray,
    dst: np.ndarray,
    base_of_src: np.ndarray,
    inliers: np.ndarray,
    radius: float,
    limit: float,
    min_points: int = 3,
) -> tuple[np.ndarray, np.ndarray]:
    """Joints carried by how their own neighbourhood's matches moved.

    Each joint starts at its whole-body position and moves by the median offset, from the
    whole-body positions to the matched query points, of the RANSAC inliers within ``radius``
    of it in the exemplar. A translation of a few nearby matches does not swing a limb's end
    the way a part's similarity fitted to few true matches does.

    Parameters
    ----------
    joints : (J, 2) exemplar joints, NaN where unlabelled
    base : (J, 2) their whole-body positions in the query
    src, dst : (N, 2) matched exemplar and query points
    base_of_src : (N, 2) the whole-body positions of ``src``
    inliers : (N,) bool, the matches the part transforms explain
    radius : exemplar pixels around a joint whose matches count
    limit : the largest move (query pixels) that is believed; past it the joint stays
    min_points : fewest matches that may move a joint

    Returns
    -------
    joints : (J, 2) in the query
    held : (J,) bool, joints left at the whole-body position
    """
    out = base.copy()
    held = np.ones(len(joints), bool)
    offsets = dst - base_of_src
    for j, xy in enumerate(joints):
        if not np.isfinite(xy).all():
            continue
        near = inliers & (np.hypot(*(src - xy).T) < radius)
        if near.sum() < min_points:
            continue
        move = np.median(offsets[near], axis=0)
        if np.hypot(*move) <= limit:
            out[j] = base[j] + move
            held[j] = False
    return out, held


def match_exemplar(
    query: Query,
    exemplar: Exemplar,
    params: Params = DEFAULT,
    rng: np.random.Generator | int | None = 0,
    refine=None,
) -> MatchResult:
    """Match one exemplar to a query and carry its joints over.

    Parameters
    ----------
    query : Query
    exemplar : Exemplar
    params : Params
    rng : seed of the RANSAC sampling (results are deterministic given it)
    refine : callable, optional
        ``refine(context) -> (labels, cand, part_rotations, result)`` run after the global IQP (the
        chain-wise refinement of section 3.3.2); None keeps the global correspondence.

    Returns
    -------
    MatchResult
    """
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    qf, ef = query.features, exemplar.features
    res = MatchResult(exemplar.id, ok=False, mirrored=exemplar.mirrored)
    if qf.empty:
        res.reason = "the query has no edge points"
        return res
    if ef.empty:
        res.reason = f"exemplar {exemplar.id} has no sample points"
        return res
    if not np.isfinite(exemplar.joints).any():
        res.reason = f"exemplar {exemplar.id} has no labelled joints"
        return res
    mp = params.match
    m = mp.seeding.n_candidates
    qs = max(qf.scale, 1e-6)
    es = max(ef.scale, 1e-6)
    # Normalised coordinates: offsets in units of each person's scale.
    q_xy = qf.xy.astype(np.float64) / qs
    e_xy = ef.xy.astype(np.float64) / es

    costs = descriptor_costs(ef.descriptors, qf.descriptors)
    timings["costs"] = time.perf_counter() - t0

    # 1. Seeding: P0 with its top m candidates anywhere in the query.
    t = time.perf_counter()
    p0 = ef.initial if len(ef.initial) else np.arange(len(ef.xy))
    cand0 = top_candidates(costs[p0], None, m)
    seed_problem = build_problem(e_xy[p0], q_xy, costs[p0], cand0, params)
    seed = iqp.solve_iqp(seed_problem)
    seeds_dst = q_xy[cand0[np.arange(len(p0)), seed.labels]]
    seeds_src = e_xy[p0]
    timings["seeding"] = time.perf_counter() - t

    # 2. Candidates from the seeded regions.
    t = time.perf_counter()
    pred = predict_positions(e_xy, seeds_src, seeds_dst, mp.seeding.n_predicting_seeds)
    radius = mp.seeding.seed_radius * max(query.height, 1.0) / qs
    d2 = ((pred[:, None, :] - q_xy[None, :, :]) ** 2).sum(axis=2)
    allowed = d2 <= radius**2
    # A point with too few query points in its region also gets its nearest ones.
    k_near = min(3, d2.shape[1])
    nearest = np.argpartition(d2, k_near - 1, axis=1)[:, :k_near]
    np.put_along_axis(allowed, nearest, True, axis=1)
    cand = top_candidates(costs, allowed, m)
    problem = build_problem(e_xy, q_xy, costs, cand, params)
    # With a refinement to follow, which re-solves every part, the global correspondence is
    # only its starting point and the ranking's cost: the faster ICM serves as well there.
    method = mp.refine.method if refine is not None else None
    result = iqp.solve_iqp(problem, method)
    labels = result.labels
    timings["correspondence"] = time.perf_counter() - t

    part_rotations: dict[str, float] = {}
    if refine is not None:
        t = time.perf_counter()
        labels, cand, part_rotations, result = refine(
            {
                "query": query,
                "exemplar": exemplar,
                "params": params,
                "costs": costs,
                "e_xy": e_xy,
                "q_xy": q_xy,
                "allowed": allowed,
                "cand": cand,
                "labels": labels,
                "result": result,
            }
        )
        timings["refinement"] = time.perf_counter() - t

    # 3. Deformation.
    t = time.perf_counter()
    chosen = cand[np.arange(len(labels)), labels]
    src = ef.xy.astype(np.float64)
    dst = qf.xy[chosen].astype(np.float64)
    point_costs = costs[np.arange(len(labels)), chosen].astype(np.float64)
    deformed = deform_joints(
        exemplar.skeleton,
        exemplar.joints,
        exemplar.point_parts.astype(np.int64),
        src,
        dst,
        point_costs,
        params=mp.ransac,
        rng=rng,
        tol=mp.ransac.tol * qs,
        # Match quality is judged against the match's own typical cost, floored so that a near
        # perfect match (costs near zero, e.g. the same image) is not judged against nothing.
        cost_scale=max(float(np.median(point_costs)), mp.transfer.min_cost_scale),
    )
    # The whole-body alignment, and the guard on how far a part may move a joint from it.
    to_query = whole_body_map(exemplar, query, src, dst, params, rng)
    base = to_query(exemplar.joints)
    guard = mp.transfer.detected_deform_guard if query.box_detected else mp.transfer.deform_guard
    limit = guard * max(query.height, 1.0)
    if mp.transfer.method == "local":
        e_height = exemplar.box[3] if exemplar.box is not None else exemplar.height
        joints, guarded = local_joints(
            exemplar.joints,
            base,
            src,
            dst,
            to_query(src),
            deformed.inliers,
            mp.transfer.local_radius * max(e_height, 1.0),
            limit,
        )
    else:
        guarded = np.linalg.norm(deformed.joints - base, axis=1) > limit
        joints = np.where(guarded[:, None], base, deformed.joints)
    timings["deformation"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t0
    res.ok = True
    res.cost = float(result.cost)
    res.match_cost = float(result.match_cost)
    res.dist_cost = float(result.dist_cost)
    res.joints = joints
    res.confidence = deformed.confidence
    res.guarded = guarded
    res.src, res.dst = src, dst
    res.inliers = deformed.inliers
    res.point_parts = exemplar.point_parts
    res.seeds_src = ef.xy[p0].astype(np.float64)
    res.seeds_dst = seeds_dst * qs
    res.part_rotations = part_rotations
    res.part_ok = deformed.part_ok
    res.timings = timings
    conf = deformed.confidence[np.isfinite(exemplar.joints).all(axis=1)]
    if query.shape_code is not None and exemplar.shape_code is not None:
        res.shape_overlap = shape_overlap(query.shape_code, exemplar.shape_code)
    rk = mp.ranking
    shape_weight = rk.shape_weight if query.foreground == "mask" else rk.estimated_shape_weight
    res.score = float(
        result.match_cost
        + rk.dist_weight * result.dist_cost
        - rk.confidence_weight * (float(conf.mean()) if conf.size else 0.0)
        - shape_weight * (res.shape_overlap if math.isfinite(res.shape_overlap) else 0.0)
    )
    return res
