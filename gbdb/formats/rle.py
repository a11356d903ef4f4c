"""COCO run-length encoding of binary masks (column-major), uncompressed and compressed.

References
----------
T.-Y. Lin et al. Microsoft COCO: common objects in context. ECCV 2014 (the data format).
"""

from __future__ import annotations

import numpy as np

from gbdb.errors import InputError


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


def _decode_compressed(s: str) -> list[int]:
    # COCO's compressed form: 5-bit groups offset by 48 with a continuation bit, each count after
    # the second stored as a difference to the count two places back.
    counts: list[int] = []
    i = 0
    data = s.encode()
    while i < len(data):
        x, k, more = 0, 0, True
        while more:
            if i >= len(data):
                raise InputError("compressed RLE ends in the middle of a count")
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


def decode(rle: dict, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Decode a COCO RLE (uncompressed list or compressed string) to an (H, W) bool mask."""
    try:
        h, w = (int(v) for v in rle["size"])
        counts = rle["counts"]
    except (KeyError, TypeError, ValueError):
        raise InputError("RLE needs 'size' [h, w] and 'counts'") from None
    if shape is not None and (h, w) != tuple(shape):
        raise InputError(f"RLE size {w} x {h} does not match the image's {shape[1]} x {shape[0]}")
    if isinstance(counts, str):
        counts = _decode_compressed(counts)
    counts = np.asarray(counts, dtype=np.int64)
    if counts.ndim != 1 or np.any(counts < 0) or counts.sum() != h * w:
        raise InputError(f"RLE counts do not add up to {h} x {w} pixels")
    values = np.arange(counts.size) % 2 == 1
    flat = np.repeat(values, counts)
    return flat.reshape((h, w), order="F")
