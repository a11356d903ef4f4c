"""COCO RLE against the reference implementation: pycocotools' encode, decode, area and toBbox.

The masks come from Hypothesis under one fixed profile (derandomized, small sizes), so a run is
repeatable. COCO counts runs in column-major (Fortran) order; pycocotools wants Fortran-ordered
uint8 arrays, so every mask handed to it goes through ``_fortran``.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import skip_or_fail
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gbdb.formats import rle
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
