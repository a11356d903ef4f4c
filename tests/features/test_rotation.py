"""Rotated descriptors against descriptors of really rotated images.

A synthetic figure is turned by theta about a point; the descriptors of the turned image at the
turned points must match the original's descriptors rotated by theta (steered channels on a turned
pattern). Costs are the normalised L2 of gb_costs. Measured with the default parameters (figure
seeds 0 and 1, 60 sample points): the rotated cost has a median of 0.016-0.026 and a 90th
percentile below 0.045 at every angle, while the unrotated descriptors (the control) are at a median
of 0.18 (15 degrees) to 0.74 (90 degrees), and rotating the wrong way is worse still. The bounds sit
between the two.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from gb_helpers import make_figure, move, rotate_about, unit_distance

from gbdb import features as F


@pytest.fixture(scope="module")
def figure():
    return make_figure()


BOUND = {15: 0.06, 30: 0.06, 45: 0.06, 60: 0.06, 90: 0.06}


@pytest.fixture(scope="module")
def original(figure):
    f = F.extract_features(figure.image, figure.mask, role="exemplar", rng=0)
    stack = F.prepare_rotations(figure.image, figure.mask)
    return f.xy[:60].astype(np.float64), stack


@pytest.mark.parametrize("degrees", sorted(BOUND))
def test_rotated_descriptor_matches_rotated_image(figure, original, degrees):
    pts, stack = original
    theta = math.radians(degrees)
    centre = figure.joints.mean(axis=0)
    img, mask = rotate_about(figure.image, figure.mask, centre, theta)
    turned = F.rotated_descriptors(F.prepare_rotations(img, mask), move(pts, centre, theta), [0.0])
    predicted = F.rotated_descriptors(stack, pts, [theta, 0.0, -theta])
    cost = unit_distance(turned[0], predicted[0])
    assert np.median(cost) < BOUND[degrees]
    assert np.percentile(cost, 90) < 1.5 * BOUND[degrees]
    # Controls: rotation off, and the opposite rotation, fail the same bound.
    assert np.median(unit_distance(turned[0], predicted[1])) > 2 * BOUND[degrees]
    assert np.median(unit_distance(turned[0], predicted[2])) > 2 * BOUND[degrees]


def test_rotation_by_the_grid_composes(original):
    # Rotating by 30 degrees twice is rotating by 60: the stack's grid wraps exactly.
    pts, stack = original
    r = F.rotated_descriptors(stack, pts, np.radians([60.0, 420.0, -300.0]))
    np.testing.assert_allclose(r[0], r[1], atol=1e-4)
    np.testing.assert_allclose(r[0], r[2], atol=1e-4)


def test_gb_costs_pick_the_true_rotation(figure, original):
    # As the refinement uses it: over the 13 angles of a +-90 degree window, the lowest cost of a
    # point against its own turned counterpart is at (or next to) the true angle.
    pts, stack = original
    centre = figure.joints.mean(axis=0)
    theta = math.radians(45.0)
    img, mask = rotate_about(figure.image, figure.mask, centre, theta)
    q = F.rotated_descriptors(F.prepare_rotations(img, mask), move(pts, centre, theta), [0.0])[0]
    thetas = np.radians(15.0 * np.arange(-6, 7))
    costs = F.gb_costs(F.rotated_descriptors(stack, pts, thetas), q, np.arange(len(pts))[:, None])
    best = np.degrees(thetas[np.argmin(costs[:, :, 0], axis=0)])
    assert np.mean(np.abs(best - 45.0) <= 15.0) > 0.9
    assert np.median(best) == pytest.approx(45.0)
