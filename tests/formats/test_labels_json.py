"""The labels JSON format refuses every malformed document with one InputError line."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gbdb import rle
from gbdb.errors import InputError
from gbdb.labels_json import Labels, parse_labels, read_labels

HOSTILE = settings(max_examples=200, derandomize=True, deadline=None, database=None)

JSONISH = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner),
    max_leaves=16,
)
FIELDS = st.sampled_from(["format", "version", "template", "joints", "part_masks"])
JOINT = st.fixed_dictionaries(
    {"name": JSONISH | st.just("head")},
    optional={
        "visibility": JSONISH | st.sampled_from(["visible", "occluded", "absent"]),
        "x": JSONISH,
        "y": JSONISH,
    },
)
DOCUMENT = st.dictionaries(FIELDS, JSONISH) | st.fixed_dictionaries(
    {
        "joints": st.lists(JOINT, max_size=3) | st.dictionaries(st.text(max_size=5), JSONISH),
        "part_masks": st.dictionaries(
            st.text(max_size=5),
            st.none() | st.fixed_dictionaries({"size": JSONISH, "counts": JSONISH}) | JSONISH,
        ),
    }
)


@HOSTILE
@given(doc=DOCUMENT | JSONISH)
def test_any_document_parses_or_is_one_input_error(doc):
    try:
        labels = parse_labels(doc, "doc", (4, 3))
    except InputError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("doc")
    else:
        assert isinstance(labels, Labels)
        assert all(m is None or m.shape == (4, 3) for m in labels.part_masks.values())


def test_a_mask_bomb_in_a_labels_file_is_refused_against_the_image(tmp_path):
    path = tmp_path / "bomb.json"
    path.write_text(
        json.dumps({"part_masks": {"torso": {"size": [100000, 100000], "counts": [10**10]}}})
    )
    assert len(path.read_bytes()) < 200
    with pytest.raises(InputError, match="100000 x 100000 does not match the image's 240 x 320"):
        read_labels(path, (320, 240))
    with pytest.raises(InputError, match="over the limit"):
        read_labels(path)


@pytest.mark.parametrize(
    "doc, message",
    [
        ({"version": "1"}, "'version'"),
        ({"version": 1.5}, "'version'"),
        ({"version": 2}, "newer"),
        ({"template": 5}, "'template'"),
        ({"joints": {"head": 3}}, "must be an object"),
        ({"joints": [{"name": "head", "x": 10**400, "y": 1}]}, "numeric x and y"),
        ({"part_masks": [1]}, "'part_masks'"),
        ({"part_masks": {"torso": [1, 2]}}, "part mask 'torso'"),
    ],
)
def test_fields_of_the_wrong_type_are_refused(doc, message):
    with pytest.raises(InputError, match=message):
        parse_labels(doc, "doc")


def test_a_good_document_with_a_mask_of_the_image_size():
    m = np.zeros((4, 3), bool)
    m[1:3, 1] = True
    labels = parse_labels(
        {"joints": [{"name": "head", "x": 1, "y": 2}], "part_masks": {"torso": rle.encode(m)}},
        shape=(4, 3),
    )
    assert labels.joints[0].name == "head"
    assert np.array_equal(labels.part_masks["torso"], m)
