"""Reading and checking images and masks, and estimating a foreground.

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
from gbdb.prior import PROBABLE_FOREGROUND, SURE_BACKGROUND, SURE_FOREGROUND

#: How much of the box's size around it (each side) GrabCut sees. A local background colour
#: model separates a walker from the wall behind better than the whole street's, and the
#: graph is smaller: on the tud-dev tuning split (28 queries, mean-shape prior) the
#: silhouette IoU went from 0.704 (whole image) to 0.722, at 0.6 of the time; 0.5 and 1.0
#: gave 0.715 and 0.713.
GRABCUT_CONTEXT = 0.25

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


def mask_from_background(image: np.ndarray, background: np.ndarray, threshold: float = 30.0):
    """Foreground by background subtraction against an empty plate of the same scene.

    Parameters
    ----------
    image, background : (H, W, 3) uint8
    threshold : float
        Colour distance (0-441) above which a pixel is foreground.

    Returns
    -------
    mask : (H, W) bool, the largest connected foreground blob after a small opening and closing.
    """
    if image.shape != background.shape:
        raise InputError(
            f"background plate size {background.shape[1]} x {background.shape[0]} does not match "
            f"the image's {image.shape[1]} x {image.shape[0]}"
        )
    diff = np.linalg.norm(image.astype(np.float32) - background.astype(np.float32), axis=2)
    fg = (cv2.GaussianBlur(diff, (5, 5), 0) > threshold).astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, kernel)
    fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, kernel)
    return largest_component(fg.astype(bool))


def largest_component(mask: np.ndarray) -> np.ndarray:
    """The largest 8-connected component of a (H, W) bool mask (empty stays empty)."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == best


def grabcut_mask(
    image: np.ndarray,
    bbox: tuple[float, float, float, float],
    iterations: int = 5,
    *,
    prior: np.ndarray | None = None,
    sure_foreground: np.ndarray | None = None,
    context: float | None = GRABCUT_CONTEXT,
    sure_background: float = SURE_BACKGROUND,
    largest: bool = True,
) -> np.ndarray:
    """Estimate a person's silhouette from a box with OpenCV's GrabCut.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB
    bbox : (x, y, w, h) in pixels; clipped to the image. Outside it is background.
    prior : (H, W) float in [0, 1], optional
        How likely each pixel is the person (``gbdb.prior.place_prior``): above
        ``SURE_FOREGROUND`` it is fixed as foreground, above ``PROBABLE_FOREGROUND`` it starts
        as probable foreground, below ``sure_background`` it is fixed as background and the
        rest of the box starts as probable background. Without a prior the whole box starts as
        probable foreground.
    sure_foreground : (H, W) bool, optional
        Pixels known to be the person (the labelled limbs), fixed as foreground.
    context : float or None
        GrabCut sees only the box and this fraction of its size around it on each side, so
        its background colours are those near the person (None: the whole image).
    sure_background : float
        See ``prior``; 0 fixes none of the box as background.
    largest : bool
        Keep only the largest foreground component (False: all of them).

    Returns
    -------
    mask : (H, W) bool, the (largest) foreground component(s) inside the box.

    References
    ----------
    C. Rother, V. Kolmogorov, A. Blake. "GrabCut": interactive foreground extraction using
    iterated graph cuts. SIGGRAPH 2004.
    """
    h, w = image.shape[:2]
    x0, y0, x1, y1 = box_in_image(bbox, (h, w), min_side=MIN_GRABCUT_SIDE)
    # The window GrabCut works in: the box and some context around it.
    if context is None:
        wx0, wy0, wx1, wy1 = 0, 0, w, h
    else:
        mx, my = context * (x1 - x0), context * (y1 - y0)
        wx0, wy0 = int(max(0, np.floor(x0 - mx))), int(max(0, np.floor(y0 - my)))
        wx1, wy1 = int(min(w, np.ceil(x1 + mx))), int(min(h, np.ceil(y1 + my)))
    window = (slice(wy0, wy1), slice(wx0, wx1))
    bgr = cv2.cvtColor(np.ascontiguousarray(image[window]), cv2.COLOR_RGB2BGR)
    gc = np.full(bgr.shape[:2], cv2.GC_BGD, np.uint8)
    inside = np.zeros(bgr.shape[:2], bool)
    inside[y0 - wy0 : y1 - wy0, x0 - wx0 : x1 - wx0] = True
    if prior is None:
        gc[inside] = cv2.GC_PR_FGD
    else:
        p = prior[window]
        gc[inside] = cv2.GC_PR_BGD
        gc[inside & (p < sure_background)] = cv2.GC_BGD
        gc[inside & (p > PROBABLE_FOREGROUND)] = cv2.GC_PR_FGD
        gc[inside & (p > SURE_FOREGROUND)] = cv2.GC_FGD
    if sure_foreground is not None:
        gc[inside & sure_foreground[window]] = cv2.GC_FGD
    # GrabCut needs some background in its window; a box covering all of it has none.
    if inside.all():
        for edge in (gc[:2, :], gc[-2:, :], gc[:, :2], gc[:, -2:]):
            edge[edge != cv2.GC_FGD] = cv2.GC_BGD
    bgd = np.zeros((1, 65), np.float64)
    fgd = np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)  # GrabCut's GMM initialisation is random: keep results repeatable
    if (gc == cv2.GC_FGD).any() or (gc == cv2.GC_PR_FGD).any():
        cv2.grabCut(bgr, gc, None, bgd, fgd, iterations, cv2.GC_INIT_WITH_MASK)
    fg = np.zeros((h, w), bool)
    fg[window] = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
    return largest_component(fg) if largest else fg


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


def mask_bbox(mask: np.ndarray) -> tuple[float, float, float, float] | None:
    """(x, y, w, h) of a mask's foreground, or None when it is empty."""
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return None
    return (
        float(xs.min()),
        float(ys.min()),
        float(xs.max() + 1 - xs.min()),
        float(ys.max() + 1 - ys.min()),
    )
