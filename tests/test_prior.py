"""The GrabCut shape priors: the library's mean silhouette and the labelled limbs."""

from __future__ import annotations

import numpy as np

from gbdb.imageio import encode_png
from gbdb.prior import (
    PRIOR_SIZE,
    drawn_box,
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
    from gbdb.demo import figure_joints

    assert library.silhouette_prior() is None
    given = walkers[0]
    library.add_exemplar(encode_png(given.image), mask=given.mask)
    first = library.silhouette_prior()
    np.testing.assert_allclose(first, mean_silhouette([given.mask]), atol=1e-6)
    # an exemplar whose silhouette GrabCut estimated does not feed the prior
    other = walkers[1]
    info = library.add_exemplar(encode_png(other.image), joints=figure_joints(other))
    assert info.mask_estimated
    np.testing.assert_allclose(library.silhouette_prior(), first, atol=1e-6)


def test_box_only_exemplar_uses_the_library_prior(library, walkers):
    from gbdb import synth

    for fig in walkers[:3]:
        library.add_exemplar(encode_png(fig.image), mask=fig.mask)
    fig = synth.render_figure(synth.walking_pose(0.3), rng=5)
    ys, xs = np.nonzero(fig.mask)
    w, h = xs.max() + 1 - xs.min(), ys.max() + 1 - ys.min()
    box = (xs.min() - 0.1 * w, ys.min() - 0.1 * h, 1.2 * w, 1.2 * h)
    info = library.add_exemplar(encode_png(fig.image), bbox=tuple(float(v) for v in box))
    est = library.load_mask(info)
    iou = (est & fig.mask).sum() / (est | fig.mask).sum()
    assert info.mask_estimated and iou > 0.5


def _box_query_inputs(walkers):
    """A walker, the mean silhouette of two others, and the walker's box as a user draws it."""
    from gbdb.imageio import mask_bbox

    fig = walkers[2]
    return fig, mean_silhouette(w.mask for w in walkers[:2]), drawn_box(mask_bbox(fig.mask))


def test_a_box_query_takes_the_persons_size_from_the_box(walkers):
    """GrabCut may miss the legs or take in scenery; the drawn box, not the estimated
    silhouette, says where the person is and how tall (the whole-body alignment uses it)."""
    from gbdb.matching.query import SCALE_PER_HEIGHT, prepare_query

    fig, prior, box = _box_query_inputs(walkers)
    query = prepare_query(fig.image, bbox=box, prior=prior)
    assert query.foreground == "grabcut"
    np.testing.assert_allclose(query.bbox, person_box(box), atol=1e-9)
    assert query.height == query.bbox[3]
    assert abs(query.features.scale - SCALE_PER_HEIGHT * query.height) < 1e-6
    # the prior's likely region stays in the search area even where GrabCut lets it go
    placed = place_prior(prior, box, fig.mask.shape)
    assert query.mask[placed > 0.5].all()


def test_a_box_query_ranks_by_grabcuts_own_silhouette(walkers):
    """The shape that ranks is GrabCut's output, not the search area widened by the prior."""
    from gbdb.imageio import grabcut_mask
    from gbdb.matching.query import prepare_query
    from gbdb.prior import shape_code

    fig, prior, box = _box_query_inputs(walkers)
    query = prepare_query(fig.image, bbox=box, prior=prior)
    placed = place_prior(prior, box, fig.mask.shape)
    own = grabcut_mask(fig.image, box, prior=placed)
    np.testing.assert_array_equal(query.shape, shape_code(own))
    # a plate-subtracted silhouette is not ranked by shape (not measured)
    plate = np.zeros_like(fig.image)
    assert prepare_query(fig.image, background=plate).shape is None
