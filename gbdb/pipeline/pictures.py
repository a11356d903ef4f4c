"""The pictures of a match: the estimate over the query, and the best match explained."""

from __future__ import annotations

import numpy as np

from gbdb import draw
from gbdb.errors import InputError
from gbdb.pipeline.matcher import Matcher, MatchRun


def result_picture(run: MatchRun, scale: int = 2) -> np.ndarray:
    """The query with the estimated joints (red) and limbs (green), like the paper's figures.

    Returns
    -------
    (H * scale, W * scale, 3) uint8; the bare (enlarged) query when nothing matched
    """
    joints = estimate_joints(run)
    return draw.draw_skeleton(run.query.image, joints, run.skeleton, scale=scale)


def estimate_joints(run: MatchRun) -> np.ndarray:
    """(J, 2) the estimated joints, NaN everywhere when nothing matched."""
    if run.estimate is None:
        return np.full((len(run.skeleton.joints), 2), np.nan)
    return run.estimate.joints


def explain_picture(run: MatchRun, matcher: Matcher, scale: int = 2) -> np.ndarray:
    """The best match's exemplar beside the query, with its correspondences and the estimate.

    Parameters
    ----------
    run : MatchRun
    matcher : the Matcher that ranked ``run`` (its library and exemplar loader)
    scale : enlargement of both images

    Raises
    ------
    InputError
        Nothing matched, so there is nothing to explain.
    """
    best = run.best
    if best is None:
        raise InputError("no exemplar matched the query: nothing to explain")
    library = matcher.library
    ex_image = library.load_image(library.get(best.exemplar_id))
    exemplar = matcher.source.get(best.exemplar_id, best.mirrored)
    if best.mirrored:
        ex_image = np.ascontiguousarray(ex_image[:, ::-1])
    side = " (mirrored)" if best.mirrored else ""
    n = len(best.src)
    return draw.explain_picture(
        ex_image,
        run.query.image,
        src=best.src,
        dst=best.dst,
        inliers=best.inliers,
        skeleton=run.skeleton,
        exemplar_joints=exemplar.joints,
        query_joints=estimate_joints(run),
        part_rotations=best.part_rotations,
        captions=(
            f"exemplar {best.exemplar_id}{side}",
            f"query: score {best.score:.3f}, {int(np.sum(best.inliers))}/{n} inliers",
        ),
        scale=scale,
    )
