"""COCO run-length encoding of binary masks (column-major), uncompressed and compressed.

References
----------
T.-Y. Lin et al. Microsoft COCO: common objects in context. ECCV 2014 (the data format).
"""

from __future__ import annotations

import math

import numpy as np

from gbdb.errors import InputError
from gbdb.imageio import MAX_PIXELS


def encode(mask: np.ndarray) -> dict:
    """Uncompressed COCO RLE of an (H, W) bool mask: ``{"size": [H, W], "counts": [...]}``.

    Counts alternate runs of 0 and 1 in column-major (Fortran) order, starting with 0.
    """
    flat = np.asarray(mask, bool).ravel(order="F").astype(np.int8)
    change = np.flatnonzero(np.diff(flat)) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    runs = np.diff(bounds).tolist()
    if flat.size and flat[0] == 1:
        runs = [0] + runs
    return {"size": [int(mask.shape[0]), int(mask.shape[1])], "counts": [int(r) for r in runs]}


def _whole(value: object) -> int | None:
    """``value`` as an int if JSON gave a whole number (an int, or a float such as 12.0)."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        return value
    if isinstance(value, float) and math.isfinite(value) and value.is_integer():
        return int(value)
    return None


def _size(rle: dict, what: str) -> tuple[int, int]:
    size = rle.get("size")
    dims = [_whole(v) for v in size] if isinstance(size, list | tuple) and len(size) == 2 else []
    if len(dims) != 2 or any(d is None or d < 0 for d in dims):
        raise InputError(f"{what}: 'size' must be [height, width], two whole numbers >= 0")
    return dims[0], dims[1]


#: Most characters one compressed count can take: 13 groups of 5 bits hold any 64-bit value.
_MAX_GROUPS = 13


def _decode_compressed(s: str, max_counts: int, what: str) -> list[int]:
    # COCO's compressed form: 5-bit groups offset by 48 with a continuation bit, each count after
    # the second stored as a difference to the count two places back. Every character is in
    # 48-111, so anything else is refused before its bits are read.
    try:
        data = s.encode("ascii")
    except UnicodeEncodeError:
        raise InputError(f"{what}: compressed counts hold a character outside 0-o") from None
    if data and (min(data) < 48 or max(data) > 111):
        raise InputError(f"{what}: compressed counts hold a character outside 0-o")
    counts: list[int] = []
    i = 0
    while i < len(data):
        if len(counts) >= max_counts:
            raise InputError(f"{what}: more runs than the mask has pixels")
        x, k, more = 0, 0, True
        while more:
            if i >= len(data):
                raise InputError(f"{what}: compressed counts end in the middle of a count")
            if k >= _MAX_GROUPS:
                raise InputError(f"{what}: a compressed count is too long")
            c = data[i] - 48
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            i += 1
            k += 1
            if not more and (c & 0x10):
                x |= -1 << (5 * k)
        if len(counts) > 2:
            x += counts[-2]
        counts.append(x)
    return counts


def decode(
    rle: object, expected_shape: tuple[int, int] | None = None, *, what: str = "RLE"
) -> np.ndarray:
    """Decode a COCO RLE (uncompressed list or compressed string) to an (H, W) bool mask.

    Everything the RLE declares is checked before the mask is allocated, so a few bytes cannot
    ask for gigabytes.

    Parameters
    ----------
    rle : dict
        ``{"size": [H, W], "counts": [...] or "..."}`` as read from JSON.
    expected_shape : (H, W), optional
        The image's size; an RLE of another size is refused before anything is decoded. Without
        it the size may be at most ``gbdb.imageio.MAX_PIXELS`` pixels.
    what : str
        What to call the RLE in messages.

    Returns
    -------
    mask : (H, W) bool ndarray

    Raises
    ------
    InputError
        If ``size`` or ``counts`` is missing or of the wrong type, the size differs from
        ``expected_shape`` or is over the pixel limit, a count is negative or not a whole
        number, or the counts do not add up to H x W.
    """
    if not isinstance(rle, dict) or "size" not in rle or "counts" not in rle:
        raise InputError(f"{what}: expected an object with 'size' [height, width] and 'counts'")
    h, w = _size(rle, what)
    if expected_shape is not None:
        eh, ew = (int(v) for v in expected_shape)
        if (h, w) != (eh, ew):
            raise InputError(f"{what}: size {w} x {h} does not match the image's {ew} x {eh}")
    elif h * w > MAX_PIXELS:
        raise InputError(f"{what}: {w} x {h} pixels is over the limit of {MAX_PIXELS:,} pixels")
    n = h * w
    # A mask of n pixels has at most n + 1 runs (the first, of zeros, may be empty).
    counts = rle["counts"]
    if isinstance(counts, str):
        if len(counts) > _MAX_GROUPS * (n + 1):
            raise InputError(f"{what}: compressed counts are longer than {w} x {h} pixels need")
        counts = _decode_compressed(counts, n + 1, what)
    elif isinstance(counts, list):
        if len(counts) > n + 1:
            raise InputError(f"{what}: {len(counts)} runs for {w} x {h} pixels")
        whole = [_whole(c) for c in counts]
        if None in whole:
            raise InputError(f"{what}: 'counts' must be whole numbers")
        counts = whole
    else:
        raise InputError(f"{what}: 'counts' must be a list of numbers or a compressed string")
    if any(c < 0 or c > n for c in counts):
        raise InputError(f"{what}: counts must lie in 0-{n}, the mask's pixels")
    # Each count is at most n and there are at most n + 1: the sum fits in int64.
    runs = np.asarray(counts, dtype=np.int64)
    if int(runs.sum()) != n:
        raise InputError(f"{what}: counts add up to {int(runs.sum())}, not {w} x {h} = {n} pixels")
    values = np.arange(runs.size) % 2 == 1
    return np.repeat(values, runs).reshape((h, w), order="F")
