"""The pictures of a match: the estimate over the query, and the best match explained."""

from __future__ import annotations

import numpy as np

from gbdb import draw
from gbdb.errors import InputError
from gbdb.pipeline.matcher import Matcher, MatchRun
from gbdb.pipeline.people import PeopleRun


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


def people_picture(people: PeopleRun, scale: int = 2) -> np.ndarray:
    """The photo with everyone found: each person's box with its detection and person scores,
    the silhouette GrabCut made from it, and the estimated skeleton, with a legend below.

    Returns
    -------
    (H * scale + legend, W * scale, 3) uint8
    """
    drawn = [
        {
            "joints": estimate_joints(p.run),
            "box": p.detection.box,
            "text": box_text(p.detection, p.score),
            "outline": p.run.query.mask if p.run.query.mask is not None else None,
        }
        for p in people.people
    ]
    skeleton = people.people[0].run.skeleton
    return draw.draw_people(people.image, drawn, skeleton, scale=scale)


def box_text(detection, person_score: float | None = None) -> str:
    """What is written on a detected person's box: the detection's score, then the person
    score that confirmed it."""
    text = f"{detection.score:.2f}"
    if person_score is not None and np.isfinite(person_score):
        text += f" / {person_score:.2f}"
    return text


def explain_picture(
    run: MatchRun, matcher: Matcher, scale: int = 2, detection=None, person_score=None
) -> np.ndarray:
    """The best match's exemplar beside the query, with its correspondences and the estimate;
    the query side also shows the silhouette used and, for a person the detector found, the
    box and its score. When the estimate is a consensus of several members, a third panel
    shows each member's joints as large as its vote at that joint.

    Parameters
    ----------
    run : MatchRun
    matcher : the Matcher that ranked ``run`` (its library and exemplar loader)
    scale : enlargement of both images
    detection : gbdb.segmentation.detect.Detection that found the person, or None
    person_score : float, the person score that confirmed it, or None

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
        query_box=None if detection is None else detection.box,
        box_text=None if detection is None else box_text(detection, person_score),
        query_outline=run.query.mask,
        consensus=_consensus(run),
    )


def _consensus(run: MatchRun) -> dict | None:
    """The votes panel's arguments (``draw.draw_votes``), or None for a single member."""
    est = run.estimate
    if est is None or est.member_joints is None or len(est.member_joints) < 2:
        return None
    return {
        "member_joints": est.member_joints,
        "joint_weights": est.joint_weights,
        "sources": est.sources,
        "estimate": estimate_joints(run),
    }
