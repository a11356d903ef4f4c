"""Reading, checking and encoding images and masks.

Images are decoded fully with Pillow before OpenCV sees them: OpenCV silently returns a partly
grey picture for a truncated JPEG, and Pillow's full decode raises instead. A pixel limit guards
against decompression bombs.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from gbdb.errors import InputError, NotFoundError

#: Largest image accepted, in pixels (about 8000 x 8000).
MAX_PIXELS = 64_000_000

# Pillow's own bomb check only warns between its limit and twice its limit; ours is the one limit.
Image.MAX_IMAGE_PIXELS = None


def _open_checked(data: bytes, what: str) -> Image.Image:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            img = Image.open(io.BytesIO(data))
            w, h = img.size
            if w * h > MAX_PIXELS:
                raise InputError(
                    f"{what}: {w} x {h} pixels is over the limit of {MAX_PIXELS:,} pixels"
                )
            img.load()  # full decode: a truncated file raises here
    except InputError:
        raise
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombWarning) as exc:
        raise InputError(f"{what}: not a readable image ({exc})") from None
    return img


def read_bytes(path: str | Path) -> bytes:
    """The bytes of a file, or a NotFoundError naming it."""
    p = Path(path)
    if not p.is_file():
        raise NotFoundError(f"{p}: no such file")
    return p.read_bytes()


def decode_image(data: bytes, what: str = "image") -> np.ndarray:
    """Decode image bytes to RGB.

    Returns
    -------
    image : (H, W, 3) uint8 ndarray
    """
    img = _open_checked(data, what)
    if img.mode not in ("RGB", "L"):
        img = img.convert("RGBA").convert("RGB") if "A" in img.mode else img.convert("RGB")
    arr = np.asarray(img.convert("RGB"), dtype=np.uint8)
    if arr.ndim != 3 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise InputError(f"{what}: empty image")
    return np.ascontiguousarray(arr)


def load_image(path: str | Path) -> np.ndarray:
    """Read and fully decode an image file. Returns (H, W, 3) uint8 RGB."""
    return decode_image(read_bytes(path), str(path))


def decode_mask(data: bytes, shape: tuple[int, int] | None, what: str = "mask") -> np.ndarray:
    """Decode a binary mask (grey or RGB PNG whose pixels are 0 or the maximum).

    Parameters
    ----------
    data : bytes
    shape : (H, W) or None
        The image's size; a mask of another size is refused.

    Returns
    -------
    mask : (H, W) bool ndarray
    """
    img = _open_checked(data, what)
    arr = np.asarray(img)
    if arr.ndim == 3:
        if arr.shape[2] == 4:
            arr = arr[..., :3]
        if not (np.all(arr == arr[..., :1])):
            raise InputError(f"{what}: colour mask; expected grey or black and white")
        arr = arr[..., 0]
    if arr.dtype == bool:
        mask = arr.copy()
    else:
        top = 1 if img.mode in ("1",) else np.iinfo(arr.dtype).max if arr.dtype.kind in "ui" else 1
        values = np.unique(arr)
        if not np.all(np.isin(values, (0, top))):
            if values.size <= 2 and values.min() == 0:
                top = values.max()
            else:
                raise InputError(
                    f"{what}: not binary (values {', '.join(map(str, values[:6]))}"
                    f"{'...' if values.size > 6 else ''}); expected 0 and {top}"
                )
        mask = arr == top if top != 0 else np.zeros(arr.shape, bool)
    if shape is not None and mask.shape != tuple(shape):
        raise InputError(
            f"{what}: size {mask.shape[1]} x {mask.shape[0]} does not match the image's "
            f"{shape[1]} x {shape[0]}"
        )
    return mask


def load_mask(path: str | Path, shape: tuple[int, int] | None) -> np.ndarray:
    """Read a binary mask file; see :func:`decode_mask`. Returns (H, W) bool."""
    return decode_mask(read_bytes(path), shape, str(path))


def encode_png(array: np.ndarray) -> bytes:
    """PNG bytes of an (H, W, 3) uint8 RGB image or an (H, W) bool/uint8 mask."""
    if array.dtype == bool:
        array = array.astype(np.uint8) * 255
    if array.ndim == 3:
        array = cv2.cvtColor(array, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", array)
    if not ok:
        raise InputError("could not encode PNG")
    return buf.tobytes()
