"""Oriented gradient channels of a person, at a normalised scale.

The geometric blur descriptor (Berg et al. 2005; Chen et al., section 3.1) reads four oriented
channels: the absolute directional derivative ``|cos(phi) Ix + sin(phi) Iy|`` at phi = 0, 45, 90 and
135 degrees, compressed by a sigmoid (``tanh(gain * v)``) so that high-contrast boundaries do not
dominate, and restricted to the (dilated) foreground so the background contributes nothing.

Because the response is linear in the gradient before the absolute value, a channel at any
orientation can be steered from ``Ix`` and ``Iy`` exactly; the rotated descriptors of
:mod:`gbdb.features.blur` rely on that.

Everything here works on a *normalised crop*: the person's box plus a margin, resized so that the
person's scale (the square root of the silhouette's area, which does not change when the person
rotates) is ``reference_scale`` pixels. :class:`Frame` maps between the crop and the original image.

References
----------
.. [1] A. C. Berg, T. L. Berg, J. Malik. Shape matching and object recognition using low
       distortion correspondences. CVPR 2005.
.. [2] B. Chen, N. Nguyen, G. Mori. Human Pose Estimation with Rotated Geometric Blur.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from gbdb.errors import InputError
from gbdb.params import DescriptorParams, SamplingParams

#: Largest side of the normalised crop: a tiny person scale over a large region would otherwise
#: upsample the whole image many times over.
MAX_CROP_SIDE = 4096


@dataclass(frozen=True)
class Frame:
    """Where the normalised crop lies in the original image.

    A point ``(x, y)`` of the original image (origin at the top-left pixel's corner) is
    ``((x - x0) * sx, (y - y0) * sy)`` in the crop. ``sx`` and ``sy`` differ from the nominal
    factor only by the rounding of the crop's size.

    Attributes
    ----------
    x0, y0 : int
        Top-left corner of the crop in original pixels.
    sx, sy : float
        Crop pixels per original pixel.
    scale : float
        The person's scale in original pixels (sqrt of the silhouette's area).
    shape : (int, int)
        Height and width of the crop.
    """

    x0: int
    y0: int
    sx: float
    sy: float
    scale: float
    shape: tuple[int, int]

    def to_local(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) original pixels -> (N, 2) float64 crop pixels."""
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack([(xy[..., 0] - self.x0) * self.sx, (xy[..., 1] - self.y0) * self.sy], -1)

    def to_original(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) crop pixels -> (N, 2) float64 original pixels."""
        xy = np.asarray(xy, dtype=np.float64)
        return np.stack([xy[..., 0] / self.sx + self.x0, xy[..., 1] / self.sy + self.y0], -1)


@dataclass(frozen=True, eq=False)
class Normalised:
    """A person cropped and resized to the reference scale.

    Attributes
    ----------
    grey : (h, w) uint8 ndarray
        The crop in grey levels (for Canny).
    support : (h, w) bool ndarray
        The dilated foreground; everything is True when no mask was given.
    frame : Frame
    empty : bool
        True when a mask was given but holds no foreground: nothing is to be sampled.
    """

    grey: np.ndarray
    support: np.ndarray
    frame: Frame
    empty: bool


def check_image(image: np.ndarray, mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """Validate an image and mask; return the grey image and a bool mask.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB or (H, W) uint8 ndarray
    mask : (H, W) ndarray or None
        Foreground; any dtype, nonzero is foreground.

    Returns
    -------
    grey : (H, W) uint8 ndarray
    mask : (H, W) bool ndarray or None

    Raises
    ------
    InputError
        If the image is not 8-bit grey or RGB, is empty, or the mask's shape differs.
    """
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise InputError(f"image: expected uint8 pixels, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 3:
        grey = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    elif image.ndim == 2:
        grey = np.ascontiguousarray(image)
    else:
        raise InputError(f"image: expected shape (H, W) or (H, W, 3), got {image.shape}")
    if grey.shape[0] == 0 or grey.shape[1] == 0:
        raise InputError(f"image: empty ({image.shape})")
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != grey.shape:
            raise InputError(f"mask: expected shape {grey.shape} like the image, got {mask.shape}")
        mask = mask.astype(bool, copy=False)
    return grey, mask


def person_scale(
    mask: np.ndarray | None,
    image_shape: tuple[int, int],
    dp: DescriptorParams,
    *,
    bbox: tuple[float, float, float, float] | None = None,
    scale: float | None = None,
) -> float:
    """The person's scale in original pixels: sqrt of the silhouette's area.

    An explicit ``scale`` wins; without a mask the person is assumed to fill the box's (or the
    image's) height, ``dp.height_to_scale * height``. An empty mask gives 0.
    """
    if scale is not None:
        if not (math.isfinite(scale) and scale > 0):
            raise InputError(f"scale: expected a positive number of pixels, got {scale}")
        return float(scale)
    if mask is not None:
        return math.sqrt(float(np.count_nonzero(mask)))
    height = bbox[3] if bbox is not None else image_shape[0]
    if not height > 0:
        raise InputError(f"bbox: expected a positive height, got {bbox}")
    return dp.height_to_scale * float(height)


def normalise(
    grey: np.ndarray,
    mask: np.ndarray | None,
    dp: DescriptorParams,
    sp: SamplingParams,
    *,
    bbox: tuple[float, float, float, float] | None = None,
    scale: float | None = None,
) -> Normalised:
    """Crop the person's box plus a margin and resize it to the reference scale.

    Parameters
    ----------
    grey : (H, W) uint8 ndarray
    mask : (H, W) bool ndarray or None
    dp, sp : descriptor and sampling settings
    bbox : (x, y, w, h), optional
        The person's box in original pixels, used when there is no mask.
    scale : float, optional
        The person's scale in original pixels, instead of the mask's.

    Returns
    -------
    Normalised
    """
    h_img, w_img = grey.shape
    s_person = person_scale(mask, grey.shape, dp, bbox=bbox, scale=scale)
    if mask is not None and not mask.any():
        frame = Frame(0, 0, 1.0, 1.0, s_person, (0, 0))
        return Normalised(np.zeros((0, 0), np.uint8), np.zeros((0, 0), bool), frame, empty=True)
    if s_person <= 0:
        raise InputError("scale: the person's scale is zero")
    # Normalised lengths are reference-scale pixels; with normalisation off they are original
    # pixels, so the radii keep their pixel size whatever the person's size (the test control).
    s = dp.reference_scale / s_person if dp.normalise_scale else 1.0
    margin = dp.crop_margin * dp.reference_scale / s
    if mask is not None:
        bx, by, bw, bh = cv2.boundingRect(mask.view(np.uint8))
    elif bbox is not None:
        bx, by, bw, bh = bbox
    else:
        bx, by, bw, bh = 0, 0, w_img, h_img
    x0 = max(0, math.floor(bx - margin))
    y0 = max(0, math.floor(by - margin))
    x1 = min(w_img, math.ceil(bx + bw + margin))
    y1 = min(h_img, math.ceil(by + bh + margin))
    if x1 <= x0 or y1 <= y0:
        raise InputError(f"bbox: {bbox} lies outside the {w_img} x {h_img} image")
    w_out = max(1, round((x1 - x0) * s))
    h_out = max(1, round((y1 - y0) * s))
    if max(w_out, h_out) > MAX_CROP_SIDE:
        raise InputError(
            f"scale: a person of scale {s_person:.1f} px in a {x1 - x0} x {y1 - y0} px region "
            f"would be resized to {w_out} x {h_out} px (at most {MAX_CROP_SIDE}); give a mask or "
            "a box around the person, or a larger scale"
        )
    sx, sy = w_out / (x1 - x0), h_out / (y1 - y0)
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    crop = grey[y0:y1, x0:x1]
    if (w_out, h_out) != (x1 - x0, y1 - y0):
        crop = cv2.resize(crop, (w_out, h_out), interpolation=interp)
    else:
        crop = np.ascontiguousarray(crop)
    if mask is not None:
        m = mask[y0:y1, x0:x1].astype(np.uint8) * 255
        if (w_out, h_out) != (x1 - x0, y1 - y0):
            m = cv2.resize(m, (w_out, h_out), interpolation=interp)
        m = (m >= 128).astype(np.uint8)
        k = int(sp.mask_dilation)
        if k > 0:
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))
            m = cv2.dilate(m, kernel)
        support = m.astype(bool)
    else:
        support = np.ones((h_out, w_out), bool)
    frame = Frame(x0, y0, sx, sy, s_person, (h_out, w_out))
    return Normalised(crop, support, frame, empty=False)


def gradients(grey: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Image derivatives of the [0, 1] grey level, per pixel.

    Parameters
    ----------
    grey : (h, w) uint8 ndarray

    Returns
    -------
    ix, iy : (h, w) float32 ndarray
        d/dx and d/dy (x to the right, y down); Sobel divided by 8 so that a unit ramp gives 1.
    """
    g = grey.astype(np.float32)
    k = 1.0 / (8.0 * 255.0)
    ix = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, scale=k, borderType=cv2.BORDER_REPLICATE)
    iy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, scale=k, borderType=cv2.BORDER_REPLICATE)
    return ix, iy


def oriented_channels(
    ix: np.ndarray,
    iy: np.ndarray,
    support: np.ndarray,
    angles: np.ndarray,
    dp: DescriptorParams,
    *,
    edges: np.ndarray | None = None,
) -> np.ndarray:
    """Steered, rectified and compressed gradient channels.

    Parameters
    ----------
    ix, iy : (h, w) float32 ndarray
        Image derivatives (:func:`gradients`).
    support : (h, w) bool ndarray
        Where the channels may be nonzero (the dilated foreground).
    angles : (A,) float ndarray
        Channel orientations phi in radians.
    dp : DescriptorParams
        ``sigmoid_gain`` and ``absolute`` are used.
    edges : (h, w) bool ndarray, optional
        The sparse variant: keep responses only on these thin (non-maximum suppressed) edges. The
        edge set does not depend on phi, so sparse channels steer exactly as dense ones do.

    Returns
    -------
    channels : (h, w, A) float32 ndarray
        ``tanh(gain * |cos(phi) ix + sin(phi) iy|)`` (signed if ``dp.absolute`` is off), zero outside
        the support; interleaved, as OpenCV blurs all channels of an image in one pass.
    """
    keep = support if edges is None else (support & edges)
    keep = keep.astype(np.float32)
    gain = np.float32(dp.sigmoid_gain)
    out = np.empty(ix.shape + (len(angles),), np.float32)
    for a, phi in enumerate(np.asarray(angles, dtype=np.float64)):
        r = cv2.addWeighted(ix, math.cos(phi), iy, math.sin(phi), 0.0)
        if dp.absolute:
            # tanh(y) = (1 - e^-2y) / (1 + e^-2y) for y >= 0, with OpenCV's vectorised exp, which
            # is several times faster than numpy's tanh.
            np.abs(r, out=r)
            r *= -2.0 * gain
            e = cv2.exp(r)
            r = (1.0 - e) / (1.0 + e)
        else:
            r = np.tanh(r * gain)
        np.multiply(r, keep, out=out[..., a])
    return out
