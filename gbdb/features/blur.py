"""Geometric blur descriptors, rotated exactly by steering the channels.

The geometric blur of a channel ``S`` about a point ``x0`` is ``B_x0(x) = S_{a|x| + b}(x0 - x)``,
``S_d = S * G_d`` (Berg et al. 2005, eq. 1 of Chen et al.): the farther a sample from the centre, the
more it is blurred, so the descriptor tolerates the small shifts that deformation causes far from the
point. Per channel it is sampled at 12 orientations and 4 logarithmically spaced radii, 4 x 12 x 4 =
192 values.

The blur is not computed per point: each channel is blurred once per radius, with sigma
``gb_alpha * r + gb_beta``, on a pyramid (each level subsampled as far as its blur allows), and every
sample is read bilinearly from the level of its radius.

Rotation (Chen et al., section 3.1, ``GBC_theta``): if the image is rotated by theta about ``x0``
(``y = R(theta) x``, in x-right/y-down pixel coordinates, so positive theta turns clockwise on
screen), the gradient turns with it and the channel at phi of the rotated image is the channel at
``phi - theta`` of the original. The rotated image's descriptor is therefore::

    D_theta[c, o, k] = S_{phi_c - theta}(x0 + r_k * u(a_o - theta)),   u(a) = (cos a, sin a)

the original's channels at ``phi_c - theta`` sampled on the pattern turned by ``-theta``. For
absolute channels the orientation wraps at 180 degrees, so a stack holding the orientations of a
15 degree grid (12 of them) serves every angle of the matcher's grid exactly.

Descriptor layout: index ``c * (O * R) + o * R + k`` for channel c, orientation o, radius k.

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
from gbdb.features import channels as ch
from gbdb.features import sampling
from gbdb.params import DEFAULT, DescriptorParams, Params, descriptor_hash

# OpenCV's remap refuses maps with a side of SHRT_MAX or more; samples are laid out in rows.
_REMAP_ROW = 4096
# A level may be subsampled as long as its blur stays this many of its own pixels wide, which keeps
# the bilinear reads and the aliasing of the subsampling negligible.
_MIN_LEVEL_SIGMA = 2.0
_ANGLE_TOL = 1e-6


@dataclass(frozen=True, eq=False)
class ChannelStack:
    """Blurred oriented channels of one image, ready to be sampled.

    Attributes
    ----------
    frame : gbdb.features.channels.Frame
        Maps original pixels to the normalised crop the channels live in.
    angles : (A,) float64 ndarray
        Orientations held, radians in [0, period).
    period : float
        pi for absolute channels, 2 pi for signed ones.
    atlas : (Ha, Wa) float32 ndarray
        Every blur level of every held channel side by side in one image, each surrounded by zeros,
        so that all samples of all radii and angles are read by a single bilinear remap. Level k is
        the channels blurred with ``sigmas[k]`` and subsampled by ``factors[k]``: its pixel j has
        its centre at ``factors[k] * j + 0.5`` crop pixels.
    origins : (R, A, 2) float64 ndarray
        (x, y) atlas position of pixel (0, 0) of level k, channel a.
    level_shapes : (R, 2) int ndarray
        Height and width of each level.
    factors : tuple of int
    sigmas : (R,) float64 ndarray
        Blur of each radius, crop pixels.
    radii : (R,) float64 ndarray
        Sampling radii, crop pixels.
    orientations : (O,) float64 ndarray
        Sampling directions a_o, radians.
    channel_angles : (C,) float64 ndarray
        The descriptor's channel orientations phi_c, radians.
    support, edges : (h, w) bool ndarray
        The dilated foreground and its Canny edges (the sample points' candidates).
    param_hash : str
    """

    frame: ch.Frame
    angles: np.ndarray
    period: float
    atlas: np.ndarray
    origins: np.ndarray
    level_shapes: np.ndarray
    factors: tuple[int, ...]
    sigmas: np.ndarray
    radii: np.ndarray
    orientations: np.ndarray
    channel_angles: np.ndarray
    support: np.ndarray
    edges: np.ndarray
    param_hash: str

    @property
    def dim(self) -> int:
        """Descriptor length C * O * R."""
        return len(self.channel_angles) * len(self.orientations) * len(self.radii)


def pattern(dp: DescriptorParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The sampling pattern in crop pixels.

    Returns
    -------
    radii : (R,) float64 ndarray
        Logarithmically spaced from ``radius_min`` to ``radius_max`` times the reference scale.
    sigmas : (R,) float64 ndarray
        ``gb_alpha * r + gb_beta``.
    orientations : (O,) float64 ndarray
        Equally spaced directions from 0.
    """
    if dp.n_radii < 1 or dp.n_orientations < 1:
        raise InputError("descriptor params: n_radii and n_orientations must be at least 1")
    if not 0 < dp.radius_min <= dp.radius_max:
        raise InputError("descriptor params: expected 0 < radius_min <= radius_max")
    radii = dp.reference_scale * np.geomspace(dp.radius_min, dp.radius_max, dp.n_radii)
    sigmas = dp.gb_alpha * radii + dp.gb_beta
    if np.any(sigmas <= 0):
        raise InputError("descriptor params: gb_alpha * r + gb_beta must be positive")
    orientations = 2 * math.pi * np.arange(dp.n_orientations) / dp.n_orientations
    return radii, sigmas, orientations


def _blur(img: np.ndarray, sigma: float) -> np.ndarray:
    if sigma < 0.05:
        return img
    # Constant zero border: the channels are zero outside the support, so this is exact.
    out = cv2.GaussianBlur(img, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
    return out.reshape(img.shape)


def blur_levels(
    channels: np.ndarray, sigmas: np.ndarray
) -> tuple[tuple[np.ndarray, ...], tuple[int, ...]]:
    """Blur the channels once per sigma, on a pyramid.

    Level k is reached from level k-1 (blurs add in variance) and subsampled by a power of two as
    long as its sigma stays ``_MIN_LEVEL_SIGMA`` of its own pixels, so the large outer blurs are
    cheap.

    Parameters
    ----------
    channels : (h, w, A) float32 ndarray
    sigmas : (R,) float ndarray, increasing

    Returns
    -------
    levels : tuple of (h_k, w_k, A) float32 ndarray
    factors : tuple of int
    """
    levels, factors = [], []
    prev, prev_sigma, prev_d = channels, 0.0, 1
    for sigma in np.asarray(sigmas, dtype=np.float64):
        if sigma < prev_sigma:
            raise InputError("blur sigmas must not decrease with the radius")
        d = prev_d
        while sigma / (2 * d) >= _MIN_LEVEL_SIGMA:
            d *= 2
        f = d // prev_d
        residual = math.sqrt(max(sigma**2 - prev_sigma**2, 0.0))
        if prev_sigma / d >= 1.0:
            # Already smooth enough at the coarser spacing: subsample first, blur the rest there.
            level = _blur(np.ascontiguousarray(prev[::f, ::f]), residual / d)
        else:
            level = np.ascontiguousarray(_blur(prev, residual / prev_d)[::f, ::f])
        levels.append(level)
        factors.append(d)
        prev, prev_sigma, prev_d = level, sigma, d
    return tuple(levels), tuple(factors)


def pack_atlas(
    levels: tuple[np.ndarray, ...], pad: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lay every level and channel out in one zero-padded single-channel image.

    Parameters
    ----------
    levels : tuple of (h_k, w_k, A) float32 ndarray
    pad : int
        Zero pixels around every tile; at least the pattern's reach beyond the crop in level
        pixels, so reads around points inside the crop need no clipping.

    Returns
    -------
    atlas : (Ha, Wa) float32 ndarray
    origins : (R, A, 2) float64 ndarray
        (x, y) of each tile's pixel (0, 0) in the atlas.
    shapes : (R, 2) int64 ndarray
        (h_k, w_k).
    """
    a = levels[0].shape[2]
    cols = math.ceil(math.sqrt(a))
    tiles_rows = math.ceil(a / cols)
    shapes = np.array([lv.shape[:2] for lv in levels], np.int64)
    # Tiles of one level in a grid of `cols` columns; levels stacked downwards, zeros between.
    tile_w = shapes[:, 1] + pad
    tile_h = shapes[:, 0] + pad
    width = pad + cols * int(tile_w.max())
    height = pad + int((tiles_rows * tile_h).sum())
    if width >= 32767 or height >= 32767:
        raise InputError(
            f"image: the normalised crop is too large ({levels[0].shape[:2]}); give a mask, a box "
            "or the person's scale"
        )
    atlas = np.zeros((height, width), np.float32)
    origins = np.zeros((len(levels), a, 2))
    y = pad
    for k, lv in enumerate(levels):
        h, w = lv.shape[:2]
        for c in range(a):
            ox = pad + (c % cols) * int(tile_w[k])
            oy = y + (c // cols) * int(tile_h[k])
            atlas[oy : oy + h, ox : ox + w] = lv[..., c]
            origins[k, c] = ox, oy
        y += tiles_rows * int(tile_h[k])
    return atlas, origins, shapes


def _held_angles(channel_angles: np.ndarray, step: float | None, period: float) -> np.ndarray:
    if step is None:
        return np.sort(np.mod(channel_angles, period))
    n = period / step
    if step <= 0 or abs(n - round(n)) > 1e-6:
        raise InputError(
            f"angle step: {math.degrees(step):g} degrees does not divide "
            f"{math.degrees(period):g} degrees"
        )
    rot = step * np.arange(round(n))
    a = np.mod(channel_angles[:, None] - rot[None, :], period).ravel()
    a = np.unique(np.round(a / _ANGLE_TOL) * _ANGLE_TOL)
    return np.mod(a, period)


def build_stack(
    norm: ch.Normalised,
    params: Params,
    *,
    angle_step: float | None = None,
    edges: np.ndarray | None = None,
) -> ChannelStack:
    """Channels and blur levels of a normalised crop.

    Parameters
    ----------
    norm : gbdb.features.channels.Normalised
    params : Params
    angle_step : float, optional
        Rotation grid step in radians: the stack holds every orientation ``phi_c - k * step``.
        None holds the descriptor's channels only (unrotated descriptors).
    edges : (h, w) bool ndarray, optional
        Canny edges of the crop, if already computed.

    Returns
    -------
    ChannelStack
    """
    dp = params.descriptor
    radii, sigmas, orientations = pattern(dp)
    channel_angles = np.radians(np.asarray(dp.channel_angles_deg, dtype=np.float64))
    period = math.pi if dp.absolute else 2 * math.pi
    angles = _held_angles(channel_angles, angle_step, period)
    if edges is None:
        edges = sampling.edge_map(norm.grey, norm.support, params.sampling)
    h, w = norm.grey.shape
    if norm.empty or h == 0 or w == 0:
        levels = tuple(np.zeros((1, 1, len(angles)), np.float32) for _ in sigmas)
        factors = tuple(1 for _ in sigmas)
    else:
        ix, iy = ch.gradients(norm.grey)
        thin = None
        if dp.sparse:
            # Berg's sparse signal: the thin ridge of non-maximum suppressed gradients (Canny with
            # one low threshold, so no hysteresis). It does not depend on phi: steering stays exact.
            t = dp.sparse_threshold
            thin = cv2.Canny(norm.grey, t, t, L2gradient=True) > 0
        chans = ch.oriented_channels(ix, iy, norm.support, angles, dp, edges=thin)
        levels, factors = blur_levels(chans, sigmas)
    reach = max(r / f for r, f in zip(radii, factors, strict=True))
    atlas, origins, shapes = pack_atlas(levels, pad=math.ceil(reach) + 2)
    return ChannelStack(
        frame=norm.frame,
        angles=angles,
        period=period,
        atlas=atlas,
        origins=origins,
        level_shapes=shapes,
        factors=factors,
        sigmas=sigmas,
        radii=radii,
        orientations=orientations,
        channel_angles=channel_angles,
        support=norm.support,
        edges=edges,
        param_hash=descriptor_hash(dp, params.sampling),
    )


def prepare_rotations(
    image: np.ndarray,
    mask: np.ndarray | None,
    *,
    params: Params = DEFAULT,
    bbox: tuple[float, float, float, float] | None = None,
    scale: float | None = None,
    angle_step: float | None = None,
) -> ChannelStack:
    """Everything needed to read rotated descriptors of one image at any point.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB or (H, W) uint8 ndarray
    mask : (H, W) bool ndarray or None
        The person's silhouette; None uses the whole image (or ``bbox``).
    params : Params
    bbox : (x, y, w, h), optional
        The person's box in original pixels, when there is no mask.
    scale : float, optional
        The person's scale in original pixels (default: sqrt of the mask's area).
    angle_step : float, optional
        Step of the rotation grid in radians; default ``params.match.refine.rotation_step_deg``.

    Returns
    -------
    ChannelStack
        Oriented channels at every orientation the grid needs (``phi + k * step``), each blurred at
        the levels of the radii, cropped to the person's box plus a margin at the normalised scale.
    """
    grey, mask = ch.check_image(image, mask)
    norm = ch.normalise(grey, mask, params.descriptor, params.sampling, bbox=bbox, scale=scale)
    if angle_step is None:
        angle_step = math.radians(params.match.refine.rotation_step_deg)
    return build_stack(norm, params, angle_step=angle_step)


def _channel_index(stack: ChannelStack, thetas: np.ndarray) -> np.ndarray:
    """(T, C) index into stack.angles of phi_c - theta_t; InputError if one is not held."""
    want = np.mod(stack.channel_angles[None, :] - thetas[:, None], stack.period)
    diff = np.abs(want[..., None] - stack.angles[None, None, :])
    diff = np.minimum(diff, stack.period - diff)
    idx = np.argmin(diff, axis=-1)
    if np.take_along_axis(diff, idx[..., None], -1).max(initial=0.0) > 1e-5:
        held = ", ".join(f"{math.degrees(a):g}" for a in stack.angles)
        raise InputError(
            f"thetas: {np.degrees(thetas).round(3).tolist()} degrees need channel orientations the "
            f"stack does not hold ({held} degrees); build it with prepare_rotations(angle_step=...)"
        )
    return idx


def rotated_descriptors(stack: ChannelStack, xy: np.ndarray, thetas: np.ndarray) -> np.ndarray:
    """Descriptors at points as if the image were rotated by each theta about each point.

    Parameters
    ----------
    stack : ChannelStack
        From :func:`prepare_rotations` (or the extraction's own, for theta = 0 only).
    xy : (N, 2) float ndarray
        Points in original image pixels.
    thetas : (T,) float ndarray
        Rotations in radians (``y = R(theta) x``, clockwise on screen for positive theta); each must
        be a multiple of the stack's angle step.

    Returns
    -------
    rotated : (T, N, D) float32 ndarray
        ``rotated[t]`` is what the descriptors would be in the image turned by ``thetas[t]``;
        ``thetas = [0]`` gives the ordinary descriptors. A transposed view of (N, T, D) memory.
    """
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise InputError(f"xy: expected shape (N, 2), got {xy.shape}")
    thetas = np.atleast_1d(np.asarray(thetas, dtype=np.float64))
    if thetas.ndim != 1:
        raise InputError(f"thetas: expected shape (T,), got {thetas.shape}")
    n_t, n_p = len(thetas), len(xy)
    n_c, n_o, n_r = len(stack.channel_angles), len(stack.orientations), len(stack.radii)
    cidx = _channel_index(stack, thetas)  # (T, C)
    # Split each theta into whole steps of the sampling directions (which only permute the
    # directions) and a remaining phase in [0, 2 pi / O): on a 15 degree grid with 12 directions
    # there are two phases, so every point is read at two turned patterns over the channels used,
    # and the T rotated descriptors are gathered from those reads.
    o_step = 2 * math.pi / n_o
    shift = np.floor(thetas / o_step + 1e-9)
    phase = thetas - shift * o_step
    key = np.round(phase / _ANGLE_TOL).astype(np.int64)
    _, first, pidx = np.unique(key, return_index=True, return_inverse=True)
    phases = phase[first]  # (P,)
    used = np.unique(cidx)  # held channels read, (U,)
    upos = np.searchsorted(used, cidx)  # (T, C) position in `used`
    n_ph, n_u = len(phases), len(used)
    local = stack.frame.to_local(xy)  # (N, 2)
    # The pattern turned by -phase: directions a_o - phase_p, at every radius.
    dirs = stack.orientations[None, :] - phases[:, None]  # (P, O)
    r = stack.radii[None, None, :]
    off_x = np.cos(dirs)[..., None] * r  # (P, O, R)
    off_y = np.sin(dirs)[..., None] * r
    # Level coordinates: level k's pixel j has its centre at factor_k * j + 0.5 crop pixels.
    # Split into a per-point and a per-(phase, direction) term so the big sums run in float32.
    inv = 1.0 / np.asarray(stack.factors, np.float64)
    h_k, w_k = stack.level_shapes[:, 0], stack.level_shapes[:, 1]
    px = (local[:, 0, None] * inv).astype(np.float32)  # (N, R)
    py = (local[:, 1, None] * inv).astype(np.float32)
    ox = ((off_x - 0.5) * inv).astype(np.float32)  # (P, O, R)
    oy = ((off_y - 0.5) * inv).astype(np.float32)
    lx = px[:, None, None, :] + ox[None]  # (N, P, O, R)
    ly = py[:, None, None, :] + oy[None]
    h_c, w_c = stack.frame.shape
    if not (np.all(local >= 0.0) and np.all(local[:, 0] <= w_c) and np.all(local[:, 1] <= h_c)):
        # The atlas's zero padding covers the pattern around points inside the crop; reads around
        # points outside it stop one pixel off their tile, which is zero padding too (the channels
        # are zero off the support, so that is their true value).
        np.clip(lx, -1.0, w_k.astype(np.float32), out=lx)
        np.clip(ly, -1.0, h_k.astype(np.float32), out=ly)
    # Tile origin of (radius k, used channel u), repeated over directions so the sums below run
    # over contiguous (O * R) rows: (U, O * R).
    org = stack.origins[:, used].transpose(1, 0, 2).astype(np.float32)  # (U, R, 2)
    org = np.broadcast_to(org[:, None], (n_u, n_o, n_r, 2))
    org_x = np.ascontiguousarray(org[..., 0]).reshape(1, 1, n_u, n_o * n_r)
    org_y = np.ascontiguousarray(org[..., 1]).reshape(1, 1, n_u, n_o * n_r)
    block = n_ph * n_u * n_o * n_r
    n = n_p * block
    rows = max(1, -(-n // _REMAP_ROW))
    mx = np.empty(rows * _REMAP_ROW, np.float32)
    my = np.empty(rows * _REMAP_ROW, np.float32)
    mx[n:] = -10.0  # padding of the last row reads nothing
    my[n:] = -10.0
    shape = (n_p, n_ph, n_u, n_o * n_r)
    # All reads of all radii, channels and phases in one remap: reads[n, p, u, o, k].
    np.add(lx.reshape(n_p, n_ph, 1, n_o * n_r), org_x, out=mx[:n].reshape(shape))
    np.add(ly.reshape(n_p, n_ph, 1, n_o * n_r), org_y, out=my[:n].reshape(shape))
    reads = cv2.remap(
        stack.atlas,
        mx.reshape(rows, _REMAP_ROW),
        my.reshape(rows, _REMAP_ROW),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    ).reshape(-1)[:n]
    # D_theta[c, o, k] = reads[phase of theta, channel phi_c - theta, o - shift, k].
    o_src = np.mod(np.arange(n_o)[None, :] - shift[:, None].astype(np.int64), n_o)  # (T, O)
    idx = (
        (pidx[:, None, None, None] * n_u + upos[:, :, None, None]) * n_o + o_src[:, None, :, None]
    ) * n_r + np.arange(n_r)[None, None, None, :]  # (T, C, O, R)
    out = np.take(reads.reshape(n_p, block), idx.reshape(-1), axis=1)  # (N, T * D)
    # A (T, N, D) view of point-major memory: gb_costs' batched product reads it without a copy.
    return out.reshape(n_p, n_t, n_c * n_o * n_r).transpose(1, 0, 2)


def descriptors(stack: ChannelStack, xy: np.ndarray) -> np.ndarray:
    """Unrotated descriptors, (N, 2) original pixels -> (N, D) float32, C-contiguous."""
    return np.ascontiguousarray(rotated_descriptors(stack, xy, np.zeros(1))[0])
