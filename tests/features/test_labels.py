"""label_points: part of each sample point, the most distal part where masks overlap."""

from __future__ import annotations

import numpy as np
import pytest
from gb_helpers import make_figure

from gbdb import features as F
from gbdb.errors import InputError
from gbdb.skeleton import load_template


@pytest.fixture(scope="module")
def figure():
    return make_figure()


@pytest.fixture
def skel():
    return load_template("default14")


def _box(shape, x0, y0, x1, y1):
    m = np.zeros(shape, bool)
    m[y0:y1, x0:x1] = True
    return m


def test_overlap_goes_to_the_most_distal_part(skel):
    shape = (50, 50)
    masks = {
        "torso": _box(shape, 10, 10, 40, 40),
        "left_upper_arm": _box(shape, 20, 10, 30, 30),
        "left_lower_arm": _box(shape, 20, 20, 30, 45),
    }
    xy = np.array(
        [[12.5, 12.5], [25.5, 15.5], [25.5, 25.5], [25.5, 42.5], [2.5, 2.5], [-3.0, 60.0]]
    )
    got = F.label_points(xy, masks, skel, max_distance=0.0)
    names = skel.part_names
    want = ["torso", "left_upper_arm", "left_lower_arm", "left_lower_arm", None, None]
    assert [names[i] if i >= 0 else None for i in got] == want


def test_points_just_outside_take_the_nearest_part(skel):
    shape = (50, 50)
    masks = {"torso": _box(shape, 10, 10, 20, 40), "left_thigh": _box(shape, 30, 10, 40, 40)}
    xy = np.array([[21.5, 20.5], [28.5, 20.5], [25.0, 20.5], [5.0, 5.0]])
    got = F.label_points(xy, masks, skel, max_distance=3.0)
    names = skel.part_names
    assert names[got[0]] == "torso" and names[got[1]] == "left_thigh"
    assert got[2] == -1 and got[3] == -1  # 5 px from both, beyond the limit


def test_labels_of_a_synthetic_figure(figure):
    skel = load_template(figure.skeleton)
    f = F.extract_features(figure.image, figure.mask, role="exemplar", rng=0)
    labels = F.label_points(f.xy, figure.part_masks, skel)
    assert labels.shape == (len(f),) and labels.dtype == np.int64
    assert np.mean(labels >= 0) > 0.9
    assert len(set(labels[labels >= 0].tolist())) >= 7  # points on most parts


def test_no_points_or_masks(skel):
    assert F.label_points(np.zeros((0, 2)), {}, skel).shape == (0,)
    np.testing.assert_array_equal(F.label_points(np.ones((3, 2)), {}, skel), [-1, -1, -1])


def test_unknown_part_and_bad_shapes_raise(skel):
    with pytest.raises(InputError, match="unknown part"):
        F.label_points(np.ones((1, 2)), {"tail": np.ones((5, 5), bool)}, skel)
    with pytest.raises(InputError, match="one shape"):
        F.label_points(
            np.ones((1, 2)),
            {"torso": np.ones((5, 5), bool), "left_thigh": np.ones((6, 5), bool)},
            skel,
        )
    with pytest.raises(InputError, match="xy"):
        F.label_points(np.ones((3,)), {"torso": np.ones((5, 5), bool)}, skel)
