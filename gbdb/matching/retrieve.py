"""Rank exemplars against a query: a cheap prefilter, the full match of the best few, the ranking
and the estimate combined from its head.

The prefilter scores each exemplar by how well its descriptors find any counterpart in the query
(the mean best-match cost), from its features alone. Everything here works on the exemplars a
loader hands over (any object with ``get(exemplar_id, mirrored) -> Exemplar``); where they come
from, and which process matches them, is the pipeline's business (``gbdb.pipeline``). Results do
not depend on which process matches what: every (exemplar, side) has its own seed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from gbdb.features.distance import unit_costs, unit_rows
from gbdb.features.mirror import mirror_descriptors
from gbdb.matching.consensus import PoseEstimate, combine, keep_inside
from gbdb.matching.joint_looks import JointLooks, look_votes
from gbdb.matching.limb_edges import (
    MIN_LIMBS,
    edge_map,
    edge_votes,
    limb_bones,
    limb_support,
)
from gbdb.matching.match import Exemplar, MatchResult, Query, match_exemplar
from gbdb.params import Params
from gbdb.silhouette import coarse_shape


class ExemplarProvider(Protocol):
    """Anything that hands the matcher exemplars by id and side, and the prefilter their
    descriptors alone."""

    def get(self, exemplar_id: int, mirrored: bool = False) -> Exemplar: ...

    def descriptors(self, exemplar_id: int) -> np.ndarray:
        """(N, D) float32: the exemplar's descriptors as stored."""
        ...


@dataclass
class Ranking:
    """Matched exemplars, best first.

    Attributes
    ----------
    results : list of MatchResult, ok ones sorted by score, then the failed ones
    considered : int, exemplars that could be matched (the candidates given)
    prefilter : list of (exemplar id, mirrored, descriptor distance) in prefilter order
    fully_matched : list of (exemplar id, mirrored) that got the full match
    estimate : PoseEstimate or None, the pose combined from the best matches
        (``ConsensusParams.k`` of them)
    """

    results: list[MatchResult]
    considered: int
    prefilter: list[tuple[int, bool, float]] = field(default_factory=list)
    fully_matched: list[tuple[int, bool]] = field(default_factory=list)
    estimate: PoseEstimate | None = None

    @property
    def best(self) -> MatchResult | None:
        return self.results[0] if self.results and self.results[0].ok else None


def mirror_exemplar(ex: Exemplar, width: int, rotations=None) -> Exemplar:
    """The exemplar flipped left-right: points, descriptors, joints and parts (sides swapped).

    Mirroring x maps a channel at orientation phi to pi - phi and a sampling direction a to
    pi - a, so the mirrored image's descriptors are a permutation of the stored ones.

    Parameters
    ----------
    ex : Exemplar, not mirrored
    width : the image's width in pixels
    rotations : the mirrored image's channel stack builder (see ``Exemplar.rotations``), or None
    """
    f = ex.features
    xy = f.xy.copy()
    xy[:, 0] = width - xy[:, 0]
    feats = type(f)(xy, mirror_descriptors(f.descriptors), f.initial, f.scale, f.param_hash)
    skel = ex.skeleton
    joints = ex.joints.copy()
    joints[:, 0] = width - joints[:, 0]
    joints = joints[skel.mirror_permutation()]
    part_index = {p.name: k for k, p in enumerate(skel.parts)}
    perm = np.array([part_index[skel.mirror_part(p.name)] for p in skel.parts], np.int64)
    parts = np.where(ex.point_parts >= 0, perm[np.maximum(ex.point_parts, 0)], -1)
    return Exemplar(
        id=ex.id,
        skeleton=skel,
        joints=joints,
        features=feats,
        point_parts=parts.astype(np.int8),
        height=ex.height,
        mirrored=True,
        sequence=ex.sequence,
        image_size=ex.image_size,
        box=None if ex.box is None else (width - ex.box[0] - ex.box[2], *ex.box[1:]),
        shape_code=None if ex.shape_code is None else ex.shape_code[:, ::-1].copy(),
        centres=None if ex.centres is None else width - ex.centres,
        rotations=rotations,
    )


def pair_seed(base: int, exemplar_id: int, mirrored: bool) -> int:
    """A seed of its own for every (exemplar, side): results do not depend on the worker."""
    return (int(base) * 1_000_003 + exemplar_id * 2 + int(mirrored)) % (2**32)


def sides(params: Params) -> tuple[bool, ...]:
    """The exemplar sides matched: as stored, and mirrored unless switched off."""
    return (False, True) if params.match.ranking.mirror else (False,)


def prefilter_items(
    query: Query,
    source: ExemplarProvider,
    items: list[tuple[int, bool]],
    params: Params,
    progress: Callable[[int], None] | None = None,
) -> list[tuple[int, bool, float]]:
    """Exemplar sides by a coarse descriptor distance, closest first, the best
    ``prefilter_top_k``.

    The distance is the mean, over the exemplar's points, of the cost of its best query point:
    one matrix product per exemplar, about a fiftieth of a full match. (A histogram of point
    positions ranks far worse: it cannot tell which way a person faces.) Both sides of an
    exemplar come from one product with the query and the mirrored query: a mirrored exemplar
    costs against the query what the exemplar costs against the mirrored query, so no mirrored
    exemplar is built for a side that is not matched in full.

    ``progress(n)``, when given, is called before the n-th exemplar (0-based) is scored.

    Returns
    -------
    list of (exemplar id, mirrored, distance), ties broken by id then side
    """
    scored = score_items(query, source, items, progress)
    return best_scored(scored, params)


def best_scored(
    scored: list[tuple[int, bool, float]], params: Params
) -> list[tuple[int, bool, float]]:
    """Scored sides closest first (ties by id, then side), the best ``prefilter_top_k``: the
    same whichever processes scored which sides."""
    scored = sorted(scored, key=lambda s: (s[2], s[0], s[1]))
    top_k = params.match.ranking.prefilter_top_k
    return scored if top_k is None else scored[:top_k]


def score_items(
    query: Query,
    source: ExemplarProvider,
    items: list[tuple[int, bool]],
    progress: Callable[[int], None] | None = None,
) -> list[tuple[int, bool, float]]:
    """The prefilter's distance of each exemplar side (:func:`prefilter_items`), in no order.

    Returns
    -------
    list of (exemplar id, mirrored, distance); sides of exemplars without points left out
    """
    q = unit_rows(query.features.descriptors)
    both = np.concatenate([q, unit_rows(mirror_descriptors(query.features.descriptors))])
    n_q = len(q)
    wanted: dict[int, list[bool]] = {}
    for eid, mirrored in items:
        wanted.setdefault(eid, []).append(bool(mirrored))
    scored = []
    with one_blas_thread():
        for n, (eid, mirrored_sides) in enumerate(wanted.items()):
            if progress is not None:
                progress(n)
            desc = source.descriptors(eid)
            if not len(desc):
                continue
            sims = unit_rows(desc) @ both.T
            for mirrored in mirrored_sides:
                part = sims[:, n_q:] if mirrored else sims[:, :n_q]
                scored.append((eid, mirrored, float(unit_costs(part.max(axis=1)).mean())))
    return scored


def word_costs(query: Query, vocabulary: np.ndarray) -> np.ndarray:
    """Each vocabulary word's cost to its best query point, for the exemplars as stored and
    mirrored (``gbdb.codebook``): an exemplar side's index score is its word histogram times
    the column of its side.

    A mirrored exemplar against the query costs what the exemplar costs against the mirrored
    query, since mirroring permutes descriptor values and is its own inverse.

    Parameters
    ----------
    query : Query
    vocabulary : (W, D) float32 unit rows

    Returns
    -------
    (W, 2) float32: column 0 as stored, column 1 mirrored
    """
    q = unit_rows(query.features.descriptors)
    qm = unit_rows(mirror_descriptors(query.features.descriptors))
    words = np.asarray(vocabulary, np.float32)
    return np.stack(
        [unit_costs((words @ q.T).max(axis=1)), unit_costs((words @ qm.T).max(axis=1))], axis=1
    ).astype(np.float32)


def query_coarse_shapes(query: Query) -> np.ndarray | None:
    """The query's coarse shape as the index compares it (``gbdb.silhouette.coarse_shape``),
    for the exemplars as stored and mirrored: an exemplar mirrored overlaps the query as the
    exemplar overlaps the mirrored query.

    Returns
    -------
    (2, 36) uint8, or None for a query without a measured silhouette
    """
    if query.shape_code is None:
        return None
    code = np.asarray(query.shape_code, bool)
    return np.stack([coarse_shape(code), coarse_shape(code[:, ::-1])])


#: The index's approximate step keeps this many times :func:`index_top_k` entries for exact scores:
#: on real libraries the exact best ``index_top_k`` were all among them
#: (``benchmarks/README.md``, "Retrieval index").
INDEX_RERANK = 10


def index_top_k(params: Params, query: Query) -> int | None:
    """How many sides the index shortlists for this query: ``index_top_k`` for a given
    silhouette, ``estimated_index_top_k`` for an estimated one (the rule of the full match's
    ``estimated_shape_weight``); None when the index is off."""
    rk = params.match.ranking
    if rk.index_top_k is None or rk.estimated_index_top_k is None or query.foreground == "mask":
        return rk.index_top_k
    return rk.estimated_index_top_k


def index_shortlist(
    exemplar_ids: np.ndarray,
    scores: np.ndarray,
    params: Params,
    k: int | None,
) -> list[tuple[int, bool]]:
    """The ``k`` exemplar sides of lowest index score, best first.

    Parameters
    ----------
    exemplar_ids : (M,) int, the exemplars scored
    scores : (M, S) float32, their word histograms times :func:`word_costs` of the query
        (S = 2 columns, as stored and mirrored; only the first when mirroring is off)
    params : Params (``ranking.mirror``)
    k : sides wanted (:func:`index_top_k`); None for all

    Returns
    -------
    list of (exemplar id, mirrored), ties broken by id then side
    """
    n_sides = 2 if params.match.ranking.mirror else 1
    flat = np.ascontiguousarray(np.asarray(scores)[:, :n_sides]).ravel()
    if k is not None and k < len(flat):
        keep = np.argpartition(flat, k - 1)[:k]
    else:
        keep = np.arange(len(flat))
    rows, side = np.divmod(keep, n_sides)
    ids = np.asarray(exemplar_ids)[rows]
    order = np.lexsort((side, ids, flat[keep]))
    return [(int(ids[o]), bool(side[o])) for o in order]


def refinement(params: Params):
    """The refinement hook of :func:`match_exemplar` that ``params`` ask for, or None."""
    if params.match.refine.mode == "none":
        return None
    from gbdb.matching.refine import refine_chains

    return refine_chains


def one_blas_thread():
    """One BLAS thread while matching: a multi-threaded matrix product sums in another order,
    and the same match must give the same numbers in any process."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1)


def match_items(
    source: ExemplarProvider,
    query: Query,
    items: list[tuple[int, bool]],
    params: Params,
    seed: int,
    progress: Callable[[int], None] | None = None,
) -> list[MatchResult]:
    """The full match of each (exemplar id, mirrored), in order, each with its own seed;
    ``progress(n)`` after the n-th."""
    refine = refinement(params)
    out = []
    with one_blas_thread():
        for exemplar_id, mirrored in items:
            ex = source.get(exemplar_id, mirrored)
            rng = pair_seed(seed, exemplar_id, mirrored)
            out.append(match_exemplar(query, ex, params, rng=rng, refine=refine))
            if progress is not None:
                progress(len(out))
    return out


def edge_votes_for(query: Query, skeleton, scale: float):
    """The consensus' vote factors from the photo's edges (``gbdb.matching.limb_edges``), for
    a box query; None for any other (a given silhouette already says where the limbs are)."""
    if query.foreground != "box" or scale <= 0:
        return None
    bones, half_widths = limb_bones(skeleton)
    if len(bones) < MIN_LIMBS:
        return None
    edges = edge_map(query.image, query.bbox)

    def votes(joints: np.ndarray) -> np.ndarray:
        support = limb_support(edges, joints, bones, half_widths, query.height)
        return edge_votes(support, scale)

    return votes


def look_votes_for(query: Query, looks: JointLooks | None, scale: float):
    """The consensus' per-joint vote factors from the joints' looks in the photo
    (``gbdb.matching.joint_looks``); None without models (the matcher learns them for box
    queries only: a given silhouette says more than a window's gradients) or without a vote.

    Parameters
    ----------
    query : Query, its image and person's height
    looks : the joint models, or None
    scale : ``ConsensusParams.look_scale``

    Returns
    -------
    None, or a function from the members' (M, J, 2) joints to their (M, J) vote factors
    """
    if looks is None or scale <= 0:
        return None

    def votes(joints: np.ndarray) -> np.ndarray:
        return look_votes(looks.scores(query.image, joints, query.height), scale)

    return votes


def rank_results(
    query: Query,
    results: list[MatchResult],
    skeleton,
    params: Params,
    *,
    considered: int,
    prefiltered: list[tuple[int, bool, float]],
    extra: tuple[list[tuple[int, bool]], np.ndarray] | None = None,
    looks: JointLooks | None = None,
) -> Ranking:
    """Sort full matches by score and combine the head of the ranking into the estimate.

    Parameters
    ----------
    query : Query
    results : MatchResult, one per prefiltered side, in prefilter order
    skeleton : Skeleton of the exemplars
    params : Params
    considered : how many exemplars were candidates
    prefiltered : the prefilter's list the results belong to
    extra : (members, (K, J, 2) joints) that vote beside the matches with
        ``ConsensusParams.appearance_weight`` (a box query's appearance neighbours)
    looks : the joint models that weigh a box query's members joint by joint
        (``gbdb.matching.joint_looks``, with ``ConsensusParams.look_scale``)
    """
    results = sorted(results, key=lambda r: (not r.ok, r.score, r.exemplar_id, r.mirrored))
    estimate = None
    if results and results[0].ok:
        cp = params.match.consensus
        estimate = combine(
            results,
            skeleton,
            cp.k,
            query.height,
            decay=cp.decay,
            spread_scale=cp.spread_scale,
            extra=None if extra is None else (extra[0], extra[1], cp.appearance_weight),
            votes=edge_votes_for(query, skeleton, cp.edge_scale),
            joint_votes=look_votes_for(query, looks, cp.look_scale),
        )
        if estimate is not None and query.foreground == "mask":
            # Only a given silhouette bounds the joints: an estimated one (GrabCut, background
            # subtraction) may cut off the very limb.
            estimate.joints, estimate.moved_inside = keep_inside(estimate.joints, query.mask)
    return Ranking(
        results=results,
        considered=considered,
        prefilter=prefiltered,
        fully_matched=[(eid, mir) for eid, mir, _ in prefiltered],
        estimate=estimate,
    )
