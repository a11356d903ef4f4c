"""One query matched against a database, as a document: the result JSON, the text report, the
pictures and COCO keypoint results.

The document's fields are described in ``docs/match-json.md``. Everything here works on plain
data (a :class:`~gbdb.matching.retrieve.Ranking` and the query it ranked); the command line only
prints what :func:`format_match` returns and writes what the picture functions draw.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from gbdb import draw
from gbdb.errors import InputError
from gbdb.matching.consensus import PoseEstimate
from gbdb.matching.match import MatchResult, Query
from gbdb.matching.query import prepare_query
from gbdb.matching.retrieve import Matcher, Ranking
from gbdb.params import Params
from gbdb.skeleton import Skeleton

#: Version of the match document; bump it when a field changes meaning or disappears.
DOCUMENT_VERSION = 2

#: Line brightness of correspondences in the explain picture: RANSAC inliers and outliers.
INLIER_WEIGHT = 1.0
OUTLIER_WEIGHT = 0.25
#: Correspondences drawn as lines in the explain picture (every matched point is drawn).
EXPLAIN_LINES = 60


@dataclass
class MatchRun:
    """One query matched against a set of exemplars.

    Attributes
    ----------
    name : str, what the query is called in reports (usually its file name)
    query : Query
    ranking : Ranking
    skeleton : Skeleton, the template of every exemplar considered
    timings : dict of str to float, seconds: ``query`` (foreground and features), ``ranking``
        (prefilter and full matches), ``total``
    """

    name: str
    query: Query
    ranking: Ranking
    skeleton: Skeleton
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def best(self) -> MatchResult | None:
        return self.ranking.best

    @property
    def estimate(self) -> PoseEstimate | None:
        """The pose combined from the best matches (``gbdb.matching.consensus``)."""
        return self.ranking.estimate


def with_mirror(params: Params, mirror: bool) -> Params:
    """``params`` with mirrored exemplars switched on or off."""
    if params.match.mirror == mirror:
        return params
    return replace(params, match=replace(params.match, mirror=mirror))


def labelled_exemplars(library, template: str | None = None) -> tuple[str, list[int]]:
    """The template to match against and the ids of its labelled exemplars.

    Parameters
    ----------
    library : gbdb.store.library.Library
    template : str, optional
        Needed only when the database holds labelled exemplars of several templates.

    Returns
    -------
    template : str
    ids : list of int, ascending

    Raises
    ------
    InputError
        No labelled exemplar (of that template), or several templates and none chosen.
    """
    infos = [i for i in library.list() if i.labelled]
    by_template: dict[str, list[int]] = {}
    for info in infos:
        by_template.setdefault(info.template, []).append(info.id)
    if not by_template:
        raise InputError("the database has no labelled exemplars to match against")
    if template is None:
        if len(by_template) > 1:
            names = ", ".join(f"{t} ({len(v)})" for t, v in sorted(by_template.items()))
            raise InputError(f"labelled exemplars of several templates: {names}; choose one")
        template = next(iter(by_template))
    if template not in by_template:
        raise InputError(
            f"no labelled exemplar of template {template!r} "
            f"(there are: {', '.join(sorted(by_template))})"
        )
    return template, sorted(by_template[template])


def run_match(
    library,
    matcher: Matcher,
    image: np.ndarray,
    exemplar_ids: list[int],
    skeleton: Skeleton,
    *,
    name: str = "query",
    mask: np.ndarray | None = None,
    background: np.ndarray | None = None,
    bbox: tuple[float, float, float, float] | None = None,
    top_k: int | None = -1,
    seed: int = 0,
) -> MatchRun:
    """Prepare a query image and rank the exemplars against it.

    Parameters
    ----------
    library : gbdb.store.library.Library (the one ``matcher`` reads)
    matcher : Matcher
    image : (H, W, 3) uint8 RGB
    exemplar_ids : the exemplars to consider
    skeleton : their template
    mask, background, bbox : the query's foreground, as in :func:`prepare_query`
    top_k : exemplars that pass the prefilter (-1: the parameters' default, None: all)
    seed : base seed of the per-exemplar RANSAC seeds

    Returns
    -------
    MatchRun

    Raises
    ------
    InputError
        The foreground is empty or the image has no edges (from :func:`prepare_query`).
    """
    t0 = time.perf_counter()
    # A box alone is turned into a silhouette by GrabCut guided by the exemplars' shapes.
    prior = library.shape_prior() if mask is None and background is None else None
    query = prepare_query(
        image,
        mask=mask,
        background=background,
        bbox=bbox,
        params=matcher.params,
        rng=seed,
        prior=prior,
    )
    t1 = time.perf_counter()
    ranking = matcher.rank(query, exemplar_ids, top_k=top_k, seed=seed)
    t2 = time.perf_counter()
    return MatchRun(
        name=name,
        query=query,
        ranking=ranking,
        skeleton=skeleton,
        timings={"query": t1 - t0, "ranking": t2 - t1, "total": t2 - t0},
    )


# -- the document ---------------------------------------------------------------------------------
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
        {"exemplar": e, "mirrored": m, "weight": _num(w)}
        for (e, m), w in zip(estimate.members, estimate.weights, strict=True)
    ]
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
        "exemplars_considered": int(run.ranking.considered),
        "fully_matched": len(run.ranking.fully_matched),
        "timings_ms": timings,
    }


FOREGROUND_TEXT = {
    "mask": "the given mask",
    "background": "background subtraction against the given plate",
    "grabcut": "GrabCut from the given box",
    "none": "none (the whole image is searched; give --mask, --background or --bbox for better "
    "results)",
}


def format_match(doc: dict) -> str:
    """The text report of a match document: foreground, best exemplar, joints, runners-up."""
    lines = [
        f"query: {doc['query']} ({doc['image_size'][0]} x {doc['image_size'][1]})",
        f"foreground: {FOREGROUND_TEXT.get(doc['foreground'], doc['foreground'])}",
        f"exemplars: {doc['exemplars_considered']} labelled ({doc['template']}), "
        f"{doc['fully_matched']} fully matched after the prefilter",
    ]
    best = doc["best"]
    if best is None:
        reasons = sorted({f["reason"] for f in doc["failed"]})
        lines.append(
            "no exemplar could be matched" + (f": {'; '.join(reasons)}" if reasons else "")
        )
        return "\n".join(lines)
    side = ", mirrored" if best["mirrored"] else ""
    lines.append(
        f"best: exemplar {best['exemplar']}{side}, score {best['score']:.4f} "
        f"(matching cost {best['cost']:.4f}, mean joint confidence {best['mean_confidence']:.2f})"
    )
    members = best["consensus_of"]
    if len(members) > 1:
        names = ", ".join(
            f"{m['exemplar']}{' (mirrored)' if m['mirrored'] else ''}" for m in members
        )
        lines.append(
            f"joints: the weighted geometric median of the best {len(members)} matches "
            f"(exemplars {names})"
        )
    if best.get("moved_inside"):
        lines.append(f"moved into the silhouette: {', '.join(best['moved_inside'])}")
    width = max(len(n) for n in best["joints"])
    lines.append(f"  {'joint':<{width}} {'x':>8} {'y':>8}  confidence")
    for name, j in best["joints"].items():
        if j["x"] is None:
            lines.append(f"  {name:<{width}} {'-':>8} {'-':>8}  (not labelled in the exemplar)")
        else:
            lines.append(f"  {name:<{width}} {j['x']:>8.1f} {j['y']:>8.1f}  {j['confidence']:.2f}")
    if best["part_rotations_deg"]:
        rot = ", ".join(f"{p} {a:+.0f}" for p, a in best["part_rotations_deg"].items())
        lines.append(f"part rotations (degrees): {rot}")
    if doc["runners_up"]:
        lines.append("runners-up:")
        for r in doc["runners_up"]:
            side = "mirrored" if r["mirrored"] else ""
            lines.append(
                f"  exemplar {r['exemplar']:>5}  score {r['score']:.4f}  cost {r['cost']:.4f}  "
                f"{side}".rstrip()
            )
    t = doc["timings_ms"]
    lines.append(
        f"time: {t['total']:.0f} ms (query {t['query']:.0f} ms, ranking {t['ranking']:.0f} ms)"
    )
    return "\n".join(lines)


# -- pictures -------------------------------------------------------------------------------------
def result_picture(run: MatchRun, scale: int = 2) -> np.ndarray:
    """The query with the estimated joints (red) and limbs (green), like the paper's figures.

    Returns
    -------
    (H * scale, W * scale, 3) uint8; the bare (enlarged) query when nothing matched
    """
    if run.estimate is None:
        joints = np.full((len(run.skeleton.joints), 2), np.nan)
    else:
        joints = run.estimate.joints
    return draw.draw_skeleton(run.query.image, joints, run.skeleton, scale=scale)


def explain_picture(
    run: MatchRun, matcher: Matcher, scale: int = 2, max_lines: int = EXPLAIN_LINES
) -> np.ndarray:
    """Exemplar and query side by side with the best match's correspondences (Figure 3).

    Every matched point is drawn; lines join an evenly spread subset of at most ``max_lines``
    pairs (all 250 make a solid band that hides what goes where), RANSAC inliers bright and
    outliers faint. The exemplar is shown as it was matched (flipped when the mirrored exemplar
    won), with its labelled skeleton; the query with the transferred one. Each part's rotation,
    when the matcher found one, is written (part name and degrees) beside the part in the query.

    Parameters
    ----------
    run : MatchRun
    matcher : Matcher, the one that ranked ``run`` (its library and exemplar cache)
    scale : enlargement of both images, so points and text stay readable
    max_lines : correspondences drawn as lines

    Returns
    -------
    (scale * max(H1, H2) + 20, scale * (W1 + W2) + 10, 3) uint8

    Raises
    ------
    InputError
        Nothing matched, so there is nothing to explain.
    """
    import cv2

    best = run.best
    if best is None:
        raise InputError("no exemplar matched the query: nothing to explain")
    library = matcher.library
    ex_image = library.load_image(library.get(best.exemplar_id))
    exemplar = matcher.source.get(best.exemplar_id, best.mirrored)
    if best.mirrored:
        ex_image = np.ascontiguousarray(ex_image[:, ::-1])

    def big(img):
        return cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)

    n = len(best.src)
    keep = np.unique(np.linspace(0, n - 1, min(n, max_lines)).round().astype(int)) if n else []
    inl = np.asarray(best.inliers, bool)[keep]
    weights = np.where(inl, INLIER_WEIGHT, OUTLIER_WEIGHT)
    side = " (mirrored)" if best.mirrored else ""
    canvas = draw.draw_correspondences(
        big(ex_image),
        big(run.query.image),
        best.src[keep] * scale,
        best.dst[keep] * scale,
        weights=weights,
        exemplar_joints=exemplar.joints * scale,
        query_joints=best.joints * scale,
        skeleton=run.skeleton,
        captions=(
            f"exemplar {best.exemplar_id}{side}",
            f"query: score {best.score:.3f}, {int(np.sum(best.inliers))}/{n} inliers",
        ),
    )
    if best.part_rotations:
        _label_rotations(
            canvas, run, best, scale, offset_x=scale * ex_image.shape[1] + 10, offset_y=20
        )
    return canvas


def _label_rotations(canvas, run, best, scale: int, offset_x: int, offset_y: int) -> None:
    import cv2

    skel = run.skeleton
    placed: list[tuple[float, float]] = []
    for part_name, theta in best.part_rotations.items():
        if part_name not in skel.part_names or abs(math.degrees(theta)) < 0.5:
            continue  # unknown to the template, or unturned: nothing worth a label
        part = skel.part(part_name)
        xy = best.joints[[skel.joint_index(j) for j in part.joints]]
        xy = xy[np.isfinite(xy).all(axis=1)]
        if not len(xy):
            continue
        cx, cy = xy.mean(axis=0) * scale
        # Paired limbs often overlap in a side view: move a label down past the ones placed.
        while any(abs(cy - py) < 14 and abs(cx - px) < 120 for px, py in placed):
            cy += 14
        placed.append((cx, cy))
        at = (int(cx + offset_x + 6), int(cy + offset_y))
        text = f"{part_name} {math.degrees(theta):+.0f} deg"
        # White under magenta: readable on any background.
        for colour, thick in (((255, 255, 255), 3), ((200, 0, 200), 1)):
            cv2.putText(
                canvas, text, at, cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, thick, cv2.LINE_AA
            )


# -- COCO keypoint results ------------------------------------------------------------------------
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


def available_refinement() -> str | None:
    """``"chains"`` when the chain-wise refinement (``gbdb.matching.refine``, section 3.3.2) is
    installed, else None: the commands use it by default once it exists."""
    import importlib.util

    return "chains" if importlib.util.find_spec("gbdb.matching.refine") is not None else None


# -- batch queries --------------------------------------------------------------------------------
@dataclass
class BatchQuery:
    """One person to match in a batch: an image and what is known of its foreground.

    Attributes
    ----------
    name : str, for messages
    image_file : Path
    image_id : the id written into the results (the COCO file's, else from the file name)
    bbox : (x, y, w, h) or None, GrabCut's starting box when there is no mask
    mask_file : Path or None, a silhouette PNG
    segmentation : COCO polygons or RLE, or None
    uses_plate : whether a background plate (if one is given) applies to this query
    """

    name: str
    image_file: object
    image_id: object
    bbox: tuple[float, float, float, float] | None = None
    mask_file: object = None
    segmentation: object = None
    uses_plate: bool = True

    def mask(self, shape: tuple[int, ...]) -> np.ndarray | None:
        """The silhouette, (H, W) bool, for an image of ``shape``; None without one."""
        from gbdb import imageio
        from gbdb.formats.coco import segmentation_mask

        hw = (int(shape[0]), int(shape[1]))
        if self.mask_file is not None:
            return imageio.load_mask(self.mask_file, hw)
        return segmentation_mask(self.segmentation, hw, self.name)


def image_queries(files, bbox: tuple[float, float, float, float] | None = None) -> list[BatchQuery]:
    """Batch queries for plain image files.

    The image id is the file's stem as an integer when it is one (``000123.png`` -> 123, as in
    COCO's own file names), else the file name.
    """
    from pathlib import Path

    out = []
    for f in files:
        p = Path(f)
        image_id = int(p.stem) if p.stem.isdigit() else p.name
        out.append(BatchQuery(name=str(p), image_file=p, image_id=image_id, bbox=bbox))
    return out


def coco_queries(path) -> list[BatchQuery]:
    """One batch query per person annotation of a COCO file (images without one: the image).

    The silhouette is the annotation's ``mask_file``, else its ``segmentation``, else GrabCut
    from its ``bbox``; an image without annotations is searched whole. Image files are read
    relative to the COCO file.

    Raises
    ------
    InputError
        The file is missing, not JSON, or lacks ``images``.
    """
    import json
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        data = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("images"), list):
        raise InputError(f"{path}: expected a COCO object with a list of images")
    base = path.parent
    cats = [c for c in data.get("categories") or [] if isinstance(c, dict)]
    person_ids = {c.get("id") for c in cats if c.get("keypoints")} or {c.get("id") for c in cats}
    by_image: dict = {}
    for ann in data.get("annotations") or []:
        if not isinstance(ann, dict) or "image_id" not in ann:
            raise InputError(f"{path}: an annotation without image_id")
        if person_ids and ann.get("category_id", next(iter(person_ids))) not in person_ids:
            continue
        by_image.setdefault(ann["image_id"], []).append(ann)
    out = []
    for img in data["images"]:
        if not isinstance(img, dict) or "id" not in img or "file_name" not in img:
            raise InputError(f"{path}: an image without id or file_name")
        file = base / img["file_name"]
        anns = by_image.get(img["id"], [])
        if not anns:
            out.append(BatchQuery(name=str(img["file_name"]), image_file=file, image_id=img["id"]))
        for ann in anns:
            box = ann.get("bbox")
            box = tuple(float(v) for v in box) if isinstance(box, list) and len(box) == 4 else None
            out.append(
                BatchQuery(
                    name=f"{img['file_name']} (annotation {ann.get('id', '?')})",
                    image_file=file,
                    image_id=img["id"],
                    bbox=box,
                    mask_file=base / ann["mask_file"] if ann.get("mask_file") else None,
                    segmentation=ann.get("segmentation") or None,
                    uses_plate=False,
                )
            )
    return out
