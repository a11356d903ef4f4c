"""The match document: one query's result as JSON (``docs/match-json.md``), and its COCO
keypoint result.

Everything here reads a :class:`gbdb.pipeline.MatchRun` and returns plain, JSON-serialisable
data; the command line prints or writes it.
"""

from __future__ import annotations

import math

import numpy as np

from gbdb.matching.consensus import PoseEstimate
from gbdb.matching.match import MatchResult
from gbdb.pipeline import MatchRun
from gbdb.pipeline.people import PeopleRun
from gbdb.skeleton import Skeleton

#: Version of the match document; bump it when a field changes meaning or disappears.
DOCUMENT_VERSION = 5


def _num(v: float, digits: int = 3) -> float | None:
    # JSON has no NaN: a joint that could not be placed is null.
    return round(float(v), digits) if math.isfinite(float(v)) else None


def joints_dict(skeleton: Skeleton, joints: np.ndarray, confidence: np.ndarray | None) -> dict:
    """``{name: {"x", "y", "confidence"}}`` in template order; null where not estimated.

    Parameters
    ----------
    joints : (J, 2) float, NaN where absent
    confidence : (J,) float in [0, 1], or None
    """
    conf = np.zeros(len(skeleton.joints)) if confidence is None else np.asarray(confidence, float)
    out = {}
    for k, name in enumerate(skeleton.joints):
        x, y = joints[k]
        placed = math.isfinite(x) and math.isfinite(y)
        out[name] = {
            "x": _num(x, 2),
            "y": _num(y, 2),
            "confidence": _num(conf[k]) if placed else None,
        }
    return out


def result_dict(result: MatchResult, skeleton: Skeleton, *, with_joints: bool = True) -> dict:
    """One exemplar's match: id, cost, side, and (optionally) its joints and part rotations."""
    out: dict = {
        "exemplar": int(result.exemplar_id),
        "ok": bool(result.ok),
        "score": _num(result.score, 5) if result.ok else None,
        "cost": _num(result.cost, 5) if result.ok else None,
        "mirrored": bool(result.mirrored),
    }
    if not result.ok:
        out["reason"] = result.reason
        return out
    if with_joints:
        out["match_cost"] = _num(result.match_cost, 5)
        out["dist_cost"] = _num(result.dist_cost, 5)
        out["joints"] = joints_dict(skeleton, result.joints, result.confidence)
        out["part_rotations_deg"] = {
            part: round(math.degrees(theta), 2) for part, theta in result.part_rotations.items()
        }
        out["mean_confidence"] = _num(mean_confidence(result))
    return out


def best_dict(run: MatchRun) -> dict:
    """The best match, with the estimated joints (the consensus of the best few matches)."""
    best, estimate = run.best, run.estimate
    out = result_dict(best, run.skeleton)
    out["exemplar_joints"] = out.pop("joints")
    out["joints"] = joints_dict(run.skeleton, estimate.joints, estimate.confidence)
    out["consensus_of"] = [
        {"exemplar": e, "mirrored": m, "weight": _num(w), "by": by, "edge_vote": _num(v)}
        for (e, m), w, by, v in zip(
            estimate.members, estimate.weights, estimate.sources, estimate.edge_votes, strict=True
        )
    ]
    if estimate.look_votes is not None:
        for member, votes in zip(out["consensus_of"], estimate.look_votes, strict=True):
            member["look_votes"] = {
                n: _num(v, 4) for n, v in zip(run.skeleton.joints, votes, strict=True)
            }
    out["moved_inside"] = [
        n for n, f in zip(run.skeleton.joints, estimate.moved_inside, strict=True) if f
    ]
    out["mean_confidence"] = _num(mean_confidence(estimate))
    return out


def mean_confidence(pose: MatchResult | PoseEstimate) -> float:
    """Mean confidence of the joints a match or an estimate placed (0 when none)."""
    if pose.joints is None or pose.confidence is None:
        return 0.0
    placed = np.isfinite(pose.joints).all(axis=1)
    return float(np.mean(pose.confidence[placed])) if placed.any() else 0.0


def match_document(run: MatchRun, top_n: int = 5) -> dict:
    """The result JSON of one match (``docs/match-json.md``).

    Parameters
    ----------
    run : MatchRun
    top_n : runners-up listed after the best

    Returns
    -------
    dict, JSON-serialisable (no NaN)
    """
    best = run.best
    ok = [r for r in run.ranking.results if r.ok]
    runners = ok[1 : 1 + max(0, top_n)] if best is not None else []
    failed = [r for r in run.ranking.results if not r.ok]
    timings = {k: round(1000 * v, 1) for k, v in run.timings.items()}
    if best is not None:
        timings.update(
            {f"best_{k}": round(1000 * v, 1) for k, v in best.timings.items() if k != "total"}
        )
    q = run.query
    return {
        "version": DOCUMENT_VERSION,
        "query": run.name,
        "foreground": q.foreground,
        "image_size": [int(q.image.shape[1]), int(q.image.shape[0])],
        "person_box": None if q.bbox is None else [round(float(v), 1) for v in q.bbox],
        "template": run.skeleton.name,
        "best": None if best is None else best_dict(run),
        "runners_up": [result_dict(r, run.skeleton, with_joints=False) for r in runners],
        "failed": [
            {"exemplar": int(r.exemplar_id), "mirrored": bool(r.mirrored), "reason": r.reason}
            for r in failed
        ],
        "people": [person_entry(run)],
        "exemplars_considered": int(run.ranking.considered),
        "fully_matched": len(run.ranking.fully_matched),
        "timings_ms": timings,
    }


def coco_result(run: MatchRun, image_id, category_id: int = 1) -> dict | None:
    """A COCO keypoint result for the estimated pose, in the template's joint order.

    Joints the match could not place are ``0, 0, 0``; placed ones have visibility 1 (COCO's
    evaluation ignores it for results). The score is the mean joint confidence.

    Returns
    -------
    dict with image_id, category_id, keypoints (3 J floats), score; None if nothing matched
    """
    estimate = run.estimate
    if estimate is None:
        return None
    kp: list[float] = []
    for x, y in estimate.joints:
        if math.isfinite(x) and math.isfinite(y):
            kp += [round(float(x), 2), round(float(y), 2), 1]
        else:
            kp += [0, 0, 0]
    return {
        "image_id": image_id,
        "category_id": category_id,
        "keypoints": kp,
        "score": round(mean_confidence(estimate), 4),
    }


def person_entry(run: MatchRun, detection=None, person_score: float | None = None) -> dict:
    """One person of a photo: box, detection and person scores, joints and confidences.

    Parameters
    ----------
    run : MatchRun of the person's query
    detection : gbdb.segmentation.detect.Detection, or None when the foreground was given
    person_score : the detection's person score (``gbdb.pipeline.people.person_score``), or
        None when the foreground was given

    Returns
    -------
    dict: ``box`` (the person's own box, the detection's when one found them), ``score`` (the
    detection's, null when given), ``person_score`` (null when given), ``foreground``,
    ``joints`` (as ``best.joints``, null when nothing matched), ``mean_confidence``
    """
    estimate = run.estimate
    box = detection.box if detection is not None else run.query.bbox
    return {
        "box": None if box is None else [round(float(v), 1) for v in box],
        "score": None if detection is None else _num(detection.score, 4),
        "person_score": None if person_score is None else _num(person_score, 4),
        "foreground": run.query.foreground,
        "joints": None
        if estimate is None
        else joints_dict(run.skeleton, estimate.joints, estimate.confidence),
        "mean_confidence": None if estimate is None else _num(mean_confidence(estimate)),
    }


def people_document(people: PeopleRun, top_n: int = 5) -> dict:
    """The result JSON of a photo whose people the detector found (``docs/match-json.md``).

    The top-level fields are those of the best-scoring detection's match, as for a single
    person, with ``foreground`` ``detect``; ``people`` lists everyone posed, best first.
    """
    first = people.people[0]
    doc = match_document(first.run, top_n)
    doc["foreground"] = "detect"
    doc["people"] = [person_entry(p.run, p.detection, p.score) for p in people.people]
    doc["people_found"] = len(people.people)
    doc["boxes_proposed"] = int(people.detections)
    doc["timings_ms"].update({f"people_{k}": round(1000 * v, 1) for k, v in people.timings.items()})
    return doc


def no_person_document(
    name: str, image_size: tuple[int, int], template: str, proposed: int = 0
) -> dict:
    """The result JSON of a photo in which the detector found nobody: ``people`` is empty and
    ``best`` null; ``proposed`` boxes were posed and none confirmed as a person."""
    return {
        "version": DOCUMENT_VERSION,
        "query": name,
        "foreground": "detect",
        "image_size": [int(image_size[0]), int(image_size[1])],
        "person_box": None,
        "template": template,
        "best": None,
        "people": [],
        "people_found": 0,
        "boxes_proposed": int(proposed),
    }


def coco_people_results(people: PeopleRun, image_id, category_id: int = 1) -> list[dict]:
    """One COCO keypoint result per person posed, each with its ``bbox``, the detection's
    ``detection_score`` and ``person_score`` beside the mean joint confidence ``score``."""
    out = []
    for p in people.people:
        entry = coco_result(p.run, image_id, category_id)
        if entry is None:
            continue
        entry["bbox"] = [round(float(v), 1) for v in p.detection.box]
        entry["detection_score"] = round(float(p.detection.score), 4)
        entry["person_score"] = round(float(p.score), 4)
        out.append(entry)
    return out
