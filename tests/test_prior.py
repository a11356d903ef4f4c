"""The GrabCut shape priors: the exemplars' silhouettes (nearest in box shape, facing the
person's way) and the labelled limbs."""

from __future__ import annotations

import numpy as np

from gbdb import pipeline
from gbdb.imageio import encode_png
from gbdb.params import SegmentationParams
from gbdb.segmentation.prior import (
    PRIOR_SIZE,
    ShapePrior,
    drawn_box,
    facing_mean,
    mean_silhouette,
    person_box,
    place_prior,
    skeleton_foreground,
)


def _person(shape=(100, 80), box=(20, 10, 30, 80)):
    m = np.zeros(shape, bool)
    x, y, w, h = box
    m[y : y + h // 2, x : x + w // 2] = True  # top half: only the left side (lopsided)
    m[y + h // 2 : y + h, x : x + w] = True
    return m


def test_mean_silhouette_is_normalised_and_symmetric():
    prior = mean_silhouette([_person(), _person(box=(5, 5, 60, 90))])
    assert prior.shape == PRIOR_SIZE[::-1]
    assert 0.0 <= prior.min() and prior.max() <= 1.0
    np.testing.assert_allclose(prior, prior[:, ::-1], atol=1e-6)
    # the same shape at two sizes: the lopsided top half averages with its mirror image to 0.5
    assert abs(prior[: PRIOR_SIZE[1] // 2 - 2].mean() - 0.5) < 0.02
    assert prior[PRIOR_SIZE[1] // 2 + 2 :].min() > 0.98


def test_mean_silhouette_of_nothing_is_none():
    assert mean_silhouette([]) is None
    assert mean_silhouette([np.zeros((10, 10), bool)]) is None


def test_prior_is_laid_into_the_person_box_inside_the_margin():
    prior = np.ones(PRIOR_SIZE[::-1], np.float32)
    drawn = (10.0, 20.0, 60.0, 120.0)
    placed = place_prior(prior, drawn, (200, 100), margin=0.1)
    px, py, pw, ph = person_box(drawn, 0.1)
    assert (px, pw) == (15.0, 50.0) and (py, ph) == (30.0, 100.0)
    ys, xs = np.nonzero(placed > 0.5)
    assert (xs.min(), xs.max() + 1, ys.min(), ys.max() + 1) == (15, 65, 30, 130)


def test_prior_past_the_image_edge_is_clipped():
    prior = np.ones(PRIOR_SIZE[::-1], np.float32)
    placed = place_prior(prior, (-30.0, -30.0, 60.0, 60.0), (40, 40))
    assert placed.shape == (40, 40)
    assert placed[0, 0] == 1.0 and placed[39, 39] == 0.0


def test_skeleton_foreground_draws_only_labelled_limbs():
    joints = np.array([[10.0, 10.0], [10.0, 50.0], [np.nan, np.nan]])
    fg = skeleton_foreground(joints, [(0, 1), (1, 2)], (60, 30), height=50)
    assert fg[30, 10] and fg[10, 10] and fg[50, 10]
    assert not fg[30, 25]
    assert fg.sum() < 60 * 3, "a thin line, not a region"


def test_library_prior_ignores_estimated_silhouettes(library, walkers):
    from gbdb.demo import figure_labels

    assert pipeline.shape_prior(library) is None
    given = walkers[0]
    pipeline.add_exemplar(library, encode_png(given.image), mask=given.mask)
    first = pipeline.shape_prior(library)
    assert len(first) == 1
    np.testing.assert_allclose(first.mean(), mean_silhouette([given.mask]), atol=1e-6)
    # an exemplar whose silhouette GrabCut estimated does not feed the prior
    other = walkers[1]
    info = pipeline.add_exemplar(library, encode_png(other.image), joints=figure_labels(other))
    assert info.mask_estimated
    again = pipeline.shape_prior(library)
    assert len(again) == 1
    np.testing.assert_allclose(again.silhouettes, first.silhouettes, atol=1e-6)


def test_box_only_exemplar_uses_the_library_prior(library, walkers):
    from gbdb import synth

    for fig in walkers[:3]:
        pipeline.add_exemplar(library, encode_png(fig.image), mask=fig.mask)
    fig = synth.render_figure(synth.walking_pose(0.3), rng=5)
    ys, xs = np.nonzero(fig.mask)
    w, h = xs.max() + 1 - xs.min(), ys.max() + 1 - ys.min()
    box = (xs.min() - 0.1 * w, ys.min() - 0.1 * h, 1.2 * w, 1.2 * h)
    info = pipeline.add_exemplar(library, encode_png(fig.image), bbox=tuple(float(v) for v in box))
    est = library.load_mask(info)
    iou = (est & fig.mask).sum() / (est | fig.mask).sum()
    assert info.mask_estimated and iou > 0.5


def _box_query_inputs(walkers):
    """A walker, the shape prior of two others, and the walker's box as a user draws it."""
    from gbdb.silhouette import mask_bbox

    fig = walkers[2]
    return fig, ShapePrior.from_masks(w.mask for w in walkers[:2]), drawn_box(mask_bbox(fig.mask))


def test_a_box_query_takes_the_persons_size_from_the_box(walkers):
    """GrabCut may miss the legs or take in scenery; the drawn box, not the estimated
    silhouette, says where the person is and how tall (the whole-body alignment uses it)."""
    from gbdb.params import DEFAULT
    from gbdb.pipeline import prepare_query

    fig, prior, box = _box_query_inputs(walkers)
    query = prepare_query(fig.image, bbox=box, prior=prior, params=DEFAULT)
    assert query.foreground == "box"
    np.testing.assert_allclose(query.bbox, person_box(box), atol=1e-9)
    assert query.height == query.bbox[3]
    assert abs(query.features.scale - DEFAULT.match.query.scale_per_height * query.height) < 1e-6
    # the likely region of the prior that guided GrabCut stays in the search area even where
    # GrabCut lets it go
    from gbdb.segmentation.person import estimate_person

    own, placed = estimate_person(fig.image, box, prior)
    assert query.mask[placed > 0.5].all()
    assert query.mask[own].all()


def test_a_box_query_ranks_by_grabcuts_own_silhouette(walkers):
    """The shape that ranks is GrabCut's output, not the search area widened by the prior."""
    from gbdb.params import DEFAULT
    from gbdb.pipeline import prepare_query
    from gbdb.segmentation.person import estimate_silhouette
    from gbdb.silhouette import shape_code

    fig, prior, box = _box_query_inputs(walkers)
    query = prepare_query(fig.image, bbox=box, prior=prior, params=DEFAULT)
    own = estimate_silhouette(fig.image, box, prior)
    np.testing.assert_array_equal(query.shape_code, shape_code(own))
    assert (query.mask & ~own).any(), "the search area is wider than GrabCut's own output"
    # a plate-subtracted silhouette is not ranked by shape (not measured)
    plate = np.zeros_like(fig.image)
    assert prepare_query(fig.image, background=plate, params=DEFAULT).shape_code is None


def test_facing_mean_turns_every_silhouette_the_same_way():
    from gbdb.segmentation.prior import normalised_silhouette

    lopsided = normalised_silhouette(_person())
    # the same shape, half of the copies mirrored: the symmetric mean loses which way it faces
    stack = np.stack([lopsided, lopsided[:, ::-1], lopsided, lopsided[:, ::-1]])
    facing = facing_mean(stack)
    np.testing.assert_allclose(facing, lopsided, atol=1e-6)
    assert np.abs(facing - facing[:, ::-1]).max() > 0.9


def test_the_prior_for_a_box_comes_from_the_exemplars_shaped_like_it():
    narrow = _person(shape=(120, 120), box=(50, 10, 20, 100))  # 0.2 wide per unit of height
    wide = _person(shape=(120, 120), box=(10, 10, 100, 100))  # square
    prior = ShapePrior.from_masks([narrow] * 3 + [wide] * 3)
    assert len(prior) == 6
    np.testing.assert_allclose(prior.aspects, [0.2] * 3 + [1.0] * 3)
    # a square drawn box (10 % margin each side) holds a square person
    near = prior.nearest(drawn_box((0.0, 0.0, 50.0, 50.0)), n=3)
    np.testing.assert_allclose(near, prior.silhouettes[3:])
    near = prior.nearest(drawn_box((0.0, 0.0, 11.0, 50.0)), n=2)
    np.testing.assert_allclose(near, prior.silhouettes[:2])
    symmetric, facing = prior.for_box(drawn_box((0.0, 0.0, 50.0, 50.0)), n=3)
    np.testing.assert_allclose(symmetric, symmetric[:, ::-1], atol=1e-6)
    np.testing.assert_allclose(facing, prior.silhouettes[3], atol=1e-6)
    assert ShapePrior.from_masks([np.zeros((5, 5), bool)]) is None


def test_grabcut_never_takes_what_no_exemplar_reaches():
    """A pixel of the box where the prior is below sure_background stays background even in
    the person's colour (a wall the colour of their coat)."""
    from gbdb.segmentation.grabcut import grabcut_mask

    sure_background = SegmentationParams().sure_background
    rng = np.random.default_rng(0)
    image = rng.integers(0, 60, (120, 120, 3)).astype(np.uint8)
    image[20:100, 40:80] = (200, 30, 30)  # the person
    image[20:50, 80:100] = (200, 30, 30)  # scenery of the same colour, touching them
    prior = np.zeros((120, 120), np.float32)
    prior[20:100, 40:80] = 0.9
    prior[20:50, 80:100] = sure_background / 2
    free = prior.copy()
    free[20:50, 80:100] = sure_background * 2
    box = (30.0, 10.0, 80.0, 100.0)
    held = grabcut_mask(image, box, prior=prior)
    loose = grabcut_mask(image, box, prior=free)
    assert held[25:95, 45:75].all()
    assert not held[20:50, 80:100].any()
    assert loose[25:45, 85:95].all(), "just above the threshold GrabCut may take it"


def test_grabcut_is_guided_by_the_prior_facing_the_persons_way():
    """Exemplars all facing one way, a person facing the other: the rough first pass tells,
    and the second pass runs with the prior turned to the person."""
    from gbdb.segmentation.person import estimate_person
    from gbdb.silhouette import mask_bbox

    rng = np.random.default_rng(1)
    truth = _person(shape=(120, 100), box=(30, 15, 40, 90))  # top half on its left side
    image = rng.integers(0, 80, (120, 100, 3)).astype(np.uint8)
    image[truth] = (40, 40, 220)
    others = [
        _person(shape=(120, 100), box=b)[:, ::-1] for b in ((20, 10, 40, 90), (25, 5, 44, 99))
    ]
    prior = ShapePrior.from_masks(others)
    box = drawn_box(mask_bbox(truth))
    mask, placed = estimate_person(image, box, prior)
    x, y, w, h = (int(v) for v in mask_bbox(truth))
    left, right = placed[y : y + h // 2, x : x + w // 2], placed[y : y + h // 2, x + w // 2 : x + w]
    assert left.mean() > right.mean() + 0.5, "the prior faces the person, not the exemplars"
    assert (mask & truth).sum() / (mask | truth).sum() > 0.9


def test_the_legs_get_a_grabcut_of_their_own_and_both_are_kept():
    """Below legs_from of the box GrabCut runs again on the legs alone: two legs apart below
    the hips are two components there, and both stay; above the split nothing changes."""
    from gbdb.segmentation.grabcut import grabcut_mask
    from gbdb.segmentation.person import _legs_pass

    legs_from = SegmentationParams().legs_from

    rng = np.random.default_rng(0)
    image = rng.integers(0, 60, (160, 120, 3)).astype(np.uint8)
    truth = np.zeros((160, 120), bool)
    truth[20:82, 45:75] = True  # shirt and hips
    truth[75:145, 40:53] = True  # the legs, apart from row 82 down
    truth[75:145, 67:80] = True
    image[truth] = (40, 40, 120)
    image[20:70, 45:75] = (235, 235, 235)
    placed = np.where(truth, 0.9, 0.0).astype(np.float32)
    placed[95:145, 53:67] = 0.5  # between the legs some exemplars have a leg
    box = (34.0, 14.0, 52.0, 137.0)
    split = int(box[1] + legs_from * box[3])
    assert split == 82 and not truth[split:, 53:67].any(), "the legs are apart below the split"
    whole = grabcut_mask(image, box, prior=placed)
    legs = _legs_pass(image, box, placed, whole, None)
    assert (legs[:split] == whole[:split]).all()
    assert legs[100:140, 42:51].all() and legs[100:140, 69:78].all(), "both legs kept"
    assert (legs & truth).sum() / (legs | truth).sum() > 0.95
    # A box too short to split is left as it was.
    assert (_legs_pass(image, (34.0, 150.0, 52.0, 6.0), placed, whole, None) == whole).all()


def test_a_box_grabcut_leaves_empty_is_searched_whole(walkers, monkeypatch):
    """A person in the scene's colours can leave GrabCut with nothing and no prior: the query
    is then the person's box, without a shape to rank by, instead of no answer."""
    from gbdb.params import DEFAULT
    from gbdb.pipeline import prepare_query
    from gbdb.segmentation import foreground

    fig, _, box = _box_query_inputs(walkers)

    def nothing(image, bbox, prior, params):
        return np.zeros(image.shape[:2], bool), None

    monkeypatch.setattr(foreground, "estimate_person", nothing)
    query = prepare_query(fig.image, bbox=box, prior=None, params=DEFAULT)
    x, y, w, h = person_box(box)
    inside = np.zeros(fig.image.shape[:2], bool)
    inside[int(y) : int(np.ceil(y + h)), int(x) : int(np.ceil(x + w))] = True
    np.testing.assert_array_equal(query.mask, inside)
    assert query.shape_code is None and query.foreground == "box"
    assert len(query.features.xy) > 0
