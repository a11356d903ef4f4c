"""Finding people in a photo alone: the detector's pieces, synthetic walkers found (several in
one photo, nobody in an empty one), the multi-person pipeline and its error for an empty photo,
and the detector's recall on a slice of TUD."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest

from gbdb import synth
from gbdb.errors import InputError, NoPersonError
from gbdb.segmentation.detect import (
    CELL,
    Detection,
    DetectParams,
    _mirrored,
    block_features,
    box_iou,
    cell_histograms,
    non_maximum_suppression,
    person_window,
    train_detector,
    window_person,
)

#: Walkers the synthetic detector learns from, and the photo of two others it searches.
N_TRAIN = 24


def two_walkers(seed: int = 11):
    """A photo of two walkers side by side (held out from every detector here), and their
    silhouettes' boxes. The pipeline's and the command's tests take seed 11, where the demo
    database's detector finds both walkers and nothing else; the detector's own test counts
    four seeds, one of which (11) its walkers' detector mislocalises."""
    a, b = synth.make_walkers(2, rng=seed)
    photo = np.concatenate([a.image, b.image], axis=1)
    w = a.image.shape[1]
    return photo, [a.bbox, (b.bbox[0] + w, *b.bbox[1:])]


def empty_photo(seed: int = 5) -> np.ndarray:
    """The synthetic figures' cluttered background, with nobody on it."""
    rng = np.random.default_rng(seed)
    return synth._background(rng, (320, 480), "clutter", 200.0).clip(0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def walker_detector():
    walkers = synth.make_walkers(N_TRAIN, rng=3)
    return train_detector([f.image for f in walkers], [f.bbox for f in walkers])


def test_mirrored_blocks_are_the_blocks_of_the_mirror_image():
    rng = np.random.default_rng(0)
    img = (rng.random((6 * CELL, 5 * CELL, 3)) * 255).astype(np.uint8)
    img = np.ascontiguousarray(np.repeat(np.repeat(img[::4, ::4], 4, 0), 4, 1))  # some structure
    blocks = block_features(cell_histograms(img))
    flipped = block_features(cell_histograms(np.ascontiguousarray(img[:, ::-1])))
    assert blocks.shape == (5, 4, 36)
    np.testing.assert_allclose(_mirrored(blocks), flipped, atol=1e-5)
    assert not np.allclose(blocks, flipped, atol=1e-3)  # the image is not symmetric itself


def test_a_window_and_its_person_are_inverse():
    box = (30.0, 40.0, 50.0, 120.0)
    for aspect in (0.3, 0.42, 1.5):
        back = window_person(person_window(box, aspect), aspect)
        # The window keeps the box's centre and its height (or its width where it is wider).
        assert back[0] + back[2] / 2 == pytest.approx(55.0)
        assert back[1] + back[3] / 2 == pytest.approx(100.0)
        assert back[3] == pytest.approx(max(120.0, 50.0 / aspect))


def test_non_maximum_suppression_keeps_the_best_of_overlapping_boxes():
    a = Detection((0.0, 0.0, 40.0, 100.0), 2.0, 0)
    shifted = Detection((5.0, 5.0, 40.0, 100.0), 1.0, 0)
    legs = Detection((5.0, 50.0, 30.0, 50.0), 1.5, 0)  # inside the better box
    other = Detection((200.0, 0.0, 40.0, 100.0), 0.5, 0)
    kept = non_maximum_suppression([shifted, other, legs, a], overlap=0.4)
    assert kept == [a, other]
    assert box_iou(a.box, a.box) == pytest.approx(1.0)


def test_a_whole_person_takes_the_place_of_a_better_scoring_part():
    legs = Detection((10.0, 100.0, 30.0, 100.0), 1.4, 0)
    whole = Detection((0.0, 0.0, 50.0, 200.0), 0.9, 1)  # holds the legs, scores below them
    shifted = Detection((2.0, 4.0, 50.0, 200.0), 0.8, 1)  # the same person again
    beside = Detection((100.0, 0.0, 50.0, 200.0), 1.0, 0)
    kept = non_maximum_suppression([legs, shifted, beside, whole], overlap=0.4)
    # The whole person stands in the legs' place with their score; the rest as before.
    assert kept == [Detection(whole.box, 1.4, 1), beside]
    # A box that holds two detections is neither of them: both stay.
    both = Detection((0.0, 0.0, 150.0, 200.0), 0.5, 0)
    assert non_maximum_suppression([legs, beside, both], overlap=0.4) == [legs, beside]


def test_learning_needs_exemplars():
    img = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(InputError, match="at least two"):
        train_detector([img], [(1.0, 1.0, 20.0, 50.0)])


def test_walkers_are_found_and_empty_photos_have_nobody(walker_detector):
    """Four photos of two held-out walkers each: the two best detections are the two walkers
    (IoU >= 0.5) in at least three; every walker is found in at least seven of the eight;
    three empty photos give no detection at all."""
    both = found = 0
    for seed in (11, 12, 13, 14):
        photo, truth = two_walkers(seed)
        dets = walker_detector.detect(photo)
        assert all(d.score > walker_detector.params.threshold for d in dets)
        hit = [max(box_iou(d.box, t) for d in dets[:2]) >= 0.5 if dets else False for t in truth]
        both += all(hit)
        found += sum(any(box_iou(d.box, t) >= 0.5 for d in dets) for t in truth)
    assert both >= 3 and found >= 7
    for seed in (5, 6, 7):
        assert walker_detector.detect(empty_photo(seed)) == []


def posts_photo(seed: int) -> np.ndarray:
    """The cluttered background with dark posts, each with a round top: upright shapes with a
    head that the walkers' detector takes for people in some of them."""
    rng = np.random.default_rng(seed)
    img = empty_photo(seed + 100).astype(float)
    yy, xx = np.ogrid[:320, :480]
    for _ in range(6):
        x, w = rng.uniform(20, 440), rng.uniform(10, 30)
        y0, y1, grey = rng.uniform(0, 120), rng.uniform(200, 320), rng.uniform(0, 80)
        img[int(y0) : int(y1), int(x) : int(x + w)] = grey
        img[(yy - int(y0 - 0.7 * w)) ** 2 + (xx - int(x + w / 2)) ** 2 < (0.7 * w) ** 2] = grey
    return img.clip(0, 255).astype(np.uint8)


def _reporting(detector, photos, threshold: float | None = None) -> int:
    """How many of the photos have a detection above the threshold (the detector's own)."""
    return sum(bool(detector.detect(p, threshold)) for p in photos)


@pytest.mark.slow
def test_empty_photos_teach_the_detector_what_is_not_a_person(walker_detector):
    """Posts that the walkers alone take for people in three or more of ten new photos are
    taken so in at most one once such photos are among its empty photos, and the walkers are
    still found; with enough empty photos, half of them set the threshold so that at most one
    in twenty of those passes it."""
    walkers = synth.make_walkers(N_TRAIN, rng=3)
    images, boxes = [f.image for f in walkers], [f.bbox for f in walkers]
    held_out = [posts_photo(s) for s in range(20, 30)]
    assert _reporting(walker_detector, held_out) >= 3
    taught = train_detector(images, boxes, empties=[posts_photo(s) for s in range(8)])
    assert _reporting(taught, held_out) <= 1
    for seed in (11, 12):
        photo, truth = two_walkers(seed)
        found = taught.detect(photo)
        assert all(any(box_iou(d.box, t) >= 0.5 for d in found) for t in truth)
    # 20 empty photos: the even ones teach, the odd ones calibrate.
    many = [posts_photo(s) for s in range(40, 60)]
    calibrated = train_detector(images, boxes, empties=many)
    assert _reporting(calibrated, many[1::2]) <= 1
    assert _reporting(calibrated, held_out) <= 1


@pytest.fixture(scope="module")
def walker_library(tmp_path_factory):
    from gbdb.demo import build_demo_database

    lib, _, _ = build_demo_database(tmp_path_factory.mktemp("people") / "db", n=N_TRAIN)
    yield lib
    lib.db.dispose()


def _posing(lib):
    """The settings (no refinement, for speed), candidates and template the people tests pose
    the walker library's photos with."""
    from gbdb.params import override
    from gbdb.pipeline import settings_for

    params = override(settings_for("match"), match__refine__mode="none")
    ids = [i.id for i in lib.list() if i.labelled]
    return params, ids, lib.skeleton(lib.list()[0].template)


def test_everyone_found_is_posed_and_nobody_is_an_error(walker_library):
    from gbdb.pipeline import Matcher
    from gbdb.pipeline.people import estimate_people

    lib = walker_library
    params, ids, skeleton = _posing(lib)
    photo, truth = two_walkers()
    with Matcher(lib, params) as matcher:
        run = estimate_people(matcher, photo, ids, skeleton, name="two.png")
        assert len(run.people) == 2 and run.detections >= 2
        by_x = sorted(run.people, key=lambda p: p.detection.box[0])
        for p, box in zip(by_x, truth, strict=True):
            assert box_iou(p.detection.box, box) >= 0.5
            # The box handed to GrabCut is the detection drawn 10 % larger each side.
            assert p.drawn_box[2] == pytest.approx(1.2 * p.detection.box[2])
            assert p.run.query.foreground == "box"
            assert p.run.query.box_detected  # the matches may correct a detector's box more
            joints = p.run.estimate.joints
            inside = (joints[:, 0] > box[0] - 20) & (joints[:, 0] < box[0] + box[2] + 20)
            assert inside.mean() > 0.8  # each person's pose is on that person
        one = estimate_people(matcher, photo, ids, skeleton, max_people=1)
        assert len(one.people) == 1
        assert one.people[0].detection == run.people[0].detection
        with pytest.raises(NoPersonError, match="no person found"):
            estimate_people(matcher, empty_photo(), ids, skeleton, name="empty.png")


@pytest.mark.slow
def test_detector_finds_the_person_on_a_slice_of_tud(shared_data):
    """Learnt from a quarter of the tud-dev photos outside tud-arms' sequences, searched on 20
    tud-arms photos: the best detection is the person (the threshold's calibration depends on
    how many exemplars teach the detector; benchmarks/bench_detect.py measures it)."""
    import json

    from PIL import Image

    def load(name):
        doc = json.loads((shared_data / "tud" / name).read_text())
        anns = {a["image_id"]: a for a in doc["annotations"]}
        out = []
        for im in doc["images"]:
            a = anns.get(im["id"])
            if a is None or not a.get("mask_file"):
                continue
            img = np.asarray(Image.open(shared_data / "tud" / im["file_name"]).convert("RGB"))
            m = np.asarray(Image.open(shared_data / "tud" / a["mask_file"]).convert("L")) > 127
            ys, xs = np.nonzero(m)
            box = (xs.min(), ys.min(), xs.max() + 1 - xs.min(), ys.max() + 1 - ys.min())
            out.append((im["sequence"], img, tuple(float(v) for v in box)))
        return out

    arms = load("tud-arms.json")
    arms_seqs = {s for s, _, _ in arms}
    train = [x for x in load("tud-dev.json") if x[0] not in arms_seqs][::4]
    det = train_detector([i for _, i, _ in train], [b for _, _, b in train])
    test = arms[::5]
    found = 0
    for _, img, box in test:
        best = det.detect(img, threshold=-np.inf)[:1]
        found += bool(best) and box_iou(best[0].box, box) >= 0.5
    # 10 of 20 on 2026-12-17: a guard at what 41 exemplars achieve, far from the recall wanted
    # (docs/decisions.md); a best window drawn at random among the hundreds would hardly hit.
    assert found / len(test) >= 0.45


def test_eval_of_photos_alone_scores_every_query(walker_library):
    from gbdb.evaluate import EvalConfig, evaluate
    from gbdb.params import override
    from gbdb.pipeline import settings_for

    params = override(settings_for("eval"), match__refine__mode="none")
    cfg = EvalConfig(foreground="detect", max_queries=3, per_sequence=6, sequences=1)
    report = evaluate(walker_library, cfg, params)
    assert len(report.outcomes) == 3
    for o in report.outcomes:
        assert o.reason == "" and o.best_exemplar is not None
        # The detector learnt from the other sequence found the walker: the pose is on them
        # (a pose on the wrong spot is off by half the height and more).
        assert np.nanmean(o.errors) < 0.25 * o.height  # loose: six exemplars, no refinement
        assert 0.0 < o.detection_iou <= 1.0
    # The report says how many were found (IoU >= 0.5 and confirmed by the match); a box
    # evaluation says nothing of it.
    hits = sum(o.detection_iou >= 0.5 and o.confirmed for o in report.outcomes)
    assert hits >= 2
    assert report.found() == (hits, 3)
    assert report.to_dict()["found"] == {"found": hits, "of": 3}
    first = report.to_dict()["per_query"][0]
    assert first["detection_iou"] == round(report.outcomes[0].detection_iou, 3)
    # The score of the detection posed (a found person's passes the threshold).
    assert first["detection_score"] == round(report.outcomes[0].detection_score, 4)
    for o in report.outcomes:
        if o.confirmed:
            # Only a proposal (above the detector's threshold) can be confirmed.
            assert o.detection_score > DetectParams().threshold
            assert o.person_score > params.people.threshold
    assert first["person_score"] == round(report.outcomes[0].person_score, 4)
    # A person score no proposal can pass: the same people posed, none found.
    strict = override(params, people__threshold=1e9)
    unconfirmed = evaluate(walker_library, cfg, strict)
    assert unconfirmed.found() == (0, 3)
    assert [o.confirmed for o in unconfirmed.outcomes] == [False] * 3
    boxed = evaluate(walker_library, dataclasses.replace(cfg, foreground="box"), params)
    assert boxed.found() is None and boxed.outcomes[0].detection_iou is None
    assert boxed.outcomes[0].detection_score is None


def test_a_proposed_box_is_a_person_only_when_the_librarys_match_confirms_it(walker_library):
    from gbdb.params import override
    from gbdb.pipeline import Matcher
    from gbdb.pipeline.people import estimate_people, person_score

    lib = walker_library
    base, ids, skeleton = _posing(lib)
    photo, _ = two_walkers()
    with Matcher(lib, base) as matcher:
        run = estimate_people(matcher, photo, ids, skeleton)
    for p in run.people:
        # The person score: the detection's less the weighted score of the best match.
        expected = p.detection.score - base.people.match_weight * p.run.best.score
        assert p.score == pytest.approx(expected)
        assert p.score == person_score(p.detection, p.run, base.people)
        assert p.score > base.people.threshold
    # Between the two people's scores: the better-fitted one stays, the other is dropped.
    low, high = sorted(p.score for p in run.people)
    middle = override(base, people__threshold=(low + high) / 2)
    with Matcher(lib, middle) as matcher:
        kept = estimate_people(matcher, photo, ids, skeleton)
        assert [p.score for p in kept.people] == [high]
        assert kept.detections == run.detections  # the same boxes proposed
    # Above both: nobody, and the error says the boxes were proposed and not confirmed.
    with Matcher(lib, override(base, people__threshold=high + 1)) as matcher:
        with pytest.raises(NoPersonError, match="none fitted") as caught:
            estimate_people(matcher, photo, ids, skeleton, name="two.png")
    assert caught.value.proposed == run.detections


def test_detector_folds_never_learn_from_the_querys_own_fold():
    from types import SimpleNamespace

    from gbdb.evaluate import EvalConfig, detector_empty_photos, detector_exemplars

    infos = [SimpleNamespace(id=i, sequence=f"s{i // 2}") for i in range(8)]  # s0..s3, two each
    key, ids = detector_exemplars(infos[0], infos, infos, None)
    assert key == "s0" and ids == [2, 3, 4, 5, 6, 7]
    # Two folds: s0 and s2 in one, s1 and s3 in the other; every query of a fold shares one.
    key, ids = detector_exemplars(infos[0], infos, infos, 2)
    assert ids == [2, 3, 6, 7]
    assert detector_exemplars(infos[5], infos, infos, 2) == (key, ids)
    other, ids1 = detector_exemplars(infos[2], infos, infos, 2)
    assert other != key and ids1 == [0, 1, 4, 5]
    # A restricted library narrows the exemplars, not the folds.
    assert detector_exemplars(infos[0], infos[:4], infos, 2)[1] == [2, 3]
    # Nor does a detector learn from the empty photos of the sequences it leaves out.
    empties = [SimpleNamespace(id=10 + k, sequence=s) for k, s in enumerate(["s0", "s1", None])]
    assert detector_empty_photos(infos[0], infos, None, empties) == [11, 12]
    assert detector_empty_photos(infos[2], infos, 2, empties) == [10, 12]
    with pytest.raises(InputError, match="folds"):
        EvalConfig(foreground="detect", detector_folds=1)


def test_stored_detector_is_read_back_by_a_new_process_and_renewed_by_an_edit(
    walker_library, walker_detector, monkeypatch
):
    from gbdb.pipeline import people
    from gbdb.segmentation.detect import detector_bytes, detector_from_bytes

    # The bytes hold the detector whole: the same detections.
    again = detector_from_bytes(detector_bytes(walker_detector))
    photo, _ = two_walkers()
    assert again.detect(photo) == walker_detector.detect(photo)
    assert detector_from_bytes(b"not an npz") is None

    lib = walker_library
    ids = [i.id for i in lib.list() if i.labelled]
    shutil.rmtree(lib.db.root / "derived", ignore_errors=True)  # other tests' detectors
    people._DETECTORS.clear()
    first = people.person_detector(lib, ids)
    stored = sorted((lib.db.root / "derived" / "detector").glob("*.bin"))
    assert len(stored) == 1

    def refuse(*a, **k):
        raise AssertionError("the detector was learnt again")

    # A new process (nothing in memory) reads it instead of learning it.
    people._DETECTORS.clear()
    monkeypatch.setattr(people, "train_detector", refuse)
    second = people.person_detector(lib, ids)
    assert second.detect(photo) == first.detect(photo)
    # Another candidate set is another detector.
    with pytest.raises(AssertionError, match="learnt again"):
        people.person_detector(lib, ids[:-3])
    # A damaged file is learnt again, not an error.
    stored[0].write_bytes(b"damaged")
    people._DETECTORS.clear()
    monkeypatch.undo()
    third = people.person_detector(lib, ids)
    assert third.detect(photo) == first.detect(photo)
    assert detector_from_bytes(stored[0].read_bytes()) is not None


def test_the_librarys_empty_photos_teach_its_detector(walker_library, monkeypatch, tmp_path):
    """An empty photo added to the library is handed to the detector's learning and names
    another stored detector; removing it brings back the one learnt without it."""
    from conftest import write_png

    from gbdb import pipeline
    from gbdb.pipeline import people

    lib = walker_library
    ids = [i.id for i in lib.list() if i.labelled]
    people._DETECTORS.clear()
    without = people.person_detector(lib, ids)
    seen = []
    real = people.train_detector

    def spy(images, boxes, params, empties=()):
        seen.append([e.shape for e in empties])
        return real(images, boxes, params, empties=empties)

    monkeypatch.setattr(people, "train_detector", spy)
    info = pipeline.add_empty_photo(lib, write_png(tmp_path / "posts.png", posts_photo(3)))
    try:
        people.person_detector(lib, ids)
        assert seen == [[(320, 480, 3)]]
        people.person_detector(lib, ids, empty_ids=[])  # stored already: not learnt again
        assert len(seen) == 1
    finally:
        lib.remove_empty_photo(info.id)
    people._DETECTORS.clear()
    photo, _ = two_walkers()
    assert people.person_detector(lib, ids).detect(photo) == without.detect(photo)
    assert len(seen) == 1


def test_box_regression_brings_the_boxes_onto_the_walkers(walker_detector):
    """Each window shape's box regression, learnt from its exemplars' boxes moved at random,
    moves the held-out walkers' detections closer to their true boxes than the pyramid's
    windows land (which sit on the person only to within a cell and a scale step)."""
    from gbdb.segmentation.detect import PersonDetector, box_offset, offset_box

    box = (12.0, 30.0, 41.0, 118.0)
    person = (20.0, 25.0, 50.0, 100.0)
    assert offset_box(person, box_offset(box, person)) == pytest.approx(box)
    assert all(m.box_weights is not None for m in walker_detector.models)
    plain = PersonDetector(
        tuple(dataclasses.replace(m, box_weights=None) for m in walker_detector.models),
        walker_detector.params,
    )
    regressed, windows = [], []
    for seed in (11, 12, 13, 14):
        photo, truth = two_walkers(seed)
        for det, out in ((walker_detector, regressed), (plain, windows)):
            found = det.detect(photo, threshold=-np.inf)
            out += [max(box_iou(d.box, t) for d in found[:4]) for t in truth]
    assert np.mean(regressed) > np.mean(windows) + 0.02
    assert np.median(regressed) > np.median(windows)


class _Proposing:
    """A detector stand-in that proposes fixed boxes, best first."""

    def __init__(self, detections):
        self.detections = list(detections)
        self.params = DetectParams()

    def detect(self, image, threshold=None):
        return list(self.detections)


def test_a_box_with_no_edges_is_dropped_and_only_the_best_proposals_are_posed(walker_library):
    from gbdb.pipeline import Matcher
    from gbdb.pipeline.people import estimate_people
    from gbdb.segmentation.detect import Detection

    lib = walker_library
    params, ids, skeleton = _posing(lib)
    photo, truth = two_walkers()
    # A flat grey strip on the right: a box there has no edges to match.
    wide = np.concatenate([photo, np.full((photo.shape[0], 200, 3), 128, np.uint8)], axis=1)
    h = photo.shape[0]
    flat = Detection((photo.shape[1] + 60.0, 0.25 * h, 80.0, 0.5 * h), 9.0, 0)
    people = [Detection(tuple(float(v) for v in b), 2.0 - k, 0) for k, b in enumerate(truth)]
    with Matcher(lib, params) as matcher:
        run = estimate_people(matcher, wide, ids, skeleton, detector=_Proposing([flat, *people]))
        # The blank box neither fails the photo nor becomes a person; both walkers are posed.
        assert [p.detection for p in run.people] == people
        assert run.detections == 3
        # Only the best max_people proposals are posed: the blank one and the first walker.
        two = estimate_people(
            matcher, wide, ids, skeleton, detector=_Proposing([flat, *people]), max_people=2
        )
        assert [p.detection for p in two.people] == people[:1]
        # Nothing but the blank box: no person, and the error counts the box proposed.
        with pytest.raises(NoPersonError, match="none fitted") as caught:
            estimate_people(matcher, wide, ids, skeleton, detector=_Proposing([flat]))
        assert caught.value.proposed == 1
