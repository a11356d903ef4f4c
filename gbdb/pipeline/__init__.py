"""The one path from an image to a pose, and from a labelled image to a stored exemplar.

Every caller (``gbdb match`` and its batch form, ``gbdb eval``, the label page's suggestions, the
demo, COCO import) goes through these functions, with the defaults of each use stated once in
:mod:`gbdb.pipeline.uses`::

    image -> prepare_query -> Matcher.rank -> MatchRun (estimate_pose does all three)
    image -> prepare_exemplar -> Library.add_exemplar (add_exemplar does both)
"""

from gbdb.pipeline.exemplars import ExemplarSource
from gbdb.pipeline.library import (
    PreparedExemplar,
    add_empty_photo,
    add_exemplar,
    check,
    default_template,
    part_masks,
    point_parts,
    prepare_exemplar,
    reindex,
    set_joints,
    set_labels,
    set_part_masks,
    shape_prior,
    store_prepared,
    store_shapes,
)
from gbdb.pipeline.matcher import Matcher, MatchRun, estimate_pose
from gbdb.pipeline.query import prepare_query
from gbdb.pipeline.suggest import least_confident, suggest_joints
from gbdb.pipeline.uses import settings_for

__all__ = [
    "ExemplarSource",
    "MatchRun",
    "Matcher",
    "PreparedExemplar",
    "add_empty_photo",
    "add_exemplar",
    "check",
    "default_template",
    "estimate_pose",
    "part_masks",
    "point_parts",
    "prepare_exemplar",
    "prepare_query",
    "reindex",
    "set_joints",
    "set_labels",
    "set_part_masks",
    "settings_for",
    "shape_prior",
    "store_prepared",
    "store_shapes",
    "least_confident",
    "suggest_joints",
]
