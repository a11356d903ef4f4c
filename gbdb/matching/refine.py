"""Chain-wise refinement of a correspondence with a rotation per body part (Chen et al. 3.3.2).

Seeding and the global IQP match every exemplar point with unrotated descriptors, which fail
where a limb of the query is turned against the exemplar's (figure 2 of the paper). The
refinement walks the skeleton's part tree, parents before children:

1. The root part (the torso) at ``theta = 0``: an IQP over its points with their top ``m``
   candidates within the seeded regions.
2. Every other part ``b`` once its parent is matched: for each trial angle ``theta`` of the
   rotation grid (``rotation_step_deg``) within ``rotation_window_deg`` of the parent's angle,
   each point's ``m`` candidates are chosen afresh within its seeded region by the cost of its
   descriptor rotated by ``theta``, ``GBC_theta``, and the part's IQP is solved with

       cost_b(theta) = alpha * GBC_theta + (1 - alpha) * (D_b + Cs_b)

   where ``D_b`` is the distortion within the part measured with ``theta`` undone, so the
   distortion does not fight the rotation, and ``Cs_b`` the consistency with the parts already
   matched along the chain (its ancestors), a linear term since those are fixed. The angle of
   the lowest cost is kept, with its labelling.

The chains are the root-to-leaf paths of the template's part tree (``Skeleton.chains``), found
from each part's parent, never from part names. Parts of one depth depend only on their
ancestors, so all of them and all their trial angles are solved together
(:func:`gbdb.matching.iqp.solve_many`): three batched solves for the usual arms and legs.

Rotation convention: ``theta`` is the rotation of the query's part relative to the exemplar's,
``y = R(theta) x`` in x-right, y-down pixel coordinates (positive turns +x towards +y, clockwise
on screen). ``gbdb.features.rotated_descriptors`` at ``theta`` gives the exemplar's descriptor as
if its image were turned by ``theta``, which is what the query shows; ``IQPProblem(theta=...)``
undoes the same rotation on query offsets.

Pairs of points on different parts (the neighbour graph's edges across a joint) are measured with
the mean of the two parts' angles undone: a pair straddling a hinge turned by ``delta`` then
keeps a residual of ``delta / 2`` on either side, the least any single angle leaves.

Speed. A lower bound of each trial's objective (every point's best descriptor plus consistency
term alone) screens the angles: only the ``RefineParams.keep_trials`` lowest get the IQP. The
winner of the full search is usually the lowest bound's angle and nearly always among the
lowest few; the default keeps one (the bound picks the angle, the IQP then solves the part at
it). ``RefineParams.articulated`` also lets a limb's points match where the limb turned about
its joint puts them (off by default).

Ranking. By default the match keeps the global IQP's cost terms (``RefineParams.rank_cost``):
turning limbs lowers the cost of a poor exemplar as much as a good one's, so refined costs pick
worse exemplars. The refined cost, when asked for, has the global IQP's
form, ``alpha * C_match + (1 - alpha) * C_dist`` with means over points and over the edges of the
same neighbour graph (:func:`chain_cost`), so it is on the unrefined matches' scale; with every
angle 0 the two agree.

References
----------
.. [1] B. Chen, N. Nguyen, G. Mori. Human Pose Estimation with Rotated Geometric Blur.
.. [2] A. C. Berg, T. L. Berg, J. Malik. Shape matching and object recognition using low
       distortion correspondences. CVPR 2005.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from gbdb.errors import InputError
from gbdb.features import ChannelStack, rotated_descriptors
from gbdb.features.distance import unit_costs, unit_rows
from gbdb.matching import iqp
from gbdb.matching.costs import distortion_xy
from gbdb.params import IQPParams, MatchParams, Params, RefineParams


@dataclass(frozen=True)
class PartMatch:
    """The refinement's outcome for one part.

    Attributes
    ----------
    name : str
    theta : float
        Rotation of the query's part relative to the exemplar's, radians.
    rows : (n_b,) int ndarray
        The part's exemplar points.
    cand : (n_b, m) int ndarray
        Candidate query points at ``theta`` (-1 for none).
    labels : (n_b,) int ndarray
        Chosen candidate per point.
    unary : (n_b,) float ndarray
        ``GBC_theta`` of each chosen candidate.
    cost : float
        The part's objective at ``theta``.
    trials : dict of float to float
        Objective per trial angle (radians) that got the full IQP.
    bounds : dict of float to float
        Lower bound of the objective per trial angle (all of the window).
    """

    name: str
    theta: float
    rows: np.ndarray
    cand: np.ndarray
    labels: np.ndarray
    unary: np.ndarray
    cost: float
    trials: dict[float, float]
    bounds: dict[float, float] = field(default_factory=dict)


def wrap_angle(theta: np.ndarray | float) -> np.ndarray | float:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(theta) + math.pi) % (2 * math.pi) - math.pi


def trial_angles(parent_theta: float, params: RefineParams) -> np.ndarray:
    """The grid angles within the rotation window around a parent's angle.

    Parameters
    ----------
    parent_theta : float
        The parent part's angle (radians); a multiple of the grid step.
    params : RefineParams
        ``rotation_step_deg`` and ``rotation_window_deg``.

    Returns
    -------
    (T,) float64 ndarray
        ``parent_theta + k * step`` for ``|k * step| <= window``, wrapped to [-pi, pi), without
        repeats (a window of a half turn or more covers the circle once), nearest first.
    """
    step = math.radians(params.rotation_step_deg)
    if not (step > 0 and math.isfinite(step)):
        raise InputError(f"rotation_step_deg must be positive, got {params.rotation_step_deg!r}")
    if not (params.rotation_window_deg >= 0 and math.isfinite(params.rotation_window_deg)):
        raise InputError(
            f"rotation_window_deg must be non-negative, got {params.rotation_window_deg!r}"
        )
    half = int(math.floor(params.rotation_window_deg / params.rotation_step_deg + 1e-9))
    n_grid = max(1, int(round(2 * math.pi / step)))
    ks = [0]
    for k in range(1, half + 1):
        ks += [k, -k]
    out, seen = [], set()
    base = int(round(parent_theta / step))
    for k in ks:
        key = (base + k) % n_grid
        if key not in seen:
            seen.add(key)
            out.append(float(wrap_angle((base + k) * step)))
    return np.array(out)


def exemplar_rotations(exemplar, params: Params) -> ChannelStack:
    """The exemplar's channel stack for rotated descriptors, from whoever loaded the exemplar.

    The matcher never opens an image: the loader (``gbdb.pipeline.ExemplarSource``) builds the
    stack from the stored image and mask, flipped for a mirrored exemplar, and keeps it.

    Raises
    ------
    InputError
        If the exemplar came without a way to build its stack.
    """
    if exemplar.rotations is None:
        raise InputError(f"exemplar {exemplar.id}: the refinement needs the exemplar's rotations")
    return exemplar.rotations(params)


def _rotate(x: np.ndarray, y: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R(-theta) applied to vectors (x, y); ``theta`` broadcasts."""
    c, s = np.cos(theta), np.sin(theta)
    return c * x + s * y, -s * x + c * y


def _edge_distortion(
    r: np.ndarray, s: np.ndarray, theta: np.ndarray, params: IQPParams, unit: float
) -> np.ndarray:
    """D(r, R(-theta) s) for offsets (..., 2) in normalised coordinates, theta broadcasting."""
    sx, sy = _rotate(s[..., 0], s[..., 1], theta)
    return distortion_xy(
        r[..., 0] / unit,
        r[..., 1] / unit,
        sx / unit,
        sy / unit,
        gamma=params.gamma,
        alpha_d=params.alpha_d,
        beta_d=params.beta_d,
    )


def _hinge_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The mean of two angles along the shorter arc (the angle undone across a joint)."""
    return a + wrap_angle(b - a) / 2.0


def chain_cost(
    e_xy: np.ndarray,
    q_matched: np.ndarray,
    unary: np.ndarray,
    point_theta: np.ndarray,
    edges: np.ndarray,
    params: IQPParams,
) -> iqp.IQPResult:
    """The objective of a refined correspondence, in the global IQP's form.

    ``alpha * mean_i U_i + (1 - alpha) * mean_e D_e`` over the points and the neighbour graph's
    edges, where each point's unary cost ``U_i`` is taken at its part's angle and each edge's
    distortion with the angle of its points' parts undone (their mean across a joint). With all
    angles zero this is :func:`gbdb.matching.iqp.evaluate` of the global problem.

    Parameters
    ----------
    e_xy : (N, 2) exemplar points, scale-normalised
    q_matched : (N, 2) the query points they matched, scale-normalised
    unary : (N,) descriptor cost of each match at its part's angle
    point_theta : (N,) angle of each point's part, radians
    edges : (E, 2) int, the neighbour graph
    params : IQPParams

    Returns
    -------
    IQPResult
        ``labels`` empty (the caller keeps them), ``method`` "chains".
    """
    a = params.alpha
    match = float(np.mean(unary)) if len(unary) else 0.0
    if len(edges):
        i, j = edges[:, 0], edges[:, 1]
        theta = _hinge_angle(point_theta[i], point_theta[j])
        d = _edge_distortion(
            e_xy[j] - e_xy[i], q_matched[j] - q_matched[i], theta, params, params.distortion_unit
        )
        dist = float(d.mean())
    else:
        dist = 0.0
    return iqp.IQPResult(
        labels=np.zeros(0, np.int64),
        cost=a * match + (1.0 - a) * dist,
        match_cost=match,
        dist_cost=dist,
        method="chains",
    )


def _top(cosine: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The m best columns per (angle, point) by cosine: indices (-1 none) and their costs.

    Parameters
    ----------
    cosine : (T, n, K) float32
        Cosines between unit descriptors, -inf outside the regions.

    Returns
    -------
    cand : (T, n, m) int
    unary : (T, n, m) float64
        Normalised L2 costs ``sqrt(2 - 2 cos)``, cheapest first, inf where none.
    """
    t, n, k = cosine.shape
    neg = np.negative(cosine)
    if k > m:
        idx = np.argpartition(neg, m - 1, axis=2)[:, :, :m]
    else:
        idx = np.broadcast_to(np.arange(k), (t, n, k))
    c = np.take_along_axis(neg, idx, axis=2)
    order = np.argsort(c, axis=2, kind="stable")
    cand = np.take_along_axis(idx, order, axis=2)
    c = np.take_along_axis(c, order, axis=2).astype(np.float64)
    ok = np.isfinite(c)
    cost = np.where(ok, unit_costs(-np.where(ok, c, 0.0)), np.inf)
    cand = np.where(ok, cand, -1)
    if k < m:
        cand = np.pad(cand, ((0, 0), (0, 0), (0, m - k)), constant_values=-1)
        cost = np.pad(cost, ((0, 0), (0, 0), (0, m - k)), constant_values=np.inf)
    return cand, cost


def _unit_rotated(stack: ChannelStack, xy: np.ndarray, thetas: np.ndarray) -> np.ndarray:
    """Rotated descriptors scaled to unit length, (T, N, D) float32 C-contiguous."""
    return unit_rows(np.ascontiguousarray(rotated_descriptors(stack, xy, thetas)))


def _local_edges(edges: np.ndarray, rows: np.ndarray, n_points: int) -> np.ndarray:
    """The edges with both ends in ``rows``, renumbered to positions in ``rows``."""
    pos = np.full(n_points, -1, np.int64)
    pos[rows] = np.arange(len(rows))
    inside = (pos[edges[:, 0]] >= 0) & (pos[edges[:, 1]] >= 0)
    return pos[edges[inside]]


def refine_chains(ctx: dict) -> tuple[np.ndarray, np.ndarray, dict[str, float], iqp.IQPResult]:
    """Refine a match part by part down the skeleton's chains, with a rotation per part.

    The hook of :func:`gbdb.matching.match.match_exemplar` (``refine=refine_chains``).

    Parameters
    ----------
    ctx : dict
        ``query`` (Query), ``exemplar`` (Exemplar, with its ``rotations``), ``params`` (Params), ``costs`` (N, M) descriptor costs at theta 0,
        ``e_xy`` (N, 2) and ``q_xy`` (M, 2) scale-normalised points, ``allowed`` (N, M) bool
        seeded regions, ``cand`` (N, m) and ``labels`` (N,) of the global correspondence (which
        points without a part keep; ``labels`` may be None: their best candidate then).

    Returns
    -------
    labels : (N,) int64 ndarray
    cand : (N, m) int ndarray
        Candidate query points per exemplar point (those of its part's angle).
    part_rotations : dict of str to float
        Angle of every part that has points, radians (0 for the root).
    result : IQPResult
        The labels, with the cost terms the match is ranked by: by default
        (``refine_rank_cost="global"``) those of the global correspondence, else those of the
        refined one (:func:`chain_cost`).
    """
    labels, cand, rotations, result, _ = refine_details(ctx)
    return labels, cand, rotations, result


def refine_details(
    ctx: dict, timings: dict[str, float] | None = None
) -> tuple[np.ndarray, np.ndarray, dict[str, float], iqp.IQPResult, dict[str, PartMatch]]:
    """:func:`refine_chains` with the per-part outcomes (trial costs) for tests and reports.

    ``timings``, when given, receives seconds spent on the root ("root"), the exemplar's channel
    stack ("rotations"), the trials' candidates and terms ("trials"), their IQPs ("solve") and
    the final cost ("cost").
    """
    clock = _Clock(timings)
    query, exemplar, params = ctx["query"], ctx["exemplar"], ctx["params"]
    mp: MatchParams = params.match
    costs = np.asarray(ctx["costs"])
    e_xy = np.asarray(ctx["e_xy"], np.float64)
    q_xy = np.asarray(ctx["q_xy"], np.float64)
    allowed = np.asarray(ctx["allowed"], bool)
    cand_in = np.asarray(ctx["cand"])
    n, m = cand_in.shape
    if costs.shape != (n, len(q_xy)) or allowed.shape != costs.shape or e_xy.shape != (n, 2):
        raise InputError(
            f"refine context: costs {costs.shape}, allowed {allowed.shape}, e_xy {e_xy.shape} "
            f"and cand {cand_in.shape} disagree"
        )
    labels_in = ctx.get("labels")
    labels_in = (
        np.zeros(n, np.int64) if labels_in is None else np.asarray(labels_in, np.int64).copy()
    )
    skel = exemplar.skeleton
    point_parts = np.asarray(exemplar.point_parts, np.int64)
    method = mp.refine.method or mp.iqp.method
    edges = iqp.neighbour_graph(e_xy, k=mp.iqp.n_neighbours, radius=mp.iqp.neighbour_radius)
    unit_query = unit_rows(query.features.descriptors)
    es = max(float(exemplar.features.scale), 1e-6)
    qs = max(float(query.features.scale), 1e-6)
    # The seed radius of the matcher, in normalised query units.
    radius = mp.seeding.seed_radius * max(float(query.height), 1.0) / qs

    cand_out = cand_in.copy()
    labels_out = labels_in.copy()
    rows_all = np.arange(n)
    unary_out = costs[rows_all, np.maximum(cand_in[rows_all, labels_in], 0)].astype(np.float64)
    point_theta = np.zeros(n)
    part_theta: dict[str, float] = {}
    matched = np.zeros(n, bool)  # points of parts already refined
    details: dict[str, PartMatch] = {}

    index = {p.name: k for k, p in enumerate(skel.parts)}
    by_depth: dict[int, list[str]] = {}
    for p in skel.parts:
        by_depth.setdefault(skel.depth(p.name), []).append(p.name)

    # 1. The root at theta = 0, with the seeded candidates of the global step.
    root = skel.root.name
    rows = np.flatnonzero(point_parts == index[root])
    part_theta[root] = 0.0
    if len(rows):
        problem = _part_problem(
            e_xy[rows],
            q_xy,
            cand_in[rows],
            _unary(costs, rows, cand_in[rows]),
            _local_edges(edges, rows, n),
            None,
            0.0,
            mp.iqp,
        )
        res = iqp.solve_iqp(problem, method, init=labels_in[rows])
        clock("root")
        _store(details, root, 0.0, rows, cand_in[rows], res, problem, {0.0: res.cost})
        labels_out[rows] = res.labels
        unary_out[rows] = problem.unary[np.arange(len(rows)), res.labels]
        matched[rows] = True

    # 2. Every other depth: all parts of it, every trial angle, one batched solve.
    stack = None
    for depth in sorted(by_depth)[1:]:
        jobs = []
        for name in by_depth[depth]:
            parent = skel.part(name).parent
            assert parent is not None
            base = part_theta.get(parent, 0.0)
            rows = np.flatnonzero(point_parts == index[name])
            part_theta[name] = base  # a part without points passes its parent's angle on
            if len(rows) == 0:
                continue
            thetas = trial_angles(base, mp.refine)
            jobs.append((name, rows, thetas))
        if not jobs:
            continue
        if stack is None:
            clock("root")
            stack = exemplar_rotations(exemplar, params)
            clock("rotations")
        problems, spans = [], []
        q_matched = q_xy[cand_out[rows_all, labels_out].clip(0)]
        # The rotated descriptors of every point of this depth at every angle any of its parts
        # tries, in one read: its cost is mostly the bilinear reads, the same for any number of
        # angles on the grid.
        grid = np.unique(np.concatenate([thetas for _, _, thetas in jobs]))
        depth_rows = np.concatenate([rows for _, rows, _ in jobs])
        unit_rotated = _unit_rotated(stack, exemplar.features.xy[depth_rows], grid)
        offset = 0
        for name, rows, thetas in jobs:
            sel = np.searchsorted(grid, thetas)
            mine = unit_rotated[sel, offset : offset + len(rows)]
            offset += len(rows)
            if mp.refine.context == "all":
                # Every other point at its current match: ancestors refined, the rest as the
                # global correspondence (or an earlier depth) left them.
                before = point_parts != index[name]
            else:
                before = np.isin(point_parts, [index[a] for a in _ancestors(skel, name)]) & matched
            predicted = None
            if mp.refine.articulated:
                predicted = _articulated(
                    skel,
                    name,
                    exemplar.joints / es,
                    e_xy,
                    rows,
                    thetas,
                    point_parts,
                    index,
                    matched,
                    q_matched,
                    part_theta,
                    mp.refine.n_predicting_points,
                )
            cand_t, unary_t, extra_t, local, bound = _trials(
                mine,
                unit_query,
                rows,
                thetas,
                allowed,
                e_xy,
                q_xy,
                edges,
                before,
                q_matched,
                point_theta,
                mp.iqp,
                m,
                predicted,
                radius,
            )
            # Only the trials whose lower bound is among the lowest get the full IQP: the
            # bound (descriptor and consistency terms alone) already tells most wrong angles.
            keep = np.argsort(bound, kind="stable")
            if mp.refine.keep_trials is not None:
                keep = keep[: mp.refine.keep_trials]
            built = [
                (
                    _part_problem(
                        e_xy[rows],
                        q_xy,
                        cand_t[t],
                        unary_t[t],
                        local,
                        None if extra_t is None else extra_t[t],
                        thetas[t],
                        mp.iqp,
                    ),
                    cand_t[t],
                    float(thetas[t]),
                )
                for t in keep
            ]
            spans.append(
                (
                    len(problems),
                    name,
                    rows,
                    built,
                    dict(zip(thetas.tolist(), bound.tolist(), strict=True)),
                )
            )
            problems += [b[0] for b in built]
        clock("trials")
        results = iqp.solve_many(problems, method)
        clock("solve")
        for start, name, rows, built, bounds in spans:
            mine = results[start : start + len(built)]
            trials = {b[2]: float(r.cost) for b, r in zip(built, mine, strict=True)}
            best = int(np.argmin([r.cost for r in mine]))
            res, (problem, pcand, theta) = mine[best], built[best]
            _store(details, name, theta, rows, pcand, res, problem, trials, bounds)
            part_theta[name] = theta
            point_theta[rows] = theta
            cand_out[rows] = pcand
            labels_out[rows] = res.labels
            unary_out[rows] = problem.unary[np.arange(len(rows)), res.labels]
        for _, _, rows, _, _ in spans:
            matched[rows] = True

    chosen = cand_out[rows_all, labels_out]
    result = chain_cost(e_xy, q_xy[chosen], unary_out, point_theta, edges, mp.iqp)
    result = iqp.IQPResult(**{**result.__dict__, "labels": labels_out})
    if mp.refine.rank_cost == "global" and ctx.get("result") is not None:
        # Rank on the global correspondence's cost terms: turning limbs lowers the cost of a
        # poor exemplar as much as of a good one, so refined costs rank worse.
        g = ctx["result"]
        result = iqp.IQPResult(
            labels=labels_out,
            cost=float(g.cost),
            match_cost=float(g.match_cost),
            dist_cost=float(g.dist_cost),
            method="chains",
        )
    rotations = {name: float(d.theta) for name, d in details.items()}
    clock("cost")
    return labels_out, cand_out, rotations, result, details


class _Clock:
    """Adds the time since its last call to ``timings[key]`` (nothing when timings is None)."""

    def __init__(self, timings: dict[str, float] | None) -> None:
        self.timings = timings
        self.last = time.perf_counter()

    def __call__(self, key: str) -> None:
        if self.timings is None:
            return
        now = time.perf_counter()
        self.timings[key] = self.timings.get(key, 0.0) + now - self.last
        self.last = now


def _articulated(
    skel,
    name: str,
    joints: np.ndarray,
    e_xy: np.ndarray,
    rows: np.ndarray,
    thetas: np.ndarray,
    point_parts: np.ndarray,
    index: dict[str, int],
    matched: np.ndarray,
    q_matched: np.ndarray,
    part_theta: dict[str, float],
    n_predicting: int,
) -> np.ndarray | None:
    """Where a part's points lie in the query if it turns by each angle about its joint.

    The joint the part shares with its parent (the elbow for a lower arm) is placed in the query
    by the parent's matches: each of the parent's points nearest the joint carries it by the
    parent's rotation, and the median of those predictions is kept, which a few wrong matches do
    not move (as seeding predicts positions). The part's points then follow ``R(theta)`` about
    it; both people are at one scale in normalised coordinates.

    Returns
    -------
    (T, n_b, 2) float or None
        None when the joint is unlabelled or the parent has no matched points.
    """
    part = skel.part(name)
    parent = part.parent
    shared = [j for j in part.joints if j in skel.part(parent).joints]
    hinge = [joints[skel.joint_index(j)] for j in shared]
    hinge = [h for h in hinge if np.all(np.isfinite(h))]
    mine = np.flatnonzero((point_parts == index[parent]) & matched)
    if not hinge or len(mine) == 0:
        return None
    j_e = np.mean(hinge, axis=0)
    near = mine[np.argsort(((e_xy[mine] - j_e) ** 2).sum(axis=1))[:n_predicting]]
    c, s = math.cos(part_theta[parent]), math.sin(part_theta[parent])
    off = j_e - e_xy[near]
    carried = q_matched[near] + np.stack(
        [c * off[:, 0] - s * off[:, 1], s * off[:, 0] + c * off[:, 1]], 1
    )
    j_q = np.median(carried, axis=0)
    rel = e_xy[rows] - j_e  # (n_b, 2)
    c, s = np.cos(thetas)[:, None], np.sin(thetas)[:, None]
    return j_q + np.stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1]], -1)


def _ancestors(skel, name: str) -> list[str]:
    out = []
    p = skel.part(name)
    while p.parent is not None:
        out.append(p.parent)
        p = skel.part(p.parent)
    return out


def _unary(costs: np.ndarray, rows: np.ndarray, cand: np.ndarray) -> np.ndarray:
    u = np.take_along_axis(costs[rows], np.maximum(cand, 0), axis=1).astype(np.float64)
    u[cand < 0] = np.inf
    return u


def _part_problem(points, q_xy, cand, unary, edges, extra, theta, mp) -> iqp.IQPProblem:
    coords = q_xy[np.maximum(cand, 0)]
    return iqp.IQPProblem(
        unary=unary,
        candidates=coords,
        points=points,
        edges=edges,
        extra=extra,
        theta=float(theta),
        unit=mp.distortion_unit,
        params=mp,
    )


def _store(details, name, theta, rows, cand, res, problem, trials, bounds=None) -> None:
    details[name] = PartMatch(
        name=name,
        theta=float(theta),
        rows=rows,
        cand=cand,
        labels=res.labels,
        unary=problem.unary[np.arange(len(rows)), res.labels],
        cost=float(res.cost),
        trials=trials,
        bounds=bounds or dict(trials),
    )


def _trials(
    unit_rotated: np.ndarray,
    unit_query: np.ndarray,
    rows: np.ndarray,
    thetas: np.ndarray,
    allowed: np.ndarray,
    e_xy: np.ndarray,
    q_xy: np.ndarray,
    edges: np.ndarray,
    before: np.ndarray,
    q_matched: np.ndarray,
    point_theta: np.ndarray,
    mp: IQPParams,
    m: int,
    predicted: np.ndarray | None,
    radius: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
    """One part's candidates, unary and consistency terms at each trial angle.

    Each point's candidates at an angle are the ``m`` cheapest by ``GBC_theta`` among the query
    points of its seeded region and, when ``predicted`` is given, those within ``radius`` of
    where the part turned by that angle about its joint puts it.

    Parameters
    ----------
    unit_rotated : (T, n_b, D) float32
        The part's unit descriptors at each trial angle.
    unit_query : (M, D) float32
        The query's unit descriptors.
    rows : (n_b,) int
        The part's exemplar points; the other arrays are the refinement's context.

    Returns
    -------
    cand : (T, n_b, m) int
        Query indices of the candidates (-1 none), cheapest first.
    unary : (T, n_b, m) float64
        ``GBC_theta`` of the candidates (inf where none).
    extra : (T, n_b, m) float64 or None
        The consistency with matched ancestors, Cs (None without edges to them).
    local : (E_b, 2) int
        The part's own edges, numbered by position in ``rows``.
    bound : (T,) float64
        A lower bound of each trial's objective: every point's best ``alpha U + (1 - alpha) X``
        alone (the distortion within the part is non-negative).
    """
    n_b, n = len(rows), len(e_xy)
    n_t = len(thetas)
    # Only the query points some row of the part may take (its seeded regions, and the discs
    # around the turned positions): the costs below are computed for those columns alone.
    region = np.broadcast_to(allowed[rows], (n_t, n_b, len(q_xy)))
    if predicted is not None:
        # Components apart: a sum over a last axis of length 2 is many times slower.
        dx = predicted[..., 0, None] - q_xy[:, 0]
        dy = predicted[..., 1, None] - q_xy[:, 1]
        dx *= dx
        dy *= dy
        dx += dy
        region = region | (dx <= radius * radius)  # (T, n_b, M)
    cols = np.flatnonzero(region.any(axis=(0, 1)))
    region = region[:, :, cols]
    # GBC_theta of every point at every angle against those query points: one matrix product
    # (gathering each row's own region first would copy more than it saves).
    # On unit descriptors the cost sqrt(2 - 2 cos) falls as the cosine rises: candidates are
    # ranked by cosine, and only the chosen ones pay for the square root.
    cosine = (unit_rotated.reshape(n_t * n_b, -1) @ unit_query[cols].T).reshape(n_t, n_b, -1)
    np.copyto(cosine, -np.inf, where=~region)
    cand, unary = _top(cosine, m)  # (T, n_b, m), indices into cols
    cand = np.where(cand >= 0, cols[np.maximum(cand, 0)], -1)
    local = _local_edges(edges, rows, n)
    # Edges to points of ancestors already matched: the consistency term Cs, fixed per
    # candidate because the other end is fixed.
    pos = np.full(n, -1, np.int64)
    pos[rows] = np.arange(n_b)
    a_in, b_in = pos[edges[:, 0]] >= 0, pos[edges[:, 1]] >= 0
    cross = np.concatenate(
        [edges[a_in & before[edges[:, 1]]], edges[b_in & before[edges[:, 0]]][:, ::-1]]
    )  # (C, 2): (point of the part, matched point elsewhere)
    extra = None
    a = mp.alpha
    objective = a * unary
    if len(cross):
        i_loc, j = pos[cross[:, 0]], cross[:, 1]
        r = e_xy[cross[:, 0]] - e_xy[j]  # (C, 2)
        # Candidates of each cross edge's own point, at every angle: (T, C, m, 2).
        s = q_xy[np.maximum(cand[:, i_loc], 0)] - q_matched[j][None, :, None, :]
        theta = _hinge_angle(point_theta[j][None, :, None], thetas[:, None, None])
        d = _edge_distortion(r[None, :, None, :], s, theta, mp, mp.distortion_unit)  # (T, C, m)
        # Summed per point and weighted like the part's own edges, so that each edge at the
        # part counts once, as it does in the global objective (mean over edges).
        weight = n_b / len(local) if len(local) else n_b / len(cross)
        extra = np.zeros((len(thetas), n_b, m))
        np.add.at(extra, (slice(None), i_loc), d * weight)
        objective = objective + (1.0 - a) * extra
    bound = np.where(np.isfinite(unary), objective, np.inf).min(axis=2).mean(axis=1)
    return cand, unary, extra, local, bound
