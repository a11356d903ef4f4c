"""COCO RLE against the reference implementation: pycocotools' encode, decode, area and toBbox.

The masks come from Hypothesis under one fixed profile (derandomized, small sizes), so a run is
repeatable. COCO counts runs in column-major (Fortran) order; pycocotools wants Fortran-ordered
uint8 arrays, so every mask handed to it goes through ``_fortran``.
"""

from __future__ import annotations

import re
import time
import tracemalloc

import numpy as np
import pytest
from conftest import skip_or_fail
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gbdb import rle
from gbdb.errors import InputError
from gbdb.imageio import MAX_PIXELS
from gbdb.silhouette import mask_bbox

#: The fixed profile: the same examples on every run and machine, no example database on disk.
FIXED = settings(max_examples=150, derandomize=True, deadline=None, database=None)

#: pycocotools' decode (2.0.11 under numpy 2) warns from its compiled part; pytest makes it an error.
COCO_DECODE_WARNING = (
    "ignore:__array__ implementation doesn't accept a copy keyword:DeprecationWarning"
)


@pytest.fixture(scope="module")
def coco():
    """pycocotools.mask, or a skip (a failure under GBDB_STRICT=1) when it is not installed."""
    try:
        from pycocotools import mask
    except ImportError:
        skip_or_fail("pycocotools is not installed (pip install '.[test]'): no reference RLE")
    return mask


@st.composite
def masks(draw) -> np.ndarray:
    """Small (H, W) bool masks: pixel noise (many short runs), or a few rectangles (long runs,
    counts above 31 that take several characters in the compressed form)."""
    h, w = draw(st.integers(1, 40)), draw(st.integers(1, 40))
    if draw(st.booleans()):
        return draw(arrays(np.bool_, (h, w)))
    m = np.zeros((h, w), bool)
    for _ in range(draw(st.integers(0, 3))):
        y0, x0 = draw(st.integers(0, h - 1)), draw(st.integers(0, w - 1))
        y1, x1 = draw(st.integers(y0 + 1, h)), draw(st.integers(x0 + 1, w))
        m[y0:y1, x0:x1] = draw(st.booleans())  # set or clear: overlaps cut holes
    return m


def _fortran(mask: np.ndarray) -> np.ndarray:
    return np.asfortranarray(mask.astype(np.uint8))


@pytest.mark.filterwarnings(COCO_DECODE_WARNING)
@FIXED
@given(mask=masks())
def test_encode_gives_the_counts_pycocotools_gives(coco, mask):
    ours = rle.encode(mask)
    h, w = mask.shape
    assert ours["size"] == [h, w]
    # pycocotools compresses our uncompressed counts to exactly the string it makes from the mask
    assert coco.frPyObjects(ours, h, w) == coco.encode(_fortran(mask))
    np.testing.assert_array_equal(coco.decode(coco.frPyObjects(ours, h, w)), mask)


@FIXED
@given(mask=masks())
def test_decode_reads_pycocotools_compressed_strings(coco, mask):
    theirs = coco.encode(_fortran(mask))
    compressed = {"size": theirs["size"], "counts": theirs["counts"].decode("ascii")}
    decoded = rle.decode(compressed, mask.shape)
    assert decoded.dtype == bool and decoded.shape == mask.shape
    np.testing.assert_array_equal(decoded, mask)


@FIXED
@given(mask=masks())
def test_area_and_box_agree_with_pycocotools(coco, mask):
    # area and toBbox work on the runs without decoding: an independent reading of the counts
    theirs = coco.encode(_fortran(mask))
    decoded = rle.decode({"size": theirs["size"], "counts": theirs["counts"].decode("ascii")})
    assert int(coco.area(theirs)) == int(decoded.sum()) == int(mask.sum())
    box = mask_bbox(decoded)  # the box gbdb exports as a COCO annotation's bbox
    expected = coco.toBbox(theirs).tolist()
    assert (list(box) if box is not None else [0.0, 0.0, 0.0, 0.0]) == expected


def test_the_strategy_reaches_long_runs_and_both_corner_values():
    # the comparisons above are only as good as the masks: make sure the profile's examples include
    # counts that need several compressed characters and masks starting with a set pixel
    seen = {"long": False, "starts_set": False, "empty": False, "noise": False}

    @FIXED
    @given(mask=masks())
    def look(mask):
        counts = rle.encode(mask)["counts"]
        seen["long"] |= max(counts) > 31
        seen["starts_set"] |= bool(mask[0, 0])
        seen["empty"] |= not mask.any()
        seen["noise"] |= len(counts) > 20

    look()
    assert all(seen.values()), seen


# -- malformed and hostile RLE ----------------------------------------------------------------
#: Hostile inputs: fewer examples than the reference comparisons, each of them cheap.
HOSTILE = settings(max_examples=200, derandomize=True, deadline=None, database=None)


def _peak_bytes(fn) -> tuple[object, int]:
    """``fn()``'s result (or the exception it raised) and the most memory it held at once."""
    tracemalloc.start()
    try:
        try:
            out = fn()
        except Exception as exc:  # returned, for the caller's assertion to name it
            out = exc
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_a_huge_declared_size_is_refused_before_anything_is_allocated():
    bomb = {"size": [100_000, 100_000], "counts": [10_000_000_000]}
    start = time.perf_counter()
    out, peak = _peak_bytes(lambda: rle.decode(bomb, (320, 240)))
    assert time.perf_counter() - start < 1.0
    assert isinstance(out, InputError), out
    assert "100000 x 100000" in str(out) and "240 x 320" in str(out)
    assert peak < 1_000_000, f"{peak} bytes held to refuse it"
    # with no image to compare with, the pixel limit refuses it
    out, peak = _peak_bytes(lambda: rle.decode(bomb))
    assert isinstance(out, InputError) and "over the limit" in str(out)
    assert peak < 1_000_000


@pytest.mark.parametrize(
    "bad, message",
    [
        ([], "expected an object"),
        ({"counts": [4]}, "expected an object"),
        ({"size": [2], "counts": [4]}, "'size'"),
        ({"size": [2, -2], "counts": [4]}, "'size'"),
        ({"size": ["2", 2], "counts": [4]}, "'size'"),
        ({"size": [True, 2], "counts": [4]}, "'size'"),
        ({"size": [2.5, 2], "counts": [4]}, "'size'"),
        ({"size": [float("inf"), 2], "counts": [4]}, "'size'"),
        ({"size": [2, 2], "counts": [3]}, "add up to 3"),
        ({"size": [2, 2], "counts": [5, -1]}, "0-4"),
        ({"size": [2, 2], "counts": [2**70, 1]}, "0-4"),
        ({"size": [2, 2], "counts": [1.5, 2.5]}, "whole numbers"),
        ({"size": [2, 2], "counts": [True, 3]}, "whole numbers"),
        ({"size": [2, 2], "counts": ["4"]}, "whole numbers"),
        ({"size": [2, 2], "counts": [[4]]}, "whole numbers"),
        ({"size": [2, 2], "counts": [0, 1, 0, 1, 0, 1, 1]}, "7 runs"),
        ({"size": [2, 2], "counts": {"a": 4}}, "'counts' must be"),
        ({"size": [2, 2], "counts": None}, "'counts' must be"),
        ({"size": [2, 2], "counts": "4 "}, "character"),
        ({"size": [2, 2], "counts": "é"}, "character"),
        ({"size": [2, 2], "counts": "o"}, "middle of a count"),
        ({"size": [2, 2], "counts": "0" * 70}, "longer than"),
        ({"size": [100, 100], "counts": "o" * 20 + "0"}, "too long"),
    ],
)
def test_malformed_rle_is_an_input_error_naming_the_field(bad, message):
    with pytest.raises(InputError, match=re.escape(message)):
        rle.decode(bad)


def test_whole_floats_and_compressed_strings_decode():
    assert rle.decode({"size": [2.0, 2], "counts": [1.0, 3]}).sum() == 3
    m = np.zeros((6, 7), bool)
    m[1:4, 2:6] = True
    assert np.array_equal(rle.decode(rle.encode(m), (6, 7)), m)


#: JSON values of every kind, nested: what a hostile or broken file may hold anywhere.
JSONISH = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=6) | st.dictionaries(st.text(max_size=6), inner),
    max_leaves=20,
)

#: RLE-shaped inputs: real keys with sizes from tiny to absurd and counts near and far from right.
SIZES = st.lists(
    st.integers(-3, 50) | st.sampled_from([10**5, 10**9, 2**63]) | st.floats(), max_size=3
)
COUNTS = (
    st.lists(st.integers(-5, 2000) | st.sampled_from([2**40, 2**64]), max_size=40)
    | st.text(alphabet=st.characters(min_codepoint=40, max_codepoint=120), max_size=40)
    | JSONISH
)
RLE_LIKE = st.fixed_dictionaries({"size": SIZES, "counts": COUNTS}) | JSONISH


@HOSTILE
@given(value=RLE_LIKE, expected=st.none() | st.tuples(st.integers(0, 30), st.integers(0, 30)))
def test_any_json_value_decodes_or_is_refused_as_input(value, expected):
    out, peak = _peak_bytes(lambda: rle.decode(value, expected))
    if isinstance(out, Exception):
        assert isinstance(out, InputError), repr(out)
        assert "\n" not in str(out)
    else:
        assert out.dtype == bool and out.ndim == 2
        if expected is not None:
            assert out.shape == expected
        else:
            assert out.size <= MAX_PIXELS
    if expected is not None:
        # nothing near the declared size is held when it is not the image's
        assert peak < 200_000, f"{peak} bytes for {value!r}"


@HOSTILE
@given(mask=masks(), change=st.integers(-3, 3))
def test_counts_changed_by_a_few_pixels_are_refused(mask, change):
    doc = rle.encode(mask)
    doc["counts"][-1] += change
    if change == 0:
        assert np.array_equal(rle.decode(doc, mask.shape), mask)
    else:
        with pytest.raises(InputError):
            rle.decode(doc, mask.shape)
