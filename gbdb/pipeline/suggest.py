"""Joint suggestions for the label page: match an exemplar against the other labelled ones.

An exemplar being labelled already has its image and silhouette in the database, so it is matched
like any query: the best of the other labelled exemplars of its template are deformed onto it,
and the weighted geometric median of their transferred joints is a first guess the labeller
corrects. The exemplar never matches itself (that would only hand back its own labels).

The matcher of one suggestion is kept for the next (per library and settings), with the
exemplars it loaded and, for a library of ``POOL_MIN_CANDIDATES`` or more, a pool of two worker
processes that keep theirs: loading the exemplars (catalog row, descriptor file) costs about as
much as the matches themselves, and two workers halve the matches. An exemplar is loaded again,
here and in the workers, once its version, update time or descriptors change, so a suggestion
never uses joints older than the last save.
"""

from __future__ import annotations

import math
import threading
import weakref

import numpy as np

from gbdb.errors import InputError
from gbdb.params import Params
from gbdb.pipeline.exemplars import ExemplarSource
from gbdb.pipeline.matcher import Matcher
from gbdb.pipeline.query import prepare_query
from gbdb.pipeline.uses import settings_for

#: Candidates from which suggestions use a pool of worker processes: below it the matches are
#: too few and quick for two processes to pay.
POOL_MIN_CANDIDATES = 50
#: Workers of that pool.
POOL_WORKERS = 2

_MATCHERS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
# The label server answers requests on threads; one suggestion at a time per process keeps the
# shared caches consistent (and two matches at once would only share the same cores).
_LOCK = threading.Lock()


def suggest_joints(
    library,
    exemplar_id: int,
    *,
    params: Params | None = None,
    seed: int = 0,
    among: list[int] | None = None,
) -> dict | None:
    """Joints for an exemplar, estimated from the best matches among the other labelled ones.

    Parameters
    ----------
    library : gbdb.store.library.Library
    exemplar_id : the exemplar to suggest joints for (labelled or not)
    params : settings; None for the suggestions' own (:func:`gbdb.pipeline.settings_for`)
    seed : base seed of the sampling and RANSAC (equal seeds give equal suggestions)
    among : match only against these exemplars (those labelled, of its template, not itself);
        None for every labelled exemplar of its template

    Returns
    -------
    dict or None
        ``{"exemplar": id of the best match, "cost": float, "confidence": mean joint
        confidence, "mirrored": bool, "joints": {name: {"x", "y", "confidence"}}}`` with the
        joints in template order (a joint the matched exemplar lacks is left out). None when no
        other exemplar of the template is labelled, or none could be matched.

    Raises
    ------
    NotFoundError
        No exemplar ``exemplar_id``.
    InputError
        The exemplar's silhouette is empty or its image has no edges.
    """
    params = settings_for("suggest") if params is None else params
    with _LOCK:
        ranking, skel = _ranking(library, exemplar_id, params, seed, among)
    best = None if ranking is None else ranking.best
    if best is None:
        return None
    estimate = ranking.estimate
    joints = {}
    placed = []
    for k, name in enumerate(skel.joints):
        x, y = (float(v) for v in estimate.joints[k])
        if not (math.isfinite(x) and math.isfinite(y)):
            continue
        c = float(estimate.confidence[k])
        placed.append(c)
        joints[name] = {"x": x, "y": y, "confidence": c}
    return {
        "exemplar": int(best.exemplar_id),
        "cost": float(best.cost),
        "confidence": float(np.mean(placed)) if placed else 0.0,
        "mirrored": bool(best.mirrored),
        "joints": joints,
    }


def least_confident(
    library,
    exemplar_ids: list[int],
    n: int,
    *,
    params: Params | None = None,
    seed: int = 0,
    progress=None,
    among: list[int] | None = None,
) -> list[tuple[int, float, dict | None]]:
    """The ``n`` exemplars whose estimated poses are least confident: where a label teaches
    the library most.

    Each exemplar is matched against the labelled ones as for its suggestion; the estimate's
    mean joint confidence (the best match's own times the members' agreement) says how sure
    the library already is of that pose. An exemplar the library cannot estimate at all (no
    labelled exemplar of its template, no edges, nothing matched) is the least confident of
    all, at 0.

    Parameters
    ----------
    library : Library
    exemplar_ids : the exemplars to choose among (the unlabelled ones, typically)
    n : how many to return
    params, seed, among : as for :func:`suggest_joints`
    progress : called as ``progress(done, total)`` after each estimate

    Returns
    -------
    list of (exemplar id, confidence, suggestion or None)
        Least confident first; equal confidences in id order. The suggestions are those
        :func:`suggest_joints` gives, so the label page can offer them at once.
    """
    ids = sorted({int(e) for e in exemplar_ids})
    scored = []
    for k, eid in enumerate(ids):
        try:
            got = suggest_joints(library, eid, params=params, seed=seed, among=among)
        except InputError:
            got = None
        scored.append((eid, 0.0 if got is None else float(got["confidence"]), got))
        if progress is not None:
            progress(k + 1, len(ids))
    scored.sort(key=lambda t: (t[1], t[0]))
    return scored[: max(0, int(n))]


def _ranking(library, exemplar_id, params, seed, among=None):
    info = library.get(exemplar_id)
    infos = library.summaries()
    allowed = None if among is None else {int(e) for e in among}
    others = [
        i.id
        for i in infos
        if i.labelled
        and i.template == info.template
        and i.id != info.id
        and (allowed is None or i.id in allowed)
    ]
    if not others:
        return None, None
    skel = library.skeleton(info.template)
    query = prepare_query(
        library.load_image(info), mask=library.load_mask(info), params=params, rng=seed
    )
    matcher = _matcher(library, params, len(others))
    matcher.source.sync(infos)
    return matcher.rank(query, others, skel, seed=seed), skel


def _matcher(library, params: Params, n_candidates: int) -> Matcher:
    """The library's kept matcher for these settings, with a pool once the library is large
    enough for one to pay; its workers start from a fork server, since the label server that
    asks has threads of its own."""
    workers = POOL_WORKERS if n_candidates >= POOL_MIN_CANDIDATES else 1
    kept = _MATCHERS.setdefault(library, {})
    matcher = kept.get((params, workers))
    if matcher is None:
        source = next((m.source for m in kept.values()), None) or ExemplarSource(library)
        matcher = Matcher(library, params, workers, source=source, start_method="forkserver")
        kept[(params, workers)] = matcher
    return matcher
