"""End-to-end accuracy on the shared TUD data: a small protocol run with a bound a little above
what the matcher reaches, so a regression fails. The full figures are in benchmarks/README.md."""

from __future__ import annotations

import numpy as np
import pytest

pytestmark = [pytest.mark.shared_data, pytest.mark.slow]

#: Mean joint error (px) on the 12 queries below with the default settings, about 10 % above
#: what the matcher reaches (the figure is in benchmarks/README.md), so a regression fails.
ACCURACY_BOUND = 6.8
#: Spearman correlation of joint confidence and error on the same run (measured -0.45) must
#: stay below this.
SPEARMAN_BOUND = -0.2
#: The same 12 queries given only their boxes (GrabCut silhouettes), with the same margin.
GRABCUT_ACCURACY_BOUND = 9.8


@pytest.fixture(scope="module")
def arms_library(shared_data, tmp_path_factory):
    from gbdb.formats.coco import import_coco
    from gbdb.store.database import init_database
    from gbdb.store.library import Library

    root = tmp_path_factory.mktemp("arms") / "db"
    lib = Library(init_database(root, url=f"sqlite:///{root.parent}/catalog.sqlite"))
    report = import_coco(lib, shared_data / "tud" / "tud-arms.json")
    assert len(report.added) == 100
    yield lib
    lib.db.dispose()


def small_eval(lib, **kw):
    from gbdb.evaluate import EvalConfig, evaluate

    infos = lib.list()
    # one query from each of 12 sequences, the protocol's exemplars for each
    by_seq = {}
    for i in infos:
        by_seq.setdefault(i.sequence, i.id)
    ids = sorted(by_seq.values())[:12]
    return evaluate(lib, EvalConfig(query_ids=ids, workers=2, **kw))


@pytest.fixture(scope="module")
def small_report(arms_library):
    return small_eval(arms_library)


def test_small_protocol_run_stays_accurate(small_report):
    report = small_report
    assert len(report.outcomes) == 12
    assert all(len(o.exemplar_ids) >= 30 for o in report.outcomes), "7 sequences x up to 8 frames"
    mean = report.mean_error()
    print(f"mean error on 12 tud-arms queries: {mean:.2f} px")
    assert mean <= ACCURACY_BOUND
    rows = {r["group"]: r for r in report.table()}
    assert rows["head"]["mean"] < rows["wrist"]["mean"], "heads are easier than wrists"
    assert 0.0 <= rows["mean"]["pck10"] <= 1.0


def test_confidence_goes_down_as_the_error_goes_up(small_report):
    """A joint's confidence means something: over the small run's joints it is negatively
    rank-correlated with the joint's error (Spearman)."""
    from scipy.stats import spearmanr

    errors = small_report.errors.ravel()
    confidence = np.stack([o.confidence for o in small_report.outcomes]).ravel()
    placed = np.isfinite(errors)
    rho = spearmanr(confidence[placed], errors[placed]).statistic
    print(f"Spearman rho of confidence and error over {placed.sum()} joints: {rho:.2f}")
    assert rho < SPEARMAN_BOUND


def test_small_protocol_run_from_boxes_stays_accurate(arms_library):
    """Box queries: GrabCut with the exemplars' facing prior, the size from the box."""
    report = small_eval(arms_library, foreground="box")
    assert len(report.outcomes) == 12 and all(not o.reason for o in report.outcomes)
    mean = report.mean_error()
    print(f"mean error on 12 tud-arms box queries: {mean:.2f} px")
    assert mean <= GRABCUT_ACCURACY_BOUND


def test_no_query_matches_its_own_sequence(arms_library):
    from gbdb.evaluate import EvalConfig, select_exemplars

    infos = arms_library.list()
    seq = {i.id: i.sequence for i in infos}
    for q in infos[::10]:
        ids = select_exemplars(q, infos, EvalConfig(), np.random.default_rng([0, q.id]))
        assert ids and all(seq[i] != q.sequence for i in ids)
        assert len({seq[i] for i in ids}) == 7


def test_shape_prior_makes_grabcut_find_the_person(arms_library):
    """On TUD's low-contrast frames GrabCut from a bare box misses most of the person; the
    silhouettes of other sequences' exemplars, laid into the box, guide it to the person, and
    those shaped like the box and facing the person's way guide it better than the mean of all
    (gbdb.segmentation.person)."""
    from gbdb.segmentation.grabcut import grabcut_mask
    from gbdb.segmentation.person import estimate_silhouette
    from gbdb.segmentation.prior import ShapePrior, drawn_box, place_prior
    from gbdb.silhouette import mask_bbox

    infos = arms_library.list()
    bare, mean, facing = [], [], []
    for q in infos[::10]:
        others = [i for i in infos if i.sequence != q.sequence]
        prior = ShapePrior.from_masks(arms_library.load_mask(i) for i in others[::3])
        image, truth = arms_library.load_image(q), arms_library.load_mask(q)
        box = drawn_box(mask_bbox(truth))
        placed = place_prior(prior.mean(), box, truth.shape)

        bare.append(_iou(grabcut_mask(image, box), truth))
        mean.append(_iou(grabcut_mask(image, box, prior=placed), truth))
        facing.append(_iou(estimate_silhouette(image, box, prior), truth))
    print(
        f"GrabCut IoU: bare box {np.mean(bare):.2f}, with the mean silhouette "
        f"{np.mean(mean):.2f}, with the nearest facing the person's way {np.mean(facing):.2f}"
    )
    assert np.mean(mean) > 0.5
    assert np.mean(mean) > np.mean(bare) + 0.2
    assert np.mean(facing) > np.mean(mean) + 0.03


def _iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)
