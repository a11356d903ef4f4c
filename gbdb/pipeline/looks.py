"""The joint models a box query's consensus is judged by (``gbdb.matching.joint_looks``),
learnt from the library's labelled exemplars once and kept: in this process, and with the
database (``derived/looks``) for the next process, since learning them reads every training
exemplar's image (about 20 s for 1000, 11 s for 100).

The stored models are named by a hash of what they are learnt from (the training exemplars'
ids, their labels' versions and their current descriptor files, whose names change with their
silhouettes and so with their boxes and never repeat for another exemplar, the template's
joints and sides, the learning settings and the format), so relabelling, adding or excluding
an exemplar learns new ones and nothing stale is ever used.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass

import numpy as np

from gbdb.joints import joints_array
from gbdb.matching import joint_looks as models
from gbdb.matching.joint_looks import LOOKS_FORMAT, JointLooks, learn_joint_looks
from gbdb.pipeline.appearance import exemplar_boxes
from gbdb.skeleton import Skeleton

#: (database root, url, key) -> models, the last few this process used.
_LOOKS: dict[tuple, JointLooks] = {}
_KEEP = 4


#: Seconds of learning per teaching exemplar on one core, without and with a small library's
#: shifted and rescaled windows (``benchmarks/README.md``), for telling the user what to wait.
SECONDS_PER_EXEMPLAR = 0.02
AUGMENTED_SECONDS_PER_EXEMPLAR = 0.11


def learning_seconds(n: int) -> int:
    """About how long learning the models from ``n`` exemplars takes, whole seconds."""
    n = min(int(n), models.MAX_TRAINING_EXEMPLARS)
    each = AUGMENTED_SECONDS_PER_EXEMPLAR if n < models.AUGMENT_BELOW else SECONDS_PER_EXEMPLAR
    return max(1, round(n * each))


def _too_few(n: int) -> bool:
    return n < max(2, models.MIN_TRAINING_EXEMPLARS)


def _remember(memo: tuple, looks: JointLooks) -> None:
    """Keep models for the next call in this process (the last ``_KEEP``)."""
    if memo not in _LOOKS and len(_LOOKS) >= _KEEP:
        _LOOKS.pop(next(iter(_LOOKS)))
    _LOOKS[memo] = looks


def training_exemplars(exemplar_ids) -> list[int]:
    """The exemplars the models learn from: at most ``MAX_TRAINING_EXEMPLARS`` of these,
    evenly spaced by id."""
    ids = sorted({int(e) for e in exemplar_ids})
    if len(ids) <= models.MAX_TRAINING_EXEMPLARS:
        return ids
    picks = np.linspace(0, len(ids) - 1, models.MAX_TRAINING_EXEMPLARS).round().astype(int)
    return [ids[i] for i in picks]


def joint_looks(library, exemplar_ids, skeleton: Skeleton) -> JointLooks | None:
    """The joint models learnt from these labelled exemplars of ``skeleton``'s template, or
    None when fewer than ``MIN_TRAINING_EXEMPLARS`` of them can teach (the consensus then
    goes without).

    Parameters
    ----------
    library : Library
    exemplar_ids : the exemplars to learn from (at most ``MAX_TRAINING_EXEMPLARS`` of them,
        evenly spaced by id; ``gbdb.matching.joint_looks``)
    skeleton : their template

    Raises
    ------
    InputError
        An exemplar's image no longer decodes (``gbdb check`` finds it).
    """
    return _joint_looks(library, exemplar_ids, skeleton)[0]


def _key(library, chosen: list[int], skeleton: Skeleton) -> str:
    """The name of the models learnt from ``chosen``: a hash of all they depend on."""
    versions = library.label_versions_of(chosen)
    # The descriptor files' names change with every new silhouette and never repeat for
    # another exemplar (an id may, once the newest exemplar is removed and another added).
    files = library.descriptor_files_of(chosen)
    learnt_from = [
        LOOKS_FORMAT,
        models.learning_settings(),
        skeleton.name,
        list(skeleton.joints),
        skeleton.mirror_permutation().tolist(),
        chosen,
        [versions.get(e, -1) for e in chosen],
        [files[e].name if e in files else None for e in chosen],
    ]
    what = json.dumps(learnt_from, separators=(",", ":"))
    return hashlib.sha256(what.encode()).hexdigest()[:32]


def _held(library, chosen: list[int], skeleton: Skeleton) -> tuple[tuple, JointLooks | None]:
    """The memo key of the models learnt from ``chosen``, and the models if this process
    holds them or the database stores them (stored ones are then held in this process)."""
    key = _key(library, chosen, skeleton)
    memo = (str(library.db.root), library.db.url, key)
    looks = _LOOKS.get(memo)
    if looks is None:
        data = library.derived.read("looks", key)
        looks = None if data is None else JointLooks.from_bytes(data)
        if looks is not None:
            _remember(memo, looks)
    return memo, looks


def looks_pending(library, exemplar_ids, skeleton: Skeleton) -> int:
    """How many exemplars :func:`joint_looks` would learn from now: 0 when the models are
    held already (in this process or stored; stored ones are then kept in this process, so
    the match that follows reads them once) or too few exemplars teach. Lets a command say
    before a match that it will take longer."""
    chosen = training_exemplars(exemplar_ids)
    if _too_few(len(chosen)) or _held(library, chosen, skeleton)[1] is not None:
        return 0
    return len(chosen)


def _joint_looks(library, exemplar_ids, skeleton: Skeleton) -> tuple[JointLooks | None, bool]:
    """:func:`joint_looks`, and whether it learnt them now."""
    chosen = training_exemplars(exemplar_ids)
    if _too_few(len(chosen)):
        return None, False
    memo, looks = _held(library, chosen, skeleton)
    if looks is not None:
        return looks, False
    infos = [i for i in library.list(ids=chosen) if i.labelled]
    if _too_few(len(infos)):
        return None, False
    images, boxes = exemplar_boxes(library, infos)
    poses = []
    for info in infos:
        xy, vis = joints_array(info.joints, skeleton)
        poses.append(np.where((vis > 0)[:, None], xy, np.nan))
    looks = learn_joint_looks(images, poses, boxes, skeleton)
    library.derived.write("looks", memo[2], looks.to_bytes())
    _remember(memo, looks)
    return looks, True


@dataclass(frozen=True)
class LooksReport:
    """What :func:`prepare_joint_looks` did for one template.

    Attributes
    ----------
    template : its name
    teachers : the labelled exemplars the models learn from (at most
        ``MAX_TRAINING_EXEMPLARS``)
    state : "learnt" (now), "current" (already stored) or "too few" (fewer than
        ``MIN_TRAINING_EXEMPLARS``: its box queries go without)
    seconds : the time it took
    """

    template: str
    teachers: int
    state: str
    seconds: float


def prepare_joint_looks(library) -> list[LooksReport]:
    """Learn, where they are not stored yet, the joint models every template's box queries
    use when matched against all its labelled exemplars (what ``gbdb match`` does without
    ``--exclude``), so that no match waits for them (``gbdb reindex --ranking``)."""
    by_template: dict[str, list[int]] = {}
    for s in library.summaries():
        if s.labelled:
            by_template.setdefault(s.template, []).append(s.id)
    out = []
    for template, ids in sorted(by_template.items()):
        t0 = time.perf_counter()
        teachers = len(training_exemplars(ids))
        looks, learnt = _joint_looks(library, ids, library.skeleton(template))
        state = "too few" if looks is None else "learnt" if learnt else "current"
        out.append(LooksReport(template, teachers, state, time.perf_counter() - t0))
    return out
