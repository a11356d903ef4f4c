"""The correspondence IQP of Chen et al. (equations 6-8), in sparse block form.

Each of ``n`` exemplar points ``p_i`` picks one of its ``m`` candidate query points ``q_ia``
(several exemplar points may pick the same query point). A labelling ``l`` costs

    cost(l) = alpha * C_match(l) + (1 - alpha) * (C_dist(l) + C_extra(l))
    C_match = mean_i U[i, l_i]
    C_dist  = mean over pairs (i, j) of D(p_j - p_i, R(-theta) (q_j,l_j - q_i,l_i))
    C_extra = mean_i X[i, l_i]

where ``U`` is the descriptor cost, ``D`` the distortion of :mod:`gbdb.matching.costs`, the pairs
are the edges of a sparse neighbour graph over the exemplar points, and ``X`` an optional linear
term (the refinement of section 3.3.2 puts the consistency with already matched parts there).
The paper sums over all pairs; taking means instead makes ``alpha`` mean the same whatever the
numbers of points and pairs, and the sparse graph keeps the pairwise costs an ``(E, m, m)`` block
array instead of a dense ``(n m)^2`` matrix. ``theta`` undoes a rotation of the query part so
that a limb rotated by ``theta`` has no rotational distortion (section 3.3.2).

Solvers (:func:`solve_iqp`):

``greedy``
    Each point's best unary cost; the baseline and the starting point of the others.
``icm``
    Iterated conditional modes (Besag 1986) over a colouring of the graph: points of one colour
    share no edge, so all of them move to their best label at once, exactly; the objective never
    increases, and sweeps repeat until no label changes.
``ipfp``
    Integer projected fixed point (Leordeanu, Hebert and Sukthankar 2009): a Frank-Wolfe descent
    on the relaxation to row-stochastic soft labellings, whose linear steps are discrete
    labellings, with an exact line search; the better of the best discrete labelling met and
    the greedy one is polished by ICM.
``exhaustive``
    Enumeration of all ``m ** n`` labellings, for tiny problems and tests.

:func:`solve_many` solves many independent problems side by side (the refinement's one problem
per part and trial rotation), and :func:`evaluate` gives the cost terms of any labelling.

References
----------
.. [1] B. Chen, N. Nguyen, G. Mori. Human Pose Estimation with Rotated Geometric Blur.
.. [2] A. C. Berg, T. L. Berg, J. Malik. Shape matching and object recognition using low
       distortion correspondences. CVPR 2005.
.. [3] M. Leordeanu, M. Hebert, R. Sukthankar. An integer projected fixed point method for graph
       matching and MAP inference. NIPS 2009.
.. [4] J. Besag. On the statistical analysis of dirty pictures. J. R. Stat. Soc. B 48(3), 1986.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from gbdb.errors import InputError
from gbdb.matching.costs import distortion_in_frame
from gbdb.matching.neighbours import nearest
from gbdb.params import IQPParams

METHODS = ("greedy", "icm", "ipfp", "exhaustive")
#: Largest number of labellings the exhaustive solver will enumerate.
EXHAUSTIVE_LIMIT = 2_000_000
#: Entries of the pairwise blocks computed at once.
_CHUNK = 16384


def neighbour_graph(points: np.ndarray, k: int = 8, radius: float = np.inf) -> np.ndarray:
    """Pairs of exemplar points for the distortion term: each point's k nearest within a radius.

    Parameters
    ----------
    points : (n, 2) array_like
        Exemplar point coordinates.
    k : int
        Neighbours per point (the graph is the union over points, so degrees can exceed k).
    radius : float
        Farther neighbours are left out.

    Returns
    -------
    edges : (E, 2) int64 ndarray
        Unordered pairs ``i < j``, unique, sorted.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise InputError(f"points must have shape (n, 2), got {pts.shape}")
    n = len(pts)
    if k < 1 or n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    kk = min(k + 1, n)
    dist, idx = nearest(pts, pts, kk, radius)
    rows = np.repeat(np.arange(n), kk)
    cols = idx.ravel()
    keep = np.isfinite(dist.ravel()) & (cols != rows) & (cols < n)
    return _normalise_edges(np.stack([rows[keep], cols[keep]], axis=1), n)


def _normalise_edges(edges: np.ndarray, n: int) -> np.ndarray:
    e = np.asarray(edges)
    if e.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if e.ndim != 2 or e.shape[1] != 2 or not np.issubdtype(e.dtype, np.integer):
        raise InputError(f"edges must be an (E, 2) integer array, got {e.dtype} {e.shape}")
    if e.min() < 0 or e.max() >= n:
        raise InputError(f"edges must index points 0..{n - 1}")
    e = np.sort(e.astype(np.int64), axis=1)
    e = e[e[:, 0] != e[:, 1]]
    # Unique pairs through one integer key each: np.unique(axis=0) is several times slower.
    keys = np.unique(e[:, 0] * n + e[:, 1])
    return np.stack([keys // n, keys % n], axis=1)


def _colour_classes(n: int, edges: np.ndarray) -> list[np.ndarray]:
    """Greedy graph colouring (largest degree first): lists of points sharing no edge."""
    neighbours: list[list[int]] = [[] for _ in range(n)]
    for i, j in edges.tolist():
        neighbours[i].append(j)
        neighbours[j].append(i)
    order = sorted(range(n), key=lambda v: (-len(neighbours[v]), v))
    colour = [-1] * n
    for v in order:
        used = {colour[u] for u in neighbours[v]}
        c = 0
        while c in used:
            c += 1
        colour[v] = c
    colours = np.array(colour, dtype=np.int64)
    return [np.flatnonzero(colours == c) for c in range(int(colours.max()) + 1 if n else 0)]


class _Graph:
    """Index arrays the solvers reuse: edge ends, scatter positions and colour classes."""

    def __init__(self, n: int, m: int, edges: np.ndarray) -> None:
        self.ei, self.ej = edges[:, 0], edges[:, 1]
        cols = np.arange(m)
        # Flat (point, label) positions of each edge's end rows, for np.bincount scatters.
        self.scatter_i = (self.ei[:, None] * m + cols).ravel()
        self.scatter_j = (self.ej[:, None] * m + cols).ravel()
        self.classes = []
        position = np.empty(n, dtype=np.int64)
        for members in _colour_classes(n, edges):
            position[members] = np.arange(len(members))
            in_class = np.zeros(n, dtype=bool)
            in_class[members] = True
            left, right = np.flatnonzero(in_class[self.ei]), np.flatnonzero(in_class[self.ej])
            self.classes.append(
                (
                    members,
                    left,
                    (position[self.ei[left]][:, None] * m + cols).ravel(),
                    right,
                    (position[self.ej[right]][:, None] * m + cols).ravel(),
                )
            )


def _project(q: np.ndarray, ux: np.ndarray, uy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Components of query points ``q`` (c, k, 2) along and across edge directions (c,).

    Offsets are differences of projections, computed the same way for the blocks and for
    :func:`evaluate`, so both give bitwise equal distortions."""
    ux, uy = ux[:, None], uy[:, None]
    return q[..., 0] * ux + q[..., 1] * uy, q[..., 1] * ux - q[..., 0] * uy


def _frame_distortion(length, along, across, params: IQPParams) -> np.ndarray:
    return distortion_in_frame(
        length, along, across, gamma=params.gamma, alpha_d=params.alpha_d, beta_d=params.beta_d
    )


def _pair_blocks(
    qi: np.ndarray,
    qj: np.ndarray,
    length: np.ndarray,
    ux: np.ndarray,
    uy: np.ndarray,
    params: IQPParams,
) -> np.ndarray:
    """Distortions ``(E, m, m)`` from the candidates at each edge's ends, ``(E, m, 2)`` each
    (in units, theta undone), and each edge's length and direction."""
    n_edges, m = qi.shape[:2]
    out = np.empty((n_edges, m, m))
    # Chunks of a few thousand entries: whole-block temporaries miss the cache and were
    # several times slower than the arithmetic itself.
    step = max(1, _CHUNK // (m * m))
    for lo in range(0, n_edges, step):
        sl = slice(lo, lo + step)
        along_i, across_i = _project(qi[sl], ux[sl], uy[sl])
        along_j, across_j = _project(qj[sl], ux[sl], uy[sl])
        c = len(along_i)
        out[sl] = _frame_distortion(
            length[sl, None],
            (along_j[:, None, :] - along_i[:, :, None]).reshape(c, m * m),
            (across_j[:, None, :] - across_i[:, :, None]).reshape(c, m * m),
            params,
        ).reshape(c, m, m)
    return out


@dataclass(frozen=True, eq=False)
class IQPProblem:
    """One correspondence problem.

    Parameters
    ----------
    unary : (n, m) array_like
        Descriptor cost of each exemplar point's candidates; a non-finite entry marks a missing
        candidate (every point needs at least one).
    candidates : (n, m, 2) array_like
        Query coordinates of the candidates.
    points : (n, 2) array_like
        Exemplar coordinates.
    edges : (E, 2) int array_like
        Pairs of exemplar points with a distortion term (see :func:`neighbour_graph`); order and
        duplicates do not matter, self pairs are dropped.
    extra : (n, m) array_like, optional
        Linear term added to the distortion side of the objective (mean over points).
    theta : float
        Rotation (radians) of the query relative to the exemplar, undone on query offsets before
        the distortion is measured; positive turns +x towards +y.
    unit : float
        Length of one pixel of equation 2 in these coordinates (:func:`costs.distortion_unit`).
    params : IQPParams
        ``alpha``, ``gamma``, ``alpha_d`` and ``beta_d``.
    """

    unary: np.ndarray
    candidates: np.ndarray
    points: np.ndarray
    edges: np.ndarray
    extra: np.ndarray | None = None
    theta: float = 0.0
    unit: float = 1.0
    params: IQPParams = field(default_factory=IQPParams)
    #: (n, m) bool: which candidates exist (finite unary cost and coordinates).
    valid: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        unary = np.asarray(self.unary, dtype=np.float64)
        if unary.ndim != 2 or unary.shape[0] < 1 or unary.shape[1] < 1:
            raise InputError(f"unary must have shape (n, m) with n, m >= 1, got {unary.shape}")
        n, m = unary.shape
        cand = np.asarray(self.candidates, dtype=np.float64)
        if cand.shape != (n, m, 2):
            raise InputError(f"candidates must have shape {(n, m, 2)}, got {cand.shape}")
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.shape != (n, 2):
            raise InputError(f"points must have shape {(n, 2)}, got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise InputError("points must be finite")
        valid = np.isfinite(unary) & np.all(np.isfinite(cand), axis=2)
        if not valid.any(axis=1).all():
            bad = int(np.flatnonzero(~valid.any(axis=1))[0])
            raise InputError(f"exemplar point {bad} has no valid candidate")
        # A missing candidate gets its point's first valid coordinates and a zero unary, so no
        # NaN enters the arithmetic; the solvers never choose it.
        first = valid.argmax(axis=1)
        cand = np.where(valid[..., None], cand, cand[np.arange(n), first][:, None, :])
        unary = np.where(valid, unary, 0.0)
        if self.extra is not None:
            extra = np.asarray(self.extra, dtype=np.float64)
            if extra.shape != (n, m):
                raise InputError(f"extra must have shape {(n, m)}, got {extra.shape}")
            if not np.all(np.isfinite(extra[valid])):
                raise InputError("extra must be finite for valid candidates")
            extra = np.where(valid, extra, 0.0)
        else:
            extra = None
        if not np.isfinite(self.theta):
            raise InputError(f"theta must be finite, got {self.theta!r}")
        if not (np.isfinite(self.unit) and self.unit > 0):
            raise InputError(f"unit must be a positive length, got {self.unit!r}")
        if not 0.0 <= self.params.alpha <= 1.0:
            raise InputError(f"params.alpha must lie in [0, 1], got {self.params.alpha!r}")
        edges = _normalise_edges(self.edges, n)
        for name, value in (
            ("unary", unary),
            ("candidates", cand),
            ("points", pts),
            ("edges", edges),
            ("extra", extra),
            ("valid", valid),
        ):
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def n(self) -> int:
        return int(self.unary.shape[0])

    @property
    def m(self) -> int:
        return int(self.unary.shape[1])

    @property
    def n_edges(self) -> int:
        return int(len(self.edges))

    def matched_points(self, labels: np.ndarray) -> np.ndarray:
        """Query coordinates chosen by a labelling, (n, 2)."""
        labels = self._check_labels(labels)
        return self.candidates[np.arange(self.n), labels]

    # -- the objective in solver form: sum_i u[i, l_i] + w * sum_e P[e, l_i, l_j] ----------------
    @cached_property
    def _unary_weighted(self) -> np.ndarray:
        a = self.params.alpha
        u = a * self.unary
        if self.extra is not None:
            u = u + (1.0 - a) * self.extra
        return u / self.n

    @cached_property
    def _model(self) -> _Model:
        return _Model(
            self.valid,
            self._unary_weighted,
            self.pair_costs,
            np.full(self.n_edges, self._pair_weight),
            self.edges,
        )

    @cached_property
    def _pair_weight(self) -> float:
        return (1.0 - self.params.alpha) / self.n_edges if self.n_edges else 0.0

    @cached_property
    def _query_units(self) -> np.ndarray:
        """Candidates with theta undone and measured in units, (n, m, 2).

        Rotating the points once is the same as rotating every offset (the map is linear) and
        much cheaper than rotating the (E, m, m) offsets."""
        q = self.candidates / self.unit
        if self.theta != 0.0:
            c, sn = np.cos(self.theta), np.sin(self.theta)
            # R(-theta) q
            q = np.stack([c * q[..., 0] + sn * q[..., 1], -sn * q[..., 0] + c * q[..., 1]], -1)
        return q

    @cached_property
    def _edge_frames(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per edge: ``|r|`` in units and the unit vector of ``r``, three (E,) arrays."""
        pts = self.points / self.unit
        r = pts[self.edges[:, 1]] - pts[self.edges[:, 0]]
        length = np.sqrt(r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1])
        safe = np.maximum(length, 1e-300)
        return length, r[:, 0] / safe, r[:, 1] / safe

    @cached_property
    def pair_costs(self) -> np.ndarray:
        """Distortion of every label pair on every edge, ``(E, m, m)``: ``[e, a, b]`` for
        ``l_i = a, l_j = b`` where ``edges[e] = (i, j)``. Read only."""
        q = self._query_units
        out = _pair_blocks(
            q[self.edges[:, 0]], q[self.edges[:, 1]], *self._edge_frames, self.params
        )
        out.setflags(write=False)
        return out

    def _check_labels(self, labels: np.ndarray) -> np.ndarray:
        lab = np.asarray(labels)
        if lab.shape != (self.n,) or not np.issubdtype(lab.dtype, np.integer):
            raise InputError(f"labels must be an ({self.n},) integer array, got {lab.shape}")
        if lab.min() < 0 or lab.max() >= self.m:
            raise InputError(f"labels must lie in 0..{self.m - 1}")
        if not self.valid[np.arange(self.n), lab].all():
            raise InputError("labels choose a missing candidate")
        return lab.astype(np.int64)


@dataclass(frozen=True)
class IQPResult:
    """A labelling and its cost.

    Attributes
    ----------
    labels : (n,) int64 ndarray
        Candidate index chosen by each exemplar point.
    cost : float
        ``alpha * match_cost + (1 - alpha) * (dist_cost + extra_cost)``.
    match_cost, dist_cost, extra_cost : float
        Mean unary cost, mean distortion per pair (0 without pairs), mean extra term.
    method : str
    iterations : int
        Sweeps (ICM) or fixed-point steps (IPFP); 0 for the direct methods.
    """

    labels: np.ndarray
    cost: float
    match_cost: float
    dist_cost: float
    extra_cost: float = 0.0
    method: str = "evaluate"
    iterations: int = 0


def evaluate(problem: IQPProblem, labels: np.ndarray, *, method: str = "evaluate") -> IQPResult:
    """The objective of a labelling, term by term.

    Parameters
    ----------
    problem : IQPProblem
    labels : (n,) int array_like

    Returns
    -------
    IQPResult
    """
    lab = problem._check_labels(labels)
    rows = np.arange(problem.n)
    match = float(problem.unary[rows, lab].mean())
    extra = float(problem.extra[rows, lab].mean()) if problem.extra is not None else 0.0
    if problem.n_edges:
        i, j = problem.edges[:, 0], problem.edges[:, 1]
        q = problem._query_units[rows, lab]
        length, ux, uy = problem._edge_frames
        along_i, across_i = _project(q[i][:, None, :], ux, uy)
        along_j, across_j = _project(q[j][:, None, :], ux, uy)
        along, across = (along_j - along_i)[:, 0], (across_j - across_i)[:, 0]
        dist = float(_frame_distortion(length, along, across, problem.params).mean())
    else:
        dist = 0.0
    a = problem.params.alpha
    return IQPResult(
        labels=lab,
        cost=a * match + (1.0 - a) * (dist + extra),
        match_cost=match,
        dist_cost=dist,
        extra_cost=extra,
        method=method,
    )


class _Model:
    """The objective in solver form: ``sum_i u[i, l_i] + sum_e we[e] P[e, l_i, l_j]``.

    One problem, or several independent ones side by side (:func:`solve_many`): then
    ``component`` tells which problem each point and edge belongs to, and labels that are
    padding (``valid`` False) are never chosen.
    """

    def __init__(
        self,
        valid: np.ndarray,
        u: np.ndarray,
        P: np.ndarray,
        we: np.ndarray,
        edges: np.ndarray,
        point_component: np.ndarray | None = None,
        edge_component: np.ndarray | None = None,
    ) -> None:
        self.valid, self.u, self.P, self.we, self.edges = valid, u, P, we, edges
        self.n, self.m = u.shape
        self.n_edges = len(edges)
        if point_component is None:
            point_component = np.zeros(self.n, dtype=np.int64)
            edge_component = np.zeros(self.n_edges, dtype=np.int64)
        self.point_component = point_component
        self.edge_component = edge_component
        self.n_components = int(point_component.max()) + 1

    @cached_property
    def graph(self) -> _Graph:
        return _Graph(self.n, self.m, self.edges)

    def pair_values(self, labels: np.ndarray) -> np.ndarray:
        """Weighted pair cost of each edge under a labelling, (E,)."""
        g = self.graph
        return self.we * self.P[np.arange(self.n_edges), labels[g.ei], labels[g.ej]]

    def objectives(self, labels: np.ndarray) -> np.ndarray:
        """The objective of each component, (n_components,)."""
        unary = self.u[np.arange(self.n), labels]
        if self.n_components == 1:
            return np.array([unary.sum() + self.pair_values(labels).sum()])
        k = self.n_components
        out = np.bincount(self.point_component, unary, k)
        if self.n_edges:
            out += np.bincount(self.edge_component, self.pair_values(labels), k)
        return out

    def pick(self, options: list[np.ndarray]) -> np.ndarray:
        """Per component, the labelling of lowest objective among ``options`` (first on ties)."""
        values = np.stack([self.objectives(lab) for lab in options])
        best = values.argmin(axis=0)
        if self.n_components == 1:
            return options[int(best[0])]
        choice = best[self.point_component]
        return np.stack(options)[choice, np.arange(self.n)]


def _objective(problem: IQPProblem, labels: np.ndarray) -> float:
    """The objective in solver form, from the cached blocks (equal to ``evaluate().cost``)."""
    return float(problem._model.objectives(labels)[0])


def _greedy(model: _Model) -> np.ndarray:
    return np.where(model.valid, model.u, np.inf).argmin(axis=1)


def _icm(model: _Model, labels: np.ndarray, max_sweeps: int) -> tuple[np.ndarray, int]:
    """Exact moves of whole colour classes until a sweep changes nothing."""
    labels = labels.copy()
    m = model.m
    if not model.n_edges:
        return _greedy(model), 0
    P, we, g = model.P, model.we, model.graph
    sweeps = 0
    while sweeps < max_sweeps:
        sweeps += 1
        changed = 0
        for members, left, at_left, right, at_right in g.classes:
            size = len(members)
            pair = np.zeros(size * m)
            if len(left):
                # Edges (i, j) with i moving: row P[e, :, l_j].
                rows = P[left, :, labels[g.ej[left]]] * we[left, None]
                pair += np.bincount(at_left, rows.ravel(), size * m)
            if len(right):
                # Edges (i, j) with j moving: column P[e, l_i, :].
                cols = P[right, labels[g.ei[right]], :] * we[right, None]
                pair += np.bincount(at_right, cols.ravel(), size * m)
            local = model.u[members] + pair.reshape(size, m)
            local = np.where(model.valid[members], local, np.inf)
            best = local.argmin(axis=1)
            current = labels[members]
            rows_ = np.arange(size)
            # Move only on a strict improvement, so ties cannot make ICM cycle.
            now = local[rows_, current]
            move = local[rows_, best] < now - 1e-12 * np.abs(now)
            if move.any():
                changed += int(move.sum())
                labels[members[move]] = best[move]
        if not changed:
            break
    return labels, sweeps


def _ipfp(model: _Model, max_iter: int) -> tuple[np.ndarray, int]:
    """Frank-Wolfe on the row-stochastic relaxation, keeping the best discrete step.

    With several components the best discrete step is kept per component."""
    n, m = model.n, model.m
    valid = model.valid
    x = valid / valid.sum(axis=1, keepdims=True)
    rows = np.arange(n)
    g = model.graph
    P, we, u = model.P, model.we, model.u
    edges = np.arange(model.n_edges)
    best: np.ndarray | None = None
    best_values = np.full(model.n_components, np.inf)
    it = 0
    while it < max_iter:
        it += 1
        grad = u.copy()
        if model.n_edges:
            # P_e x_j and x_i^T P_e for every edge: the pairwise parts of the gradient.
            to_i = np.matmul(P, x[g.ej][:, :, None])[:, :, 0] * we[:, None]
            to_j = np.matmul(x[g.ei][:, None, :], P)[:, 0, :] * we[:, None]
            acc = np.bincount(g.scatter_i, to_i.ravel(), n * m)
            acc += np.bincount(g.scatter_j, to_j.ravel(), n * m)
            grad += acc.reshape(n, m)
        labels = np.where(valid, grad, np.inf).argmin(axis=1)
        values = model.objectives(labels)
        if best is None:
            best, best_values = labels, values
        elif np.any(values < best_values):
            best = model.pick([best, labels])
            best_values = np.minimum(best_values, values)
        d = -x
        d[rows, labels] += 1.0
        # Each component has its own line search, so stacked problems run exactly as they
        # would alone; a component stops at its fixed point (no discrete direction descends).
        k = model.n_components
        pc = model.point_component
        slope = np.bincount(pc, (grad * d).sum(axis=1), k)
        moving = slope < -1e-14
        if not moving.any():
            break
        if model.n_edges:
            # Curvature sum_e we_e d_i^T P_e d_j with P_e d_j = P_e[:, b_j] - P_e x_j: the
            # first term is a gather (b is one-hot), the second was computed for the gradient.
            pd = P[edges, :, labels[g.ej]] * we[:, None] - to_i
            curv = np.bincount(model.edge_component, (d[g.ei] * pd).sum(axis=1), k)
        else:
            curv = np.zeros(k)
        step = np.ones(k)
        bend = curv > 0
        step[bend] = np.minimum(1.0, -slope[bend] / (2.0 * curv[bend]))
        step[~moving] = 0.0
        x = x + step[pc][:, None] * d
    assert best is not None
    return best, it


def _exhaustive(problem: IQPProblem) -> np.ndarray:
    n, m = problem.n, problem.m
    if float(m) ** n > EXHAUSTIVE_LIMIT:
        raise InputError(
            f"exhaustive search of {m}^{n} labellings exceeds the limit of {EXHAUSTIVE_LIMIT}"
        )
    all_labels = np.array(list(itertools.product(range(m), repeat=n)), dtype=np.int64)
    ok = problem.valid[np.arange(n), all_labels].all(axis=1)
    all_labels = all_labels[ok]
    model = problem._model
    values = model.u[np.arange(n), all_labels].sum(axis=1)
    if problem.n_edges:
        e = problem.edges
        pair = model.P[np.arange(problem.n_edges), all_labels[:, e[:, 0]], all_labels[:, e[:, 1]]]
        values = values + (pair * model.we).sum(axis=1)
    return all_labels[int(values.argmin())]


def solve_iqp(
    problem: IQPProblem,
    method: str | None = None,
    *,
    init: np.ndarray | None = None,
    max_sweeps: int = 20,
    max_iter: int = 50,
) -> IQPResult:
    """Solve the correspondence IQP approximately (exactly for ``"exhaustive"``).

    Parameters
    ----------
    problem : IQPProblem
    method : {"greedy", "icm", "ipfp", "exhaustive"}, optional
        Defaults to ``problem.params.method``.
    init : (n,) int array_like, optional
        Starting labelling for ICM (default: greedy). For IPFP it is one more labelling the
        result must not be worse than.
    max_sweeps : int
        Limit on ICM sweeps (each visits every point once).
    max_iter : int
        Limit on IPFP fixed-point steps.

    Returns
    -------
    IQPResult
        The labelling and its cost terms. For ``icm`` and ``ipfp`` the cost is never above that
        of the greedy labelling (nor of ``init``).
    """
    method = method or problem.params.method
    if method not in METHODS:
        raise InputError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    start = problem._check_labels(init) if init is not None else None
    if method == "exhaustive":
        labels, iterations = _exhaustive(problem), 0
    else:
        labels, iterations = _solve(problem._model, method, start, max_sweeps, max_iter)
    result = evaluate(problem, labels, method=method)
    return IQPResult(**{**result.__dict__, "iterations": iterations})


def _solve(
    model: _Model,
    method: str,
    start: np.ndarray | None,
    max_sweeps: int,
    max_iter: int,
    found: tuple[np.ndarray, int] | None = None,
) -> tuple[np.ndarray, int]:
    greedy = _greedy(model)
    if method == "greedy":
        return greedy, 0
    first = greedy if start is None else start
    if method == "icm":
        return _icm(model, first, max_sweeps)
    found, iterations = found or _ipfp(model, max_iter)
    options = [found, greedy] if start is None else [found, start, greedy]
    # Per problem the better of IPFP's best step and the starting points, then ICM, which
    # moves each problem on its own and never raises its cost.
    labels, _ = _icm(model, model.pick(options), max_sweeps)
    return labels, iterations


def solve_many(
    problems: list[IQPProblem],
    method: str | None = None,
    *,
    max_sweeps: int = 20,
    max_iter: int = 50,
) -> list[IQPResult]:
    """Solve several independent problems at once, e.g. one per trial rotation of a part.

    The problems are stacked side by side, each with its own weights, so every solver step
    covers all of them in one pass of array operations; for the many small problems of the
    refinement (section 3.3.2) this removes much of the per-problem overhead of ICM. Labels are
    those each problem would get alone (IPFP's relaxation runs problem by problem, its ICM
    polish together).

    Parameters
    ----------
    problems : list of IQPProblem
        Any sizes; candidate counts may differ (shorter ones are padded with missing candidates).
    method : {"greedy", "icm", "ipfp", "exhaustive"}, optional
        Defaults to the first problem's ``params.method``.
    max_sweeps, max_iter : int
        As for :func:`solve_iqp`.

    Returns
    -------
    list of IQPResult
        In the order of ``problems``.
    """
    if not problems:
        return []
    method = method or problems[0].params.method
    if method not in METHODS:
        raise InputError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if method == "exhaustive" or len(problems) == 1:
        return [solve_iqp(p, method, max_sweeps=max_sweeps, max_iter=max_iter) for p in problems]
    m = max(p.m for p in problems)
    models = [p._model for p in problems]

    def pad(a: np.ndarray, value: float, axes: tuple[int, ...]) -> np.ndarray:
        widths = [(0, m - a.shape[k]) if k in axes else (0, 0) for k in range(a.ndim)]
        return np.pad(a, widths, constant_values=value) if a.shape[axes[0]] < m else a

    sizes = np.array([md.n for md in models])
    offsets = np.r_[0, np.cumsum(sizes)[:-1]]
    edge_counts = np.array([md.n_edges for md in models])
    combined = _Model(
        valid=np.vstack([pad(md.valid, False, (1,)) for md in models]),
        u=np.vstack([pad(md.u, 0.0, (1,)) for md in models]),
        P=np.concatenate([pad(md.P, 0.0, (1, 2)) for md in models]),
        we=np.concatenate([md.we for md in models]),
        edges=np.concatenate([md.edges + off for md, off in zip(models, offsets, strict=True)]),
        point_component=np.repeat(np.arange(len(models)), sizes),
        edge_component=np.repeat(np.arange(len(models)), edge_counts),
    )
    found = None
    if method == "ipfp":
        # Run apart: in lockstep every problem would wait for the slowest to converge, doing
        # several times the work; the ICM polish is shared.
        runs = [_ipfp(md, max_iter) for md in models]
        found = (np.concatenate([lab for lab, _ in runs]), max(it for _, it in runs))
    labels, iterations = _solve(combined, method, None, max_sweeps, max_iter, found)
    out = []
    for p, off in zip(problems, offsets, strict=True):
        result = evaluate(p, labels[off : off + p.n], method=method)
        out.append(IQPResult(**{**result.__dict__, "iterations": iterations}))
    return out
