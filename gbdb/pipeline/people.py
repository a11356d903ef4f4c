"""A photo alone: find each person in it (``gbdb.segmentation.detect``), then each one's pose
through the box path (GrabCut with the shape prior, ``estimate_pose`` with ``bbox=``).

The detector is learnt from the candidate exemplars themselves, so a query is never searched
with a model that has seen its own sequence when the candidates exclude it; it is kept per
library and set of exemplars, since learning it takes tens of seconds.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from gbdb.errors import InputError, NoEdgesError, NoPersonError
from gbdb.params import PeopleParams
from gbdb.pipeline.appearance import exemplar_boxes
from gbdb.pipeline.matcher import Matcher, MatchRun, estimate_pose
from gbdb.segmentation.detect import (
    DETECTOR_FORMAT,
    Detection,
    DetectParams,
    PersonDetector,
    detector_bytes,
    detector_from_bytes,
    train_detector,
)
from gbdb.segmentation.prior import drawn_box
from gbdb.skeleton import Skeleton

#: The people posed in one photo unless the caller says otherwise (``gbdb match --max-people``).
MAX_PEOPLE = 10
#: At most so many exemplars (evenly spaced by id) teach the detector: learning time grows with
#: them and the positives' variety stops growing long before.
MAX_TRAINING_EXEMPLARS = 200
#: At most so many of the library's empty photos (evenly spaced by id) teach and calibrate it:
#: half of them teach, and the detector scans at most ``DetectParams.hard_images`` of each half.
MAX_TRAINING_EMPTIES = 200

#: Detectors learnt in this process: (database, exemplar ids, settings) -> PersonDetector.
_DETECTORS: dict = {}


@dataclass
class PersonPose:
    """One person of a photo and their pose.

    Attributes
    ----------
    detection : Detection, the box the detector found (the person's own box) and its score
    drawn_box : (x, y, w, h), that box enlarged as a user would draw it, handed to GrabCut
    run : MatchRun of the box query
    score : the person score (:func:`person_score`): the detection's score less the weighted
        score of its best match
    """

    detection: Detection
    drawn_box: tuple[float, float, float, float]
    run: MatchRun
    score: float


@dataclass
class PeopleRun:
    """Everyone found in one photo.

    Attributes
    ----------
    name : str, what the photo is called in reports
    image : (H, W, 3) uint8
    people : PersonPose each, best detection first; never empty
    detections : int, boxes the detector proposed (the best ``max_people`` of them posed, and
        those their matches confirm are the people)
    timings : seconds: ``detect`` (learning the detector excluded), ``train`` (0 when cached),
        ``poses``, ``total``
    """

    name: str
    image: np.ndarray
    people: list[PersonPose]
    detections: int
    timings: dict[str, float] = field(default_factory=dict)


def training_exemplars(exemplar_ids: list[int]) -> list[int]:
    """The exemplars the detector learns from: at most ``MAX_TRAINING_EXEMPLARS`` of these,
    evenly spaced by id."""
    ids = sorted(int(e) for e in exemplar_ids)
    step = max(1, -(-len(ids) // MAX_TRAINING_EXEMPLARS))
    return ids[::step]


def person_detector(
    library,
    exemplar_ids: list[int],
    params: DetectParams = DetectParams(),
    empty_ids: Iterable[int] | None = None,
) -> PersonDetector:
    """The person detector learnt from these exemplars and the library's empty photos: kept
    for the next call in this process and with the database (``derived/detector``) for the
    next process, since learning it takes tens of seconds.

    The stored detector is named by a hash of what it is learnt from (the training exemplars'
    ids and current descriptor files, which change with their silhouettes, the empty photos'
    contents, the settings and the file format), so editing an exemplar, adding one, adding an
    empty photo or excluding a sequence learns a new one.

    Parameters
    ----------
    library : Library
    exemplar_ids : the exemplars it learns people from (at most
        ``MAX_TRAINING_EXEMPLARS`` of them, evenly spaced)
    params : DetectParams
    empty_ids : the empty photos it learns from (at most ``MAX_TRAINING_EMPTIES`` of them,
        evenly spaced); None for all the library holds

    Raises
    ------
    InputError
        Fewer than two exemplars, or an image (an exemplar's or an empty photo's) that no
        longer decodes (``gbdb check`` finds it).
    """
    chosen = training_exemplars(exemplar_ids)
    # The descriptor files' names change with every new silhouette (a file is never rewritten),
    # and reading them is one query for the chosen few, not the whole library's rows.
    files = library.descriptor_files_of(chosen)
    names = [files[e].name if e in files else None for e in chosen]
    # Ids and hashes only: the rows and images are read when the detector must be learnt.
    empties = library.empty_photo_hashes()
    if empty_ids is not None:
        wanted = {int(e) for e in empty_ids}
        empties = [e for e in empties if e[0] in wanted]
    empties = empties[:: max(1, -(-len(empties) // MAX_TRAINING_EMPTIES))]
    learnt_from = [DETECTOR_FORMAT, chosen, names, dataclasses.asdict(params)]
    # A library without empty photos keeps the name its detector always had; their order
    # matters (every other one teaches, the rest calibrate).
    if empties:
        learnt_from.append([sha for _, sha in empties])
    what = json.dumps(learnt_from, separators=(",", ":"))
    key = hashlib.sha256(what.encode()).hexdigest()[:32]
    memo = (str(library.db.root), library.db.url, key)
    det = _DETECTORS.get(memo)
    if det is None:
        data = library.derived.read("detector", key)
        det = None if data is None else detector_from_bytes(data)
        if det is None:
            images, boxes = exemplar_boxes(library, library.list(ids=chosen))
            rows = {e.id: e for e in library.empty_photos()}
            empty_images = [library.load_empty_photo(rows[i]) for i, _ in empties]
            det = train_detector(images, boxes, params, empties=empty_images)
            library.derived.write("detector", key, detector_bytes(det))
        _DETECTORS.clear()  # one at a time: each holds only weights, but ids pile up
        _DETECTORS[memo] = det
    return det


def person_score(detection: Detection, run: MatchRun, params: PeopleParams) -> float:
    """How surely a proposed box is a person: its detection score less
    ``params.match_weight`` times its best match's score; -inf when nothing matched.

    The match's score (lower is better) says how well the library's people fit the box's
    edges and silhouette, which the detector's linear window model cannot: a fence or a tree
    trunk passes the detector but no exemplar deforms onto it cheaply.
    """
    best = run.best
    if best is None or not np.isfinite(best.score):
        return float("-inf")
    return float(detection.score) - params.match_weight * float(best.score)


def is_person(score: float, params: PeopleParams) -> bool:
    """Whether a proposal's person score (:func:`person_score`) makes it a person."""
    return score > params.threshold


def pose_detection(
    matcher: Matcher,
    image: np.ndarray,
    detection: Detection,
    exemplar_ids: list[int],
    skeleton: Skeleton,
    *,
    name: str = "query",
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
    index_rows: np.ndarray | None = None,
) -> PersonPose | None:
    """One proposed box posed through the box path and scored (:func:`person_score`); None
    when the box has no edges to match (a blank wall is not a person)."""
    box = drawn_box(detection.box, matcher.params.segmentation.box_margin)
    try:
        run = estimate_pose(
            matcher,
            image,
            exemplar_ids,
            skeleton,
            name=name,
            bbox=box,
            seed=seed,
            progress=progress,
            index_rows=index_rows,
            box_detected=True,
        )
    except NoEdgesError:
        return None
    return PersonPose(detection, box, run, person_score(detection, run, matcher.params.people))


def estimate_people(
    matcher: Matcher,
    image: np.ndarray,
    exemplar_ids: list[int],
    skeleton: Skeleton,
    *,
    name: str = "query",
    detector: PersonDetector | None = None,
    max_people: int = MAX_PEOPLE,
    threshold: float | None = None,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
    index_rows: np.ndarray | None = None,
) -> PeopleRun:
    """Everyone in a photo: the detector's best proposals, each posed from its box, those
    their matches confirm (:func:`person_score`).

    Parameters
    ----------
    matcher : Matcher
    image : (H, W, 3) uint8 RGB
    exemplar_ids : the candidates; they also teach the detector unless ``detector`` is given
    skeleton : their template
    name : what the photo is called in reports
    detector : PersonDetector, or None to learn (or reuse) the candidates'
    max_people : at most so many proposals are posed, best detections first
    threshold : detection score a box must pass to be proposed (None:
        ``PeopleParams.propose_threshold``, and where that is None the detector's own); a
        proposal is a person when its person score passes ``PeopleParams.threshold``
    seed : as in :func:`gbdb.pipeline.estimate_pose`
    progress : called with (done, total) over all the people's full matches
    index_rows : as in :meth:`Matcher.rank`

    Returns
    -------
    PeopleRun

    Raises
    ------
    NoPersonError
        Nobody was found, or no box proposed was confirmed by its match: no pose is placed
        at random.
    """
    if max_people < 1:
        raise InputError(f"max_people must be at least 1, got {max_people}")
    t0 = time.perf_counter()
    if detector is None:
        detector = person_detector(matcher.library, exemplar_ids)
    t1 = time.perf_counter()
    people_params = matcher.params.people
    if threshold is None:
        threshold = people_params.propose_threshold
    found = detector.detect(image, threshold)
    t2 = time.perf_counter()
    # A full match a proposal bounds the time: only the best max_people are posed.
    posed = found[:max_people]
    people = []
    for k, det in enumerate(posed):
        step = None
        if progress is not None:

            def step(done: int, total: int, k: int = k) -> None:
                progress(k * total + done, len(posed) * total)

        person = pose_detection(
            matcher,
            image,
            det,
            exemplar_ids,
            skeleton,
            name=name,
            seed=seed,
            progress=step,
            index_rows=index_rows,
        )
        if person is not None and is_person(person.score, people_params):
            people.append(person)
    if not people:
        what = "no person found"
        if found:
            what += f" ({len(found)} boxes proposed, none fitted by the library's people)"
        raise NoPersonError(f"{name}: {what}", proposed=len(found))
    t3 = time.perf_counter()
    return PeopleRun(
        name=name,
        image=image,
        people=people,
        detections=len(found),
        timings={"train": t1 - t0, "detect": t2 - t1, "poses": t3 - t2, "total": t3 - t0},
    )
