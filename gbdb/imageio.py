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
from PIL import Image, UnidentifiedImageError

from gbdb.errors import InputError, NotFoundError

#: Smallest side, in pixels, of the part of a box inside the image that GrabCut is given: below
#: it the box holds too few pixels to learn a colour model from.
MIN_GRABCUT_SIDE = 4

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
    except UnidentifiedImageError:
        # Pillow's own message names the in-memory buffer, which says nothing to the user.
        raise InputError(f"{what}: not a readable image (not a format Pillow reads)") from None
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombWarning) as exc:
        raise InputError(f"{what}: not a readable image ({exc})") from None
    return img


def read_bytes(path: str | Path) -> bytes:
    """The bytes of a file, or a NotFoundError naming it."""
    p = Path(path)
    if not p.is_file():
        raise NotFoundError(f"{p}: no such file")
    return p.read_bytes()


def read_size(path: str | Path) -> tuple[int, int]:
    """(H, W) of an image file from its header alone, without decoding the pixels.

    Raises
    ------
    NotFoundError
        If there is no such file.
    InputError
        If the file is not an image Pillow can open.
    """
    p = Path(path)
    if not p.is_file():
        raise NotFoundError(f"{p}: no such file")
    try:
        with Image.open(p) as img:
            w, h = img.size
    except (OSError, SyntaxError, ValueError) as exc:
        raise InputError(f"{p}: not a readable image ({exc})") from None
    return h, w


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


def decode_mask(
    data: bytes,
    shape: tuple[int, int] | None,
    what: str = "mask",
    threshold: int | None = None,
) -> np.ndarray:
    """Decode a mask: a binary one (grey or RGB PNG whose pixels are 0 or the maximum), or any
    image read by its brightness against a threshold.

    Parameters
    ----------
    data : bytes
    shape : (H, W) or None
        The image's size; a mask of another size is refused.
    threshold : int in 0-255, optional
        Read the mask by its luminance on the 0-255 scale (16-bit masks scaled to it): pixels
        above ``threshold`` are the person. For masks that are not strictly binary: JPEGs,
        anti-aliased edges, a little grey or coloured noise. Without it such masks are
        refused, since no single reading of them is right for all.

    Returns
    -------
    mask : (H, W) bool ndarray

    Raises
    ------
    InputError
        The data is not an image, the mask is not binary (or in colour) and no threshold is
        given, or its size is not ``shape``.
    """
    if threshold is not None and not 0 <= threshold <= 255:
        raise InputError(f"mask threshold {threshold} is not a grey level 0-255")
    img = _open_checked(data, what)
    if threshold is not None:
        mask = grey_levels(img) > threshold
    else:
        mask = _binary_mask(img, what)
    if shape is not None and mask.shape != tuple(shape):
        raise InputError(
            f"{what}: size {mask.shape[1]} x {mask.shape[0]} does not match the image's "
            f"{shape[1]} x {shape[0]}"
        )
    return mask


#: What the refusals of masks that are not binary add: how to read them anyway.
_THRESHOLD_HINT = (
    "give --mask-threshold LEVEL to read it by brightness: pixels above LEVEL are the person"
)


def _binary_mask(img: Image.Image, what: str) -> np.ndarray:
    arr = np.asarray(img)
    if arr.ndim == 3:
        if arr.shape[2] == 4:
            arr = arr[..., :3]
        if not (np.all(arr == arr[..., :1])):
            raise InputError(
                f"{what}: colour mask; expected grey or black and white ({_THRESHOLD_HINT})"
            )
        arr = arr[..., 0]
    if arr.dtype == bool:
        return arr.copy()
    top = 1 if img.mode in ("1",) else np.iinfo(arr.dtype).max if arr.dtype.kind in "ui" else 1
    values = np.unique(arr)
    if not np.all(np.isin(values, (0, top))):
        if values.size <= 2 and values.min() == 0:
            top = values.max()
        else:
            raise InputError(
                f"{what}: not binary (values {', '.join(map(str, values[:6]))}"
                f"{'...' if values.size > 6 else ''}); expected 0 and {top} ({_THRESHOLD_HINT})"
            )
    return arr == top if top != 0 else np.zeros(arr.shape, bool)


def grey_levels(img: Image.Image) -> np.ndarray:
    """(H, W) float luminance of an image on the 0-255 scale.

    Colours count by their luma (ITU-R 601, Pillow's ``L``); palette images by their colours;
    alpha is ignored; 16-bit grey is scaled to 0-255 rather than clipped.
    """
    if img.mode in ("I", "I;16", "I;16B", "I;16L"):
        return np.asarray(img, dtype=np.float64) * (255.0 / 65535.0)
    if img.mode == "1":
        return np.asarray(img, dtype=np.float64) * 255.0
    if img.mode != "L":
        img = img.convert("RGB").convert("L")
    return np.asarray(img, dtype=np.float64)


def load_mask(
    path: str | Path, shape: tuple[int, int] | None, threshold: int | None = None
) -> np.ndarray:
    """Read a mask file; see :func:`decode_mask`. Returns (H, W) bool."""
    return decode_mask(read_bytes(path), shape, str(path), threshold)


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


def box_in_image(
    bbox: tuple[float, float, float, float],
    shape: tuple[int, ...],
    *,
    min_side: int = 1,
    what: str = "box",
) -> tuple[int, int, int, int]:
    """The pixels of a box that lie inside an image.

    Parameters
    ----------
    bbox : (x, y, w, h) in pixels
    shape : (H, W) or (H, W, C) of the image
    min_side : fewest pixels the part inside must have across and down

    Returns
    -------
    (x0, y0, x1, y1) : int, the part inside, half-open (``image[y0:y1, x0:x1]``)

    Raises
    ------
    InputError
        The box lies outside the image, or so little of it inside that less than ``min_side``
        pixels remain across or down; or the box itself is smaller than that. The message
        names the box and the image's size, so a box meant for another image (or given as
        x0,y0,x1,y1) is recognised as such.
    """
    h, w = int(shape[0]), int(shape[1])
    x, y, bw, bh = (float(v) for v in bbox)
    text = f"{what} {','.join(f'{v:g}' for v in bbox)}"
    x0, y0 = max(0, int(np.floor(x))), max(0, int(np.floor(y)))
    x1, y1 = min(w, int(np.ceil(x + bw))), min(h, int(np.ceil(y + bh)))
    if x1 <= x0 or y1 <= y0:
        raise InputError(f"{text} lies outside the {w} x {h} image")
    if x1 - x0 < min_side or y1 - y0 < min_side:
        if bw >= min_side and bh >= min_side:
            raise InputError(
                f"{text} lies mostly outside the {w} x {h} image: only {x1 - x0} x {y1 - y0} "
                "pixels of it are inside"
            )
        raise InputError(f"{text} is smaller than {min_side} x {min_side} pixels")
    return x0, y0, x1, y1
