"""What the descriptor should and should not notice: contrast, distance of an edge, scale.

Bounds come from measurements with the default parameters (numbers in each test's comment).
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from gb_helpers import load_tud_people, unit_distance

from gbdb import features as F
from gbdb.params import DEFAULT


@pytest.fixture(scope="module")
def tud_people(shared_data):
    return load_tud_people(2)


def params(**kw):
    return dataclasses.replace(DEFAULT, descriptor=dataclasses.replace(DEFAULT.descriptor, **kw))


def describe(image, mask, xy, p=DEFAULT, **kw):
    return F.descriptors(F.prepare_rotations(image, mask, params=p, angle_step=None, **kw), xy)


@pytest.mark.parametrize("seed", [0, 1])
def test_inverting_the_figure_changes_little(seed):
    # Measured (seeds 0-2): median cost 0.057-0.068 with absolute channels, 1.96-2.0 for the
    # signed control (an inverted figure flips its gradients).
    from gbdb import synth

    a = synth.render_figure(image_size=(320, 240), rng=seed)
    b = synth.render_figure(image_size=(320, 240), rng=seed, invert=True)
    xy = F.extract_features(a.image, a.mask, role="exemplar", rng=0).xy
    absolute = np.median(
        unit_distance(describe(a.image, a.mask, xy), describe(b.image, b.mask, xy))
    )
    signed_p = params(absolute=False)
    signed = np.median(
        unit_distance(
            describe(a.image, a.mask, xy, signed_p), describe(b.image, b.mask, xy, signed_p)
        )
    )
    assert absolute < 0.12
    assert signed > 3 * absolute


def _bars(shift_inner: float, shift_outer: float) -> np.ndarray:
    # Two short bright bars, one near the inner radii (6.9 px) right of the centre (100, 100), one
    # at the outer radius (32 px) left of it; the scale is fixed at the reference, so crop pixels
    # are image pixels.
    img = np.zeros((200, 200), np.uint8)
    xa = round(100 + 6.9 + shift_inner)
    xb = round(100 - 32.0 - shift_outer)
    img[90:110, xa : xa + 2] = 255
    img[90:110, xb - 2 : xb] = 255
    return img


@pytest.mark.parametrize(
    ("p", "geometric"),
    [
        (DEFAULT, True),
        (params(gb_alpha=0.0, gb_beta=4.4), False),
        (params(gb_alpha=0.0, gb_beta=10.0), False),
    ],
    ids=["geometric", "uniform-4.4", "uniform-10"],
)
def test_blur_grows_with_distance(p, geometric):
    # Measured cost of a 2 px shift, outer / inner: 0.04 with geometric blur, 0.21 and 0.28 with
    # uniform blurs (the inner sigma, and about the mean sigma): the control must fail the bound.
    x0 = np.array([[100.0, 100.0]])
    s = DEFAULT.descriptor.reference_scale
    base = describe(_bars(0, 0), None, x0, p, scale=s)
    inner = unit_distance(base, describe(_bars(2, 0), None, x0, p, scale=s))[0]
    outer = unit_distance(base, describe(_bars(0, 2), None, x0, p, scale=s))[0]
    assert inner > 0.05  # the shift is seen at all
    assert (outer / inner < 0.1) == geometric


def test_same_person_at_twice_the_size(tud_people):
    # Measured on four TUD people (about 200 px tall, resized to 400): median cost 0.013-0.023
    # (90th percentile <= 0.035) with scale normalisation, 0.26-0.27 without (the control).
    for image, mask in tud_people[:2]:
        big = cv2.resize(image, None, fx=2, fy=2, interpolation=cv2.INTER_LINEAR)
        big_mask = (
            cv2.resize(mask.astype(np.uint8), None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST) > 0
        )
        xy = F.extract_features(image, mask, role="exemplar", rng=0).xy
        for p, normalised in ((DEFAULT, True), (params(normalise_scale=False), False)):
            cost = unit_distance(describe(image, mask, xy, p), describe(big, big_mask, 2 * xy, p))
            assert (np.median(cost) < 0.06) == normalised
            if normalised:
                assert np.percentile(cost, 90) < 0.08
