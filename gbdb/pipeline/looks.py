"""The joint models a box query's consensus is judged by (``gbdb.matching.joint_looks``),
learnt from the library's labelled exemplars once and kept: in this process, and with the
database (``derived/looks``) for the next process, since learning them reads every training
exemplar's image (about 20 s for 1000).

The stored models are named by a hash of what they are learnt from (the training exemplars'
ids, their labels' versions and their current descriptor sets, which change with their
silhouettes and so with their boxes), so relabelling, adding or excluding an exemplar learns
new ones and nothing stale is ever used.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

from gbdb.joints import joints_array
from gbdb.matching import joint_looks as models
from gbdb.matching.joint_looks import LOOKS_FORMAT, JointLooks, learn_joint_looks
from gbdb.pipeline.appearance import exemplar_boxes
from gbdb.skeleton import Skeleton

#: (database root, url, key) -> models, the last few this process used.
_LOOKS: dict[tuple, JointLooks] = {}
_KEEP = 4


def training_exemplars(exemplar_ids) -> list[int]:
    """The exemplars the models learn from: at most ``MAX_TRAINING_EXEMPLARS`` of these,
    evenly spaced by id."""
    ids = sorted({int(e) for e in exemplar_ids})
    step = max(1, -(-len(ids) // models.MAX_TRAINING_EXEMPLARS))
    return ids[::step]


def joint_looks(
    library, exemplar_ids, skeleton: Skeleton, descriptor_rows: np.ndarray | None = None
) -> JointLooks | None:
    """The joint models learnt from these labelled exemplars of ``skeleton``'s template, or
    None when fewer than ``MIN_TRAINING_EXEMPLARS`` of them can teach (the consensus then
    goes without).

    Parameters
    ----------
    library : Library
    exemplar_ids : the exemplars to learn from (at most ``MAX_TRAINING_EXEMPLARS`` of them,
        evenly spaced by id; ``gbdb.matching.joint_looks``)
    skeleton : their template
    descriptor_rows : (len(exemplar_ids),) int, their current descriptor set rows as already
        read (``ExemplarSummary.descriptor_row``, -1 for none); read here when None
    """
    given = [int(e) for e in exemplar_ids]
    chosen = training_exemplars(given)
    if len(chosen) < max(2, models.MIN_TRAINING_EXEMPLARS):
        return None
    versions = library.label_versions_of(chosen)
    if descriptor_rows is None:
        rows = library.descriptor_rows_of(np.asarray(chosen, np.int64))
    else:
        row_of = dict(zip(given, np.asarray(descriptor_rows).tolist(), strict=True))
        rows = np.asarray([row_of[e] for e in chosen], np.int64)
    learnt_from = [
        LOOKS_FORMAT,
        skeleton.name,
        list(skeleton.joints),
        chosen,
        [versions.get(e, -1) for e in chosen],
        rows.tolist(),
    ]
    what = json.dumps(learnt_from, separators=(",", ":"))
    key = hashlib.sha256(what.encode()).hexdigest()[:32]
    memo = (str(library.db.root), library.db.url, key)
    looks = _LOOKS.get(memo)
    if looks is not None:
        return looks
    data = library.derived.read("looks", key)
    looks = None if data is None else JointLooks.from_bytes(data)
    if looks is None:
        infos = [i for i in library.list(ids=chosen) if i.labelled]
        if len(infos) < max(2, models.MIN_TRAINING_EXEMPLARS):
            return None
        images, boxes = exemplar_boxes(library, infos)
        poses = []
        for info in infos:
            xy, vis = joints_array(info.joints, skeleton)
            poses.append(np.where((vis > 0)[:, None], xy, np.nan))
        looks = learn_joint_looks(images, poses, boxes, skeleton)
        library.derived.write("looks", key, looks.to_bytes())
    if len(_LOOKS) >= _KEEP:
        _LOOKS.pop(next(iter(_LOOKS)))
    _LOOKS[memo] = looks
    return looks
