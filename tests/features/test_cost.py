"""gb_costs against a direct computation."""

from __future__ import annotations

import numpy as np
import pytest

from gbdb import features as F
from gbdb.errors import InputError


@pytest.fixture
def data():
    rng = np.random.default_rng(0)
    rot = rng.random((3, 7, 192), dtype=np.float32)
    rot[1, 2] = 0.0  # a point without edges in reach
    q = rng.random((11, 192), dtype=np.float32)
    cand = rng.integers(0, 11, (7, 5))
    return rot, q, cand


@pytest.mark.parametrize("normalised", [True, False])
def test_costs_match_a_direct_loop(data, normalised):
    rot, q, cand = data
    got = F.gb_costs(rot, q, cand, normalised=normalised)
    assert got.shape == (3, 7, 5) and got.dtype == np.float32

    def unit(v):
        n = np.linalg.norm(v)
        return v / n if normalised and n > 0 else v

    want = np.array(
        [
            [[np.linalg.norm(unit(rot[t, i]) - unit(q[j])) for j in cand[i]] for i in range(7)]
            for t in range(3)
        ]
    )
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


def test_identical_descriptors_cost_zero(data):
    rot, q, _ = data
    c = F.gb_costs(q[None, :4], q, np.arange(4)[:, None])
    np.testing.assert_allclose(c, 0.0, atol=1e-3)


def test_padding_costs_inf(data):
    rot, q, cand = data
    cand = cand.copy()
    cand[0, 1] = -1
    c = F.gb_costs(rot, q, cand)
    assert np.isinf(c[:, 0, 1]).all() and np.isfinite(np.delete(c.reshape(3, -1), 1, 1)).all()


def test_bad_shapes_raise(data):
    rot, q, cand = data
    with pytest.raises(InputError, match="query_desc"):
        F.gb_costs(rot, q[:, :10], cand)
    with pytest.raises(InputError, match="candidates"):
        F.gb_costs(rot, q, cand[:3])
    with pytest.raises(InputError, match="out of range"):
        F.gb_costs(rot, q, cand + 100)


def test_empty_inputs_give_empty_costs(data):
    rot, q, _ = data
    assert F.gb_costs(rot[:, :0], q, np.zeros((0, 5), int)).shape == (3, 0, 5)
