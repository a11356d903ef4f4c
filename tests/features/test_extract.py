"""Shapes, dtypes, determinism and the degenerate inputs of extract_features and friends."""

from __future__ import annotations

import math

import numpy as np
import pytest
from gb_helpers import make_figure

from gbdb import features as F
from gbdb.errors import InputError
from gbdb.params import DEFAULT, descriptor_hash


@pytest.fixture(scope="module")
def figure():
    return make_figure()


def test_exemplar_features_shapes_and_dtypes(figure):
    f = F.extract_features(figure.image, figure.mask, role="exemplar", rng=0)
    assert f.xy.shape == (250, 2) and f.xy.dtype == np.float32
    assert f.descriptors.shape == (250, 192) and f.descriptors.dtype == np.float32
    assert f.initial.shape == (100,) and np.issubdtype(f.initial.dtype, np.integer)
    assert len(set(f.initial.tolist())) == 100 and f.initial.max() < 250
    assert f.scale == pytest.approx(math.sqrt(figure.mask.sum()))
    assert f.param_hash == descriptor_hash(DEFAULT.descriptor, DEFAULT.sampling)
    assert np.isfinite(f.descriptors).all() and f.descriptors.min() >= 0
    assert f.descriptors.max() <= 1.0


def test_query_is_denser_and_deterministic(figure):
    e = F.extract_features(figure.image, figure.mask, role="exemplar", rng=0)
    q = F.extract_features(figure.image, figure.mask, role="query", rng=0)
    q2 = F.extract_features(figure.image, figure.mask, role="query", rng=0)
    assert len(q) >= 2 * len(e)
    np.testing.assert_array_equal(q.xy, q2.xy)
    np.testing.assert_array_equal(q.descriptors, q2.descriptors)
    q3 = F.extract_features(figure.image, figure.mask, role="query", rng=1)
    assert not np.array_equal(q.xy, q3.xy)


def test_points_lie_on_the_person_and_keep_apart(figure):
    f = F.extract_features(figure.image, figure.mask, role="exemplar", rng=0)
    # Within the dilated silhouette: a few pixels of the mask at most.
    rows, cols = np.nonzero(figure.mask)
    fg = np.stack([cols + 0.5, rows + 0.5], 1)
    near = np.min(np.linalg.norm(f.xy[:, None] - fg[None, ::7], axis=-1), axis=1)
    assert near.max() < 8.0
    d = np.linalg.norm(f.xy[:, None] - f.xy[None], axis=-1) + np.eye(len(f)) * 1e9
    assert d.min() > 1.0
    # P0 spreads over the figure: its farthest-point radius is far above the full set's.
    p0 = f.xy[f.initial]
    d0 = np.linalg.norm(p0[:, None] - p0[None], axis=-1) + np.eye(len(p0)) * 1e9
    assert d0.min(1).mean() > 1.4 * d.min(1).mean()


@pytest.mark.parametrize("role", ["exemplar", "query"])
def test_blank_image_gives_no_points(role):
    f = F.extract_features(np.full((120, 90, 3), 128, np.uint8), None, role=role, rng=0)
    assert f.empty and len(f) == 0
    assert f.xy.shape == (0, 2) and f.descriptors.shape == (0, 192) and f.initial.shape == (0,)


def test_empty_mask_gives_no_points(figure):
    f = F.extract_features(figure.image, np.zeros(figure.mask.shape, bool), role="exemplar")
    assert f.empty and f.descriptors.shape == (0, 192) and f.scale == 0.0
    stack = F.prepare_rotations(figure.image, np.zeros(figure.mask.shape, bool))
    r = F.rotated_descriptors(stack, np.zeros((3, 2)), np.radians([0.0, 15.0]))
    assert r.shape == (2, 3, 192) and not r.any()


def test_no_mask_samples_all_edges(figure):
    f = F.extract_features(figure.image, None, role="query", rng=0)
    assert len(f) > 300
    outside = ~figure.mask[f.xy[:, 1].astype(int), f.xy[:, 0].astype(int)]
    assert outside.mean() > 0.3  # the clutter's edges count too


def test_greyscale_image_is_accepted(figure):
    grey = figure.image.mean(axis=2).astype(np.uint8)
    f = F.extract_features(grey, figure.mask, role="exemplar", rng=0)
    assert f.descriptors.shape == (250, 192)


@pytest.mark.parametrize(
    ("image", "mask", "what"),
    [
        (np.zeros((10, 10, 3), np.float32), None, "uint8"),
        (np.zeros((10, 10, 4), np.uint8), None, "shape"),
        (np.zeros((10, 10), np.uint8), np.zeros((9, 10), bool), "mask"),
    ],
)
def test_bad_inputs_raise_input_error(image, mask, what):
    with pytest.raises(InputError, match=what):
        F.extract_features(image, mask, role="exemplar")


def test_unknown_role_raises(figure):
    with pytest.raises(InputError, match="role"):
        F.extract_features(figure.image, figure.mask, role="both")  # type: ignore[arg-type]


def test_unrotated_stack_matches_extraction(figure):
    f = F.extract_features(figure.image, figure.mask, role="exemplar", rng=0)
    stack = F.prepare_rotations(figure.image, figure.mask)
    r = F.rotated_descriptors(stack, f.xy, np.zeros(1))
    assert r.shape == (1, 250, 192) and r.dtype == np.float32
    np.testing.assert_allclose(r[0], f.descriptors, atol=2e-3)


def test_angles_off_the_grid_are_refused(figure):
    stack = F.prepare_rotations(figure.image, figure.mask)
    with pytest.raises(InputError, match="prepare_rotations"):
        F.rotated_descriptors(stack, np.zeros((1, 2)), np.radians([10.0]))
    # Negative and full-turn angles of the grid are fine.
    r = F.rotated_descriptors(stack, np.array([[200.0, 200.0]]), np.radians([-15.0, 345.0, 360.0]))
    np.testing.assert_allclose(r[0], r[1], atol=1e-5)


def test_points_outside_the_crop_read_zero(figure):
    stack = F.prepare_rotations(figure.image, figure.mask)
    r = F.rotated_descriptors(stack, np.array([[-500.0, -500.0], [5000.0, 10.0]]), np.zeros(1))
    assert not r.any()


def test_absurd_upsampling_is_refused():
    with pytest.raises(InputError, match="scale"):
        F.extract_features(np.zeros((2000, 2000), np.uint8), None, role="query", scale=2.0)
