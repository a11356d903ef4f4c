"""The paper's evaluation protocol on a labelled database, and its error table.

Each query is matched against ``min(per_sequence, length)`` frames from each of ``sequences``
seeded random other sequences (never its own), as in Chen et al. section 4 (8 frames of 7 other
subjects); images without a sequence are each their own, and ``all_others`` makes every other
image an exemplar. Errors are pixel distances between estimated and labelled joints, reported per
joint group as mean and standard deviation (the paper's Table 1), as a percentage of the person's
height (the silhouette's box, else the annotation's box), as PCK at 0.05 and 0.1 of that height,
with bootstrap 95 % intervals of the mean, and as PCK at 0.2 of the torso (the labelled left
shoulder to right hip, the usual measure on Leeds Sports Pose). For templates whose sides are
only consistent within a data set (TUD's ``_a``/``_b``) every image is scored under the better of
its two side assignments; the strict errors (sides as labelled) are kept beside them.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from gbdb.errors import InputError, NoEdgesError
from gbdb.joints import joints_array
from gbdb.params import Params
from gbdb.pipeline import Matcher, prepare_query, settings_for
from gbdb.pipeline.people import MAX_PEOPLE, is_person, person_detector, person_score
from gbdb.segmentation.detect import box_iou
from gbdb.segmentation.prior import ShapePrior, drawn_box, normalised_with_aspect
from gbdb.sequences import expand_sequences
from gbdb.silhouette import mask_bbox
from gbdb.skeleton import Skeleton

#: Query foregrounds of the protocol: the stored silhouette, GrabCut from the person's box
#: enlarged by ``SegmentationParams.box_margin`` on each side (``drawn_box``, the box a
#: user would draw), the photo alone (``detect``: the person detector learnt from the
#: exemplars outside the query's sequence finds the box), or none.
FOREGROUNDS = ("mask", "box", "detect", "none")
#: Photo alone: a detection finds the labelled person when it overlaps their box this much.
FOUND_IOU = 0.5


@dataclass(frozen=True)
class EvalConfig:
    """Which queries the protocol runs and against which exemplars (the matcher's own settings
    are the :class:`~gbdb.params.Params` handed to :func:`evaluate`).

    Attributes
    ----------
    per_sequence, sequences : frames of each of so many other sequences are a query's exemplars
    all_others : every other image is an exemplar instead
    queries : sequence names (or ``FIRST..LAST`` ranges, :mod:`gbdb.sequences`) whose
        exemplars are the queries (None: all); the exemplars each is matched against are still
        drawn from every other sequence
    template : the labelled exemplars evaluated (needed when the database holds several)
    seed : the exemplar draw
    side_swap : score under the better side assignment (None: when the template's sides are
        only consistent within a data set)
    foreground : one of :data:`FOREGROUNDS`
    workers : processes for the full matches
    max_queries : stop after this many queries
    query_ids : only these exemplars are queries
    exemplar_sequences : sequence names (or ranges) whose exemplars alone are matched against
        (None: every labelled exemplar), as for a learning curve over growing libraries
    detector_folds : photo alone: the sequences are dealt in turn (sorted) into this many folds
        and each query's person detector learns from the candidates of the other folds (None:
        from every candidate outside the query's sequence). One detector a fold instead of one
        a sequence, for data sets whose every photo is its own sequence (LSP, PARSE), where a
        detector a query would cost minutes a query.
    look_folds : box and photo-alone queries: the sorted sequences are cut into this many
        contiguous blocks, and each query's joint models (``gbdb.pipeline.looks``) learn from
        the candidates outside its block (:func:`look_exemplars`)
    """

    per_sequence: int = 8
    sequences: int = 7
    all_others: bool = False
    queries: list[str] | None = None
    template: str | None = None
    seed: int = 0
    side_swap: bool | None = None
    foreground: str = "mask"
    workers: int = 1
    max_queries: int | None = None
    query_ids: list[int] | None = None
    exemplar_sequences: list[str] | None = None
    detector_folds: int | None = None
    look_folds: int = 2

    def __post_init__(self) -> None:
        if self.foreground not in FOREGROUNDS:
            raise InputError(
                f"foreground must be one of {', '.join(FOREGROUNDS)}, got {self.foreground!r}"
            )
        if self.workers < 1:
            raise InputError(f"workers must be at least 1, got {self.workers}")
        if self.detector_folds is not None and self.detector_folds < 2:
            raise InputError(f"detector folds must be at least 2, got {self.detector_folds}")
        if self.look_folds < 2:
            raise InputError(f"look folds must be at least 2, got {self.look_folds}")


@dataclass
class QueryOutcome:
    query_id: int
    exemplar_ids: list[int]
    best_exemplar: int | None
    errors: np.ndarray  # (J,) px, NaN where not scored
    confidence: np.ndarray  # (J,)
    height: float
    swapped: bool
    seconds: float
    reason: str = ""
    #: (J, 2) the estimated joints in template order (NaN where none), None when nothing matched
    joints: np.ndarray | None = None
    #: (J,) px with the sides as labelled (equal to ``errors`` without side-swap scoring)
    strict_errors: np.ndarray | None = None
    #: the labelled torso's length (:func:`torso_length`), NaN where it cannot be measured
    torso: float = float("nan")
    #: photo alone (``detect``): the IoU of the detection the pose came from with the labelled
    #: person's box (at least 0.5: the person was found); None for other foregrounds
    detection_iou: float | None = None
    #: photo alone: that detection's score (None for other foregrounds)
    detection_score: float | None = None
    #: photo alone: that detection's person score (``gbdb.pipeline.people.person_score``),
    #: and whether it passed, so that the photo reports a person
    person_score: float | None = None
    confirmed: bool | None = None

    @property
    def errors_as_labelled(self) -> np.ndarray:
        """(J,) px with the sides as labelled (``errors`` when none were kept apart)."""
        return self.errors if self.strict_errors is None else self.strict_errors


@dataclass
class EvalReport:
    joints: list[str]
    outcomes: list[QueryOutcome]
    config: EvalConfig
    seconds: float = 0.0
    groups: dict[str, list[int]] = field(default_factory=dict)
    #: (seed, mean px) of each exemplar draw when this report pools several
    #: (:func:`evaluate_draws`); empty for a single draw.
    draws: list[tuple[int, float]] = field(default_factory=list)
    #: The refinement the matcher ran (``RefineParams.mode``).
    refinement: str = "chains"

    def found(self) -> tuple[int, int] | None:
        """Photo alone: how many queries' labelled person a confirmed detection overlapped at
        IoU 0.5 or more (the person found), of how many; None for other foregrounds."""
        photo_alone = [o for o in self.outcomes if o.detection_iou is not None]
        if not photo_alone:
            return None
        found = sum(o.detection_iou >= FOUND_IOU and o.confirmed is not False for o in photo_alone)
        return found, len(photo_alone)

    def confidence_spearman(self) -> tuple[float, int] | None:
        """Whether the joint confidences mean something: Spearman's rank correlation of each
        scored joint's confidence with its error (negative when a confident joint is a good
        one), and how many joints it is over; None with fewer than 3 scored joints or no
        spread in either."""
        from scipy.stats import spearmanr

        if not self.outcomes:
            return None
        errors = self.errors.ravel()
        confidence = np.concatenate([np.ravel(o.confidence) for o in self.outcomes])
        scored = np.isfinite(errors) & np.isfinite(confidence)
        if scored.sum() < 3 or np.ptp(errors[scored]) == 0 or np.ptp(confidence[scored]) == 0:
            return None
        rho = float(spearmanr(confidence[scored], errors[scored]).statistic)
        return rho, int(scored.sum())

    @property
    def errors(self) -> np.ndarray:
        """(Q, J) pixel errors."""
        return np.array([o.errors for o in self.outcomes]).reshape(len(self.outcomes), -1)

    @property
    def heights(self) -> np.ndarray:
        return np.array([o.height for o in self.outcomes])

    @property
    def strict_errors(self) -> np.ndarray:
        """(Q, J) pixel errors with the sides as labelled."""
        rows = [o.errors_as_labelled for o in self.outcomes]
        return np.array(rows).reshape(len(self.outcomes), -1)

    @property
    def torsos(self) -> np.ndarray:
        return np.array([o.torso for o in self.outcomes], dtype=float)

    def mean_error(self, strict: bool = False) -> float:
        e = self.strict_errors if strict else self.errors
        return float(np.nanmean(e)) if np.isfinite(e).any() else float("nan")

    def table(self, n_boot: int = 1000, seed: int = 0) -> list[dict]:
        """One row per joint group and a final 'mean' row.

        Each row: group, n, mean, std, ci95 (low, high), pct (mean as % of height),
        pck05, pck10 (fractions of the height), pck_torso (fraction within 0.2 of the torso,
        NaN where no query's torso was measured), strict (mean with the sides as labelled).
        """
        e = self.errors
        rel = e / self.heights[:, None]
        strict = self.strict_errors
        torso_rel = e / self.torsos[:, None]
        rng = np.random.default_rng(seed)
        rows = []
        items = list(self.groups.items()) + [("mean", list(range(len(self.joints))))]
        for name, cols in items:
            v = e[:, cols]
            r = rel[:, cols]
            ok = np.isfinite(v)
            if not ok.any():
                continue
            flat, rflat = v[ok], r[ok]
            t = torso_rel[:, cols][ok]
            t = t[np.isfinite(t)]
            # Bootstrap over queries (the unit that was sampled), not over single joints.
            per_q_sum = np.where(ok, v, 0).sum(axis=1)
            per_q_n = ok.sum(axis=1)
            idx = rng.integers(0, len(v), size=(n_boot, len(v)))
            boots = per_q_sum[idx].sum(axis=1) / np.maximum(per_q_n[idx].sum(axis=1), 1)
            rows.append(
                {
                    "group": name,
                    "n": int(ok.sum()),
                    "mean": float(flat.mean()),
                    "std": float(flat.std()),
                    "ci95": (float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5))),
                    "pct": float(100 * rflat.mean()),
                    "pck05": float((rflat <= 0.05).mean()),
                    "pck10": float((rflat <= 0.1).mean()),
                    "pck_torso": float((t <= TORSO_PCK).mean()) if t.size else float("nan"),
                    "strict": float(np.nanmean(strict[:, cols][ok])),
                }
            )
        return rows

    def to_dict(self) -> dict:
        found = self.found()
        rho = self.confidence_spearman()
        return {
            "joints": self.joints,
            "groups": self.groups,
            "queries": len(self.outcomes),
            "mean_exemplars": float(np.mean([len(o.exemplar_ids) for o in self.outcomes]))
            if self.outcomes
            else 0.0,
            "seconds": self.seconds,
            "foreground": self.config.foreground,
            "side_swap": self.config.side_swap,
            "table": [
                {
                    k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                    for k, v in row.items()
                }
                for row in self.table()
            ],
            "draws": [{"seed": seed, "mean": round(mean, 4)} for seed, mean in self.draws],
            "found": None if found is None else {"found": found[0], "of": found[1]},
            "confidence_spearman": None
            if rho is None
            else {"rho": round(rho[0], 4), "joints": rho[1]},
            "per_query": [
                {
                    "query": o.query_id,
                    "best_exemplar": o.best_exemplar,
                    "exemplars": len(o.exemplar_ids),
                    "errors": [
                        None if not math.isfinite(x) else round(float(x), 3) for x in o.errors
                    ],
                    "strict_errors": [
                        None if not math.isfinite(x) else round(float(x), 3)
                        for x in o.errors_as_labelled
                    ],
                    "confidence": [
                        None if not math.isfinite(x) else round(float(x), 3)
                        for x in np.ravel(o.confidence)
                    ],
                    "torso": None if not math.isfinite(o.torso) else round(o.torso, 3),
                    "detection_iou": None
                    if o.detection_iou is None
                    else round(float(o.detection_iou), 3),
                    "detection_score": None
                    if o.detection_score is None
                    else round(float(o.detection_score), 4),
                    "person_score": None
                    if o.person_score is None or not math.isfinite(o.person_score)
                    else round(float(o.person_score), 4),
                    "confirmed": o.confirmed,
                    "swapped": o.swapped,
                    "seconds": round(o.seconds, 3),
                    "reason": o.reason,
                }
                for o in self.outcomes
            ],
        }


_SIDE = re.compile(r"^(left_|right_|l_|r_)|(_a|_b|_left|_right|_l|_r)$")


def joint_groups(skeleton: Skeleton) -> dict[str, list[int]]:
    """Joints grouped by name without side markers (``shoulder_a``, ``shoulder_b`` -> shoulder)."""
    groups: dict[str, list[int]] = {}
    for k, name in enumerate(skeleton.joints):
        groups.setdefault(_SIDE.sub("", name), []).append(k)
    return groups


#: PCK's threshold as a fraction of the torso (Johnson and Everingham's Leeds Sports Pose
#: measure, as most later work on LSP reports it).
TORSO_PCK = 0.2


def torso_joints(skeleton: Skeleton) -> tuple[int, int] | None:
    """The joints whose distance is the torso's length: the left shoulder and the right hip
    (for sides named ``_a``/``_b``, the first shoulder and the other hip); None when the
    template has no paired shoulders and hips."""
    names = list(skeleton.joints)
    if "left_shoulder" in names and "right_hip" in names:
        return names.index("left_shoulder"), names.index("right_hip")
    groups = joint_groups(skeleton)
    shoulders, hips = groups.get("shoulder", []), groups.get("hip", [])
    if len(shoulders) != 2 or len(hips) != 2:
        return None
    perm = skeleton.mirror_permutation()
    other_hip = int(perm[hips[0]])
    return shoulders[0], other_hip if other_hip != hips[0] else hips[1]


def torso_length(truth: np.ndarray, skeleton: Skeleton) -> float:
    """The labelled torso's length in pixels (NaN without both joints or a torso pair).

    Parameters
    ----------
    truth : (J, 2) float, NaN where not labelled
    """
    pair = torso_joints(skeleton)
    if pair is None:
        return float("nan")
    d = float(np.linalg.norm(truth[pair[0]] - truth[pair[1]]))
    return d if math.isfinite(d) and d > 0 else float("nan")


def select_exemplars(query, candidates, cfg: EvalConfig, rng: np.random.Generator) -> list[int]:
    """Exemplar ids for one query under the protocol."""

    def seq_of(info):
        return info.sequence if info.sequence is not None else f"image:{info.id}"

    others = [c for c in candidates if c.id != query.id and seq_of(c) != seq_of(query)]
    if cfg.all_others:
        return sorted(c.id for c in others)
    by_seq: dict[str, list[int]] = {}
    for c in others:
        by_seq.setdefault(seq_of(c), []).append(c.id)
    names = sorted(by_seq)
    chosen = rng.choice(len(names), size=min(cfg.sequences, len(names)), replace=False)
    out = []
    for k in sorted(chosen):
        ids = sorted(by_seq[names[k]])
        take = rng.choice(len(ids), size=min(cfg.per_sequence, len(ids)), replace=False)
        out += [ids[t] for t in sorted(take)]
    return sorted(out)


def score_joints(
    pred: np.ndarray, truth: np.ndarray, skeleton: Skeleton, side_swap: bool
) -> tuple[np.ndarray, bool]:
    """Per-joint errors, under the better of the two side assignments if ``side_swap``.

    Returns
    -------
    errors : (J,) float, NaN where the truth or the estimate is missing
    swapped : bool
    """
    err = np.linalg.norm(pred - truth, axis=1)
    if not side_swap:
        return err, False
    alt = np.linalg.norm(pred[skeleton.mirror_permutation()] - truth, axis=1)
    if np.isfinite(alt).any() and np.nanmean(alt) < np.nanmean(err):
        return alt, True
    return err, False


def seq_key(info) -> str:
    """A query's sequence, or the image itself when it has none."""
    return info.sequence if info.sequence is not None else f"image:{info.id}"


def detector_exemplars(query, candidates, infos, folds: int | None):
    """Which candidates a query's person detector learns from, and the key it is kept under.

    Parameters
    ----------
    query : ExemplarInfo of the query
    candidates : ExemplarInfo the query may be matched against
    infos : every labelled exemplar of the template, whose sorted sequences are dealt into the
        folds (so a fold does not depend on the candidates)
    folds : None: every candidate outside the query's sequence; else those outside its fold

    Returns
    -------
    key : hashable, the same for every query whose detector is the same
    ids : list of int, the exemplars it learns from
    """
    key = seq_key(query)
    if folds is None:
        return key, [c.id for c in candidates if seq_key(c) != key]
    order, fold = _folds(query, infos, folds)
    return ("fold", fold), [c.id for c in candidates if order.get(seq_key(c), -1) != fold]


def _sequence_names(query, infos) -> list[str]:
    """The sorted sequences of ``infos`` and the query's: what folds and blocks are cut from."""
    return sorted({seq_key(i) for i in infos} | {seq_key(query)})


def _folds(query, infos, folds: int) -> tuple[dict, int]:
    """Each sequence's fold (the sorted sequences of ``infos`` and the query's dealt in turn)
    and the query's own."""
    order = {k: i % folds for i, k in enumerate(_sequence_names(query, infos))}
    return order, order[seq_key(query)]


def look_exemplars(query, candidates, infos, folds: int) -> tuple[int, list[int]]:
    """Which candidates a box query's joint models learn from: those outside the query's
    block, the sorted sequences of ``infos`` (and the query's) being cut into ``folds``
    contiguous blocks.

    Contiguous rather than dealt in turn: Leeds Sports Pose's sequences sorted and cut in two
    are its tuning half (1-500) and its report half (501-1000), so that the models scoring the
    report half learn from the tuning half alone, never from the queries they are scored on.

    Parameters
    ----------
    query : ExemplarInfo of the query
    candidates : ExemplarInfo the query may be matched against (only these may teach)
    infos : every labelled exemplar of the template, whose sorted sequences are cut into the
        blocks (so a block does not depend on the candidates)
    folds : how many blocks

    Returns
    -------
    block : int, the query's block (the same models for every query of a block)
    ids : list of int
    """
    names = _sequence_names(query, infos)
    block = {k: i * folds // len(names) for i, k in enumerate(names)}
    own = block[seq_key(query)]
    return own, [c.id for c in candidates if block.get(seq_key(c), -1) != own]


def detector_empty_photos(query, infos, folds: int | None, empties) -> list[int]:
    """The library's empty photos a query's person detector learns from: all but those of the
    sequences its exemplars leave out (a plate of the query's own scene is as much the query's
    as its sequence's exemplars are).

    Parameters
    ----------
    query, infos, folds : as for :func:`detector_exemplars`
    empties : EmptyPhotoInfo of the library

    Returns
    -------
    list of int, empty photo ids
    """
    # An empty photo of no sequence is nobody's: it never equals a key nor has a fold.
    if folds is None:
        return [e.id for e in empties if e.sequence != seq_key(query)]
    order, fold = _folds(query, infos, folds)
    return [e.id for e in empties if order.get(e.sequence, -1) != fold]


def detection_order(detector, image: np.ndarray, box, threshold: float | None) -> tuple[list, bool]:
    """The detections that may stand for the labelled person in ``box``, in the order they are
    posed and verified: those overlapping it at IoU >= ``FOUND_IOU``, best first, then the
    others, best first (a person the detector missed is scored by the pose the photo's top
    confirmed detection gave, never dropped); with no detection at all, the best window below
    the threshold, so the photo still gets a pose to score; and whether they are proposals
    (False for that window, which ``gbdb match`` would not pose: its person is never found).

    Raises
    ------
    InputError
        The photo is too small for the detector's windows.
    """
    # gbdb match poses only the best MAX_PEOPLE proposals, so only those may stand for anyone.
    found = detector.detect(image, threshold)[:MAX_PEOPLE]
    # A stable sort: the hits first, each group still best first.
    order = sorted(found, key=lambda d: box_iou(d.box, box) < FOUND_IOU)
    if order:
        return order, True
    anything = detector.detect(image, threshold=-np.inf)
    if not anything:
        raise InputError("the photo is too small for the person detector's windows")
    return anything[:1], False


def person_height(info, mask: np.ndarray) -> float:
    """The box height: the silhouette's (given ones), else the annotation's box."""
    if not info.mask_estimated:
        box = mask_bbox(mask)
        if box is not None:
            return float(box[3])
    return float(info.bbox[3])


@dataclass(frozen=True)
class EvalPlan:
    """What an evaluation runs, decided before any query: the same wherever the queries run.

    Attributes
    ----------
    cfg : EvalConfig, with ``side_swap`` decided
    skeleton : the template evaluated
    infos : every labelled exemplar of it (the candidates), ExemplarInfo in id order
    queries : the ExemplarInfo of each query, in the order they are reported
    library_ids : the candidates' ids when ``cfg.exemplar_sequences`` narrows them, else None
    """

    cfg: EvalConfig
    skeleton: Skeleton
    infos: tuple
    queries: tuple
    library_ids: frozenset | None = None


def plan_evaluation(library, cfg: EvalConfig) -> EvalPlan:
    """The queries and candidates of the protocol over the database's labelled exemplars.

    Raises
    ------
    InputError
        If the database has no labelled exemplars of one template, or no query is selected.
    """
    infos = [i for i in library.list() if i.labelled]
    if not infos:
        raise InputError("the database has no labelled exemplars to evaluate")
    templates = sorted({i.template for i in infos})
    if cfg.template is not None:
        if cfg.template not in templates:
            raise InputError(
                f"no labelled exemplar of template {cfg.template!r} "
                f"(there are: {', '.join(templates)})"
            )
        infos = [i for i in infos if i.template == cfg.template]
        templates = [cfg.template]
    if len(templates) > 1:
        raise InputError(
            f"exemplars of several templates ({', '.join(templates)}); evaluate one "
            "(EvalConfig.template)"
        )
    skel = library.skeleton(templates[0])
    side_swap = (not skel.true_sides) if cfg.side_swap is None else cfg.side_swap
    cfg = replace(cfg, side_swap=side_swap)
    queries = infos
    if cfg.queries:
        queries, wanted = _in_sequences(infos, cfg.queries)
        if not queries:
            raise InputError(f"no labelled exemplar in sequence(s) {', '.join(sorted(wanted))}")
    if cfg.query_ids is not None:
        ids = set(cfg.query_ids)
        queries = [q for q in queries if q.id in ids]
    if cfg.max_queries is not None:
        queries = queries[: cfg.max_queries]
    library_ids = None
    if cfg.exemplar_sequences:
        chosen, wanted = _in_sequences(infos, cfg.exemplar_sequences)
        unknown = sorted(wanted - {i.sequence for i in chosen})
        if unknown:
            raise InputError(f"no labelled exemplar in sequence(s) {', '.join(unknown)}")
        library_ids = frozenset(i.id for i in chosen)
    return EvalPlan(
        cfg=cfg,
        skeleton=skel,
        infos=tuple(infos),
        queries=tuple(queries),
        library_ids=library_ids,
    )


def _in_sequences(infos, selection: list[str]) -> tuple[list, set[str]]:
    """The exemplars of a selection of sequences (names and ``FIRST..LAST`` ranges), and the
    names it stands for."""
    held = {i.sequence for i in infos if i.sequence is not None}
    wanted = set(expand_sequences(selection, held))
    return [i for i in infos if i.sequence in wanted], wanted


def evaluate_query(
    library, matcher: Matcher, plan: EvalPlan, k: int, caches: dict, params: Params
) -> QueryOutcome:
    """The protocol's outcome for query ``k`` of the plan.

    The exemplar draw's seed is the query's (``(cfg.seed, query id)``) and the matching's is
    ``cfg.seed``, so an outcome does not depend on which process computes it or after which
    other queries.

    Parameters
    ----------
    library, matcher : the library and a Matcher of it with ``params``
    plan : EvalPlan
    k : the query's place in ``plan.queries``
    caches : kept between the queries of one process: the exemplars' normalised silhouettes
        (box queries' priors), the person detectors (one per query sequence) and the
        library's empty photos
    params : the matcher's settings
    """
    cfg, skel, infos, q = plan.cfg, plan.skeleton, plan.infos, plan.queries[k]
    normalised = caches.setdefault("normalised", {})
    detectors = caches.setdefault("detectors", {})
    byid = caches.get("byid")
    if byid is None:
        byid = caches["byid"] = {i.id: i for i in infos}
    t0 = time.perf_counter()
    rng = np.random.default_rng([cfg.seed, q.id])
    candidates = infos
    if plan.library_ids is not None:
        candidates = [c for c in infos if c.id in plan.library_ids]
    ex_ids = select_exemplars(q, candidates, cfg, rng)
    image = library.load_image(q)
    mask = library.load_mask(q)
    truth, vis = joints_array(q.joints, skel)
    truth = np.where((vis > 0)[:, None], truth, np.nan)
    height = person_height(q, mask)
    reason = ""
    detection_iou = detection_score = person = confirmed = None
    try:
        if cfg.foreground == "mask":
            query = prepare_query(image, mask=mask, params=params)
            ranking = matcher.rank(query, ex_ids, skel, seed=cfg.seed)
        elif cfg.foreground in ("box", "detect"):
            looks_from = look_exemplars(q, candidates, infos, cfg.look_folds)[1]
            # The shape prior comes from this query's exemplars only, never itself.
            for e in ex_ids:
                if e not in normalised:
                    normalised[e] = normalised_with_aspect(library.load_mask(byid[e]))
            prior = ShapePrior.from_normalised(normalised[e] for e in ex_ids)

            def ranked(box, detected: bool):
                query = prepare_query(
                    image,
                    bbox=drawn_box(box, params.segmentation.box_margin),
                    params=params,
                    prior=prior,
                    box_detected=detected,
                )
                return matcher.rank(query, ex_ids, skel, seed=cfg.seed, looks_from=looks_from)

            box = mask_bbox(mask) if not q.mask_estimated else q.bbox
            if cfg.foreground == "detect":
                # Photo alone: the detector learnt from the query's candidate exemplars outside
                # its sequence (the library as restricted, never beyond), and the empty photos
                # outside it, proposes boxes, and each posed box is a person when its person
                # score passes (as gbdb match does: gbdb.pipeline.people). The first confirmed
                # one, hits on the labelled person first, is scored; with none confirmed, the
                # best-scoring proposal posed.
                key, others = detector_exemplars(q, candidates, infos, cfg.detector_folds)
                if key not in detectors:
                    if "empty_photos" not in caches:
                        caches["empty_photos"] = library.empty_photos()
                    empties = caches["empty_photos"]
                    learnt = detector_empty_photos(q, infos, cfg.detector_folds, empties)
                    detectors[key] = person_detector(library, others, empty_ids=learnt)
                order, proposed = detection_order(
                    detectors[key], image, box, params.people.propose_threshold
                )
                posed, confirmed = [], False
                for det in order:
                    try:
                        r = ranked(det.box, True)
                    except NoEdgesError:
                        continue
                    posed.append((det, r, person_score(det, r, params.people)))
                    confirmed = proposed and is_person(posed[-1][2], params.people)
                    if confirmed:
                        break
                if not posed:
                    # Still a photo-alone query, and its person not found.
                    detection_iou = box_iou(order[0].box, box)
                    detection_score = float(order[0].score)
                    raise NoEdgesError("no proposed box has edges to match")
                # Nobody confirmed: the pose of the best-scoring proposal, as a miss.
                chosen = posed[-1] if confirmed else max(posed, key=lambda p: p[0].score)
                det, ranking, person = chosen
                detection_iou = box_iou(det.box, box)
                detection_score = float(det.score)
            else:
                ranking = ranked(box, False)
        else:
            query = prepare_query(image, params=params)
            ranking = matcher.rank(query, ex_ids, skel, seed=cfg.seed)
        best, estimate = ranking.best, ranking.estimate
    except InputError as exc:
        best, reason = None, str(exc)
    if best is None:
        errors = np.full(len(skel.joints), np.nan)
        strict = errors
        conf = np.zeros(len(skel.joints))
        swapped = False
        reason = reason or "no exemplar matched"
    else:
        errors, swapped = score_joints(estimate.joints, truth, skel, cfg.side_swap)
        strict = score_joints(estimate.joints, truth, skel, False)[0]
        conf = estimate.confidence
    return QueryOutcome(
        query_id=q.id,
        exemplar_ids=ex_ids,
        best_exemplar=best.exemplar_id if best else None,
        errors=errors,
        confidence=conf,
        height=height,
        swapped=swapped,
        seconds=time.perf_counter() - t0,
        reason=reason,
        joints=None if best is None else estimate.joints,
        strict_errors=strict,
        torso=torso_length(truth, skel),
        detection_iou=detection_iou,
        detection_score=detection_score,
        person_score=person,
        confirmed=confirmed,
    )


#: ``run_queries(plan, params, progress)``: every query's outcome of a plan, in its order,
#: computed elsewhere (``gbdb.batch``: on a Dask cluster).
QueryRunner = Callable[[EvalPlan, Params, Callable[[int, int], None] | None], list]


def evaluate(
    library,
    cfg: EvalConfig,
    params: Params | None = None,
    progress: Callable[[int, int], None] | None = None,
    run_queries: QueryRunner | None = None,
) -> EvalReport:
    """Run the protocol over the database's labelled exemplars.

    ``params`` default to the evaluation's (:func:`gbdb.pipeline.settings_for`), which match
    what ``gbdb match`` does. ``run_queries`` computes the queries' outcomes elsewhere (a
    cluster); by default they are computed here, with ``cfg.workers`` processes for the full
    matches.

    Raises
    ------
    InputError
        If the database has no labelled exemplars of one template, or no query is selected.
    """
    params = settings_for("eval") if params is None else params
    plan = plan_evaluation(library, cfg)
    report = EvalReport(
        joints=list(plan.skeleton.joints),
        outcomes=[],
        config=plan.cfg,
        groups=joint_groups(plan.skeleton),
        refinement=params.match.refine.mode,
    )
    t_all = time.perf_counter()
    if run_queries is not None:
        report.outcomes = list(run_queries(plan, params, progress))
    else:
        caches: dict = {}
        with Matcher(library, params, workers=cfg.workers) as matcher:
            for k in range(len(plan.queries)):
                report.outcomes.append(evaluate_query(library, matcher, plan, k, caches, params))
                if progress:
                    progress(k + 1, len(plan.queries))
    report.seconds = time.perf_counter() - t_all
    return report


def evaluate_draws(
    library,
    cfg: EvalConfig,
    params: Params | None = None,
    draws: int = 1,
    progress: Callable[[int, int], None] | None = None,
    run_queries: QueryRunner | None = None,
) -> EvalReport:
    """The protocol under several exemplar draws, pooled into one report.

    A draw's mean moves with its seed about as much as most settings move it, so settings are
    better compared over several.

    Parameters
    ----------
    cfg : EvalConfig
        Draw k uses seed ``cfg.seed + k``.
    draws : int, at least 1
    run_queries : as in :func:`evaluate`

    Returns
    -------
    EvalReport
        Every draw's outcomes (a query counts once per draw, also in the bootstrap interval),
        with ``draws`` holding each draw's seed and mean.

    Raises
    ------
    InputError
        If ``draws`` is below 1, or as :func:`evaluate`.
    """
    if draws < 1:
        raise InputError(f"draws must be at least 1, got {draws}")
    reports = []
    for k in range(draws):
        step = None
        if progress is not None:

            def step(done: int, total: int, k: int = k) -> None:
                progress(k * total + done, draws * total)

        reports.append(
            evaluate(library, replace(cfg, seed=cfg.seed + k), params, step, run_queries)
        )
    first = reports[0]
    return EvalReport(
        joints=first.joints,
        outcomes=[o for r in reports for o in r.outcomes],
        config=first.config,
        seconds=sum(r.seconds for r in reports),
        groups=first.groups,
        draws=[(r.config.seed, r.mean_error()) for r in reports] if draws > 1 else [],
        refinement=first.refinement,
    )


def format_table(report: EvalReport) -> str:
    """The error table as text (pixels, % of height, PCK, bootstrap interval)."""
    lines = [
        f"{'joint':<12} {'n':>5} {'mean px':>8} {'std':>6} {'95% CI':>13} {'% H':>6} "
        f"{'PCK.05':>7} {'PCK.1':>6} {'PCK.2T':>7} {'strict':>7}"
    ]
    for row in report.table():
        lo, hi = row["ci95"]
        lines.append(
            f"{row['group']:<12} {row['n']:>5} {row['mean']:>8.2f} {row['std']:>6.2f} "
            f"{f'{lo:.1f}-{hi:.1f}':>13} {row['pct']:>6.2f} {row['pck05']:>7.2f} "
            f"{row['pck10']:>6.2f} {row['pck_torso']:>7.2f} {row['strict']:>7.2f}"
        )
    return "\n".join(lines)
