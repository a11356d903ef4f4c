"""Masks read by a threshold, and boxes checked against the image."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from gbdb.errors import InputError
from gbdb.imageio import box_in_image, decode_mask


def _png(img: Image.Image) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    return buf.getvalue()


def test_threshold_reads_16_bit_and_palette_masks_on_the_0_255_scale():
    grey = np.zeros((6, 8), np.uint16)
    grey[:, 4:] = 40000  # 156 on the 0-255 scale
    data = _png(Image.fromarray(grey))
    assert decode_mask(data, (6, 8), threshold=150)[:, 4:].all()
    assert not decode_mask(data, (6, 8), threshold=160).any()
    pal = Image.new("P", (8, 6))
    pal.putpalette([0, 0, 0, 250, 250, 250] + [0] * 762)
    pal.paste(1, (0, 0, 3, 6))
    m = decode_mask(_png(pal), (6, 8), threshold=128)
    assert m[:, :3].all() and not m[:, 3:].any()


def test_threshold_must_be_a_grey_level():
    data = _png(Image.new("L", (4, 4)))
    with pytest.raises(InputError, match="not a grey level 0-255"):
        decode_mask(data, None, threshold=-1)


def test_box_in_image_clips_a_box_that_overlaps_the_border():
    assert box_in_image((-10.5, 5, 30, 400), (100, 200)) == (0, 5, 20, 100)
    with pytest.raises(InputError, match="lies outside the 200 x 100 image"):
        box_in_image((200, 0, 10, 10), (100, 200, 3))
