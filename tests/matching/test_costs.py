"""Distortion and descriptor costs: the paper's formulas, symmetry and degenerate cases."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gbdb.errors import InputError
from gbdb.matching import costs
from gbdb.params import IQPParams

DMAX = costs.max_distortion()
coord = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)
vectors = arrays(np.float64, (5, 2), elements=coord)


def test_matches_equations_2_and_3():
    r, s = np.array([3.0, 4.0]), np.array([0.0, 10.0])
    nr, ns = 5.0, 10.0
    angle = math.acos((r @ s) / (nr * ns))
    expected = 0.1 * (10.0 / (nr * ns) + 1.0) * angle + 0.9 * abs(nr - ns) / (nr + ns)
    assert costs.distortion(r, s) == pytest.approx(expected, abs=1e-8)


def test_angle_is_the_arccos_of_the_paper():
    rng = np.random.default_rng(0)
    r = rng.normal(size=(20000, 2)) * rng.uniform(0.1, 100, size=(20000, 1))
    s = rng.normal(size=(20000, 2)) * rng.uniform(0.1, 100, size=(20000, 1))
    # gamma = 1, alpha_d = 0, beta_d = 1 leaves the bare angle.
    angle = costs.distortion(r, s, gamma=1.0, alpha_d=0.0, beta_d=1.0)
    cos = (r * s).sum(1) / (np.linalg.norm(r, axis=1) * np.linalg.norm(s, axis=1))
    np.testing.assert_allclose(angle, np.arccos(np.clip(cos, -1, 1)), atol=1e-7)
    cross = r[:, 0] * s[:, 1] - r[:, 1] * s[:, 0]
    exact = np.arctan2(np.abs(cross), (r * s).sum(1))
    np.testing.assert_allclose(angle, exact, atol=6e-8)


def test_identical_offsets_cost_nothing():
    r = np.array([[1.0, 2.0], [-30.0, 4.5], [1e-3, 5.0]])
    np.testing.assert_allclose(costs.distortion(r, r), 0.0, atol=1e-12)


def test_rotation_and_scaling_cost_grow():
    r = np.array([10.0, 0.0])
    angles = np.linspace(0, np.pi, 9)
    s = 10.0 * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    d = costs.distortion(r, s)
    assert np.all(np.diff(d) > 0)
    lengths = np.array([10.0, 12.0, 20.0, 40.0])
    d = costs.distortion(r, np.stack([lengths, 0 * lengths], axis=1))
    assert np.all(np.diff(d) > 0)


def test_small_angles_are_accurate():
    # arccos of a rounded cosine would give about 1.5e-8 here; the true angle is 1e-10.
    r, s = np.array([1e3, 0.0]), np.array([1e3, 1e-7])
    assert costs.distortion(r, s, gamma=1.0, alpha_d=0.0) == pytest.approx(1e-10, rel=1e-6)


@pytest.mark.parametrize(
    "r, s",
    [([0.0, 0.0], [3.0, 1.0]), ([3.0, 1.0], [0.0, 0.0]), ([0.0, 0.0], [0.0, 0.0])],
)
def test_collapsed_offsets_cost_the_maximum(r, s):
    d = costs.distortion(np.array(r), np.array(s))
    assert np.isfinite(d) and d == pytest.approx(DMAX)
    assert DMAX == pytest.approx(0.1 * 11.0 * np.pi + 0.9)


def test_opposite_offsets_cost_less_than_collapse():
    # A flipped offset is bad, but a collapse onto one query point is the worst case.
    d = costs.distortion(np.array([0.5, 0.0]), np.array([-0.5, 0.0]))
    assert d < DMAX


@given(vectors, vectors)
def test_symmetric_bounded_and_finite(r, s):
    d1 = costs.distortion(r, s)
    d2 = costs.distortion(s, r)
    np.testing.assert_array_equal(d1, d2)
    assert np.all(np.isfinite(d1))
    assert np.all((d1 >= 0) & (d1 <= DMAX + 1e-12))


@given(vectors, vectors, st.floats(0.01, 100.0))
def test_unit_makes_costs_scale_free(r, s, k):
    # Offsets k times longer measured in a k times longer unit cost the same.
    a = costs.distortion(r, s, unit=1.0)
    b = costs.distortion(r * k, s * k, unit=k)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)


def test_broadcasts():
    r = np.zeros((4, 1, 2)) + [1.0, 0.0]
    s = np.random.default_rng(0).normal(size=(1, 6, 2))
    assert costs.distortion(r, s).shape == (4, 6)


def test_params_and_unit():
    p = IQPParams(gamma=1.0, alpha_d=0.0, beta_d=2.0)
    d = costs.distortion_from_params(np.array([1.0, 0.0]), np.array([0.0, 1.0]), p)
    assert d == pytest.approx(np.pi)
    assert costs.distortion_unit(200.0, IQPParams(distortion_unit=0.01)) == pytest.approx(2.0)
    with pytest.raises(InputError):
        costs.distortion_unit(0.0)


def test_bad_input():
    with pytest.raises(InputError):
        costs.distortion(np.zeros((3, 3)), np.zeros((3, 3)))
    with pytest.raises(InputError):
        costs.distortion(np.zeros(2), np.zeros(2), unit=0.0)
    with pytest.raises(InputError):
        costs.descriptor_cost(np.zeros((2, 3)), np.zeros((2, 4)))


def test_descriptor_cost_is_l2():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(5, 192)), rng.normal(size=(7, 192))
    expected = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    np.testing.assert_allclose(costs.descriptor_cost(a, b), expected, rtol=1e-9)
    assert np.all(costs.descriptor_cost(a, a).diagonal() < 1e-6)
