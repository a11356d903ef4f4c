"""Synthetic articulated figures with exact joints, silhouettes and part masks.

A figure is drawn on the ``default14`` template as filled shapes: a torso polygon, a head disc on
a short neck, and tapered capsules for the upper and lower limbs (hands and feet belong to the
lower limbs). Poses come from a side-view walking cycle (:func:`walking_pose`) or from arbitrary
plausible joint angles (:func:`random_pose`). The body is textured (stripes and noise) and set on
a plain or cluttered background, so descriptor and matcher tests see something like a photograph
while their ground truth stays exact.

Geometry follows the library's conventions: points are ``(x, y)`` pixels with the origin at the
top-left corner of the top-left pixel (OpenCV puts pixel centres on integers, so drawing shifts by
half a pixel), and angles are radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import cv2
import numpy as np

from gbdb.errors import InputError
from gbdb.skeleton import load_template

SKELETON = "default14"

# Body proportions as fractions of the person's height (sole to crown), after the usual
# eight-head canon; they only need to read as a person, not to match anthropometric tables.
_TORSO = 0.30  # hip centre to neck base
_NECK = 0.085  # neck base to head centre
_HEAD_RADIUS = 0.062
_SHOULDER_DROP = 0.025  # shoulders sit a little below the neck base
_SHOULDER_HALF = 0.11  # half shoulder width in a frontal view
_HIP_HALF = 0.06
_UPPER_ARM = 0.17
_LOWER_ARM = 0.15
_THIGH = 0.245
_SHIN = 0.245
_FOOT = 0.10
_HAND_RADIUS = 0.026
# Limb widths (full widths, proximal then distal end).
_WIDTHS = {
    "upper_arm": (0.055, 0.045),
    "lower_arm": (0.043, 0.034),
    "thigh": (0.085, 0.062),
    "shin": (0.060, 0.045),
}
_NECK_WIDTH = 0.045
_FOOT_WIDTH = 0.035
# Torso half-widths at the shoulders and hips, in profile and frontal views.
_CHEST_PROFILE, _CHEST_FRONT = 0.065, 0.12
_WAIST_PROFILE, _WAIST_FRONT = 0.058, 0.09

# OpenCV's fixed-point drawing: coordinates carry _SHIFT fractional bits.
_SHIFT = 4
_ONE = 1 << _SHIFT


@dataclass(frozen=True)
class Pose:
    """Joint angles of a figure, in radians.

    Angles use a *forward-positive* convention: a positive angle swings a limb towards the
    direction the figure faces (``facing``), so the same pose faces left or right. The torso
    angle is the lean of the hip-to-neck axis from the image vertical; every other angle is
    relative to the limb's parent (upper limbs to the torso axis, lower limbs to their upper
    limb, the head to the torso). With all angles zero the figure stands upright with arms and
    legs hanging straight down.

    Attributes
    ----------
    torso : float
        Forward lean of the torso from vertical.
    head : float
        Nod of the neck relative to the torso (positive: head forward).
    left_upper_arm, right_upper_arm : float
        Shoulder angles; positive swings the arm forward (pi raises it overhead).
    left_lower_arm, right_lower_arm : float
        Elbow angles relative to the upper arm; elbows bend forward (positive).
    left_thigh, right_thigh : float
        Hip angles; positive swings the leg forward.
    left_shin, right_shin : float
        Knee angles relative to the thigh; knees bend backward (negative).
    facing : int
        +1 faces image right (+x), -1 faces image left.
    view : float
        0 is a profile view (shoulders and hips coincide), 1 a frontal one (shoulders and hips
        spread across the image, the person's left on the image's right).
    """

    torso: float = 0.0
    head: float = 0.0
    left_upper_arm: float = 0.0
    left_lower_arm: float = 0.0
    right_upper_arm: float = 0.0
    right_lower_arm: float = 0.0
    left_thigh: float = 0.0
    left_shin: float = 0.0
    right_thigh: float = 0.0
    right_shin: float = 0.0
    facing: int = 1
    view: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value):
                raise InputError(f"Pose.{f.name} must be finite, got {value!r}")
        if self.facing not in (1, -1):
            raise InputError(f"Pose.facing must be +1 or -1, got {self.facing!r}")
        if not 0.0 <= self.view <= 1.0:
            raise InputError(f"Pose.view must lie in [0, 1], got {self.view!r}")


def walking_pose(
    phase: float,
    *,
    arm_swing: float = 0.45,
    stride: float = 0.42,
    knee_flex: float = 0.85,
    elbow_bend: float = 0.35,
    lean: float = 0.06,
    facing: int = 1,
    view: float = 0.0,
) -> Pose:
    """A pose from a side-view walking cycle.

    The left leg's hip angle follows ``stride * sin(2 pi phase)``, the right leg runs half a
    cycle behind, and each arm swings against its own leg. The knee flexes most early in swing
    (as the thigh comes forward) with a smaller flexion in mid stance, the rough shape of
    clinical gait curves.

    Parameters
    ----------
    phase : float
        Position in the cycle; only ``phase mod 1`` matters, so the cycle is periodic.
    arm_swing : float
        Amplitude of the shoulder swing (radians).
    stride : float
        Amplitude of the hip swing (radians).
    knee_flex : float
        Peak knee flexion in swing (radians).
    elbow_bend : float
        Mean elbow bend (radians); the elbow bends a little more as the arm swings forward.
    lean : float
        Forward lean of the torso (radians).
    facing : {1, -1}
        Direction of walking in the image.
    view : float in [0, 1]
        0 for a profile, see :class:`Pose`.

    Returns
    -------
    Pose
    """
    phase = float(phase) % 1.0

    def leg(psi: float) -> tuple[float, float, float, float]:
        w = 2.0 * math.pi * psi
        hip = stride * math.sin(w)
        # Swing flexion peaks as the hip moves forward (cos w > 0), a little before full
        # forward reach; a small stance flexion follows heel strike.
        swing = ((1.0 + math.cos(w + 0.3)) / 2.0) ** 2
        stance = ((1.0 + math.cos(w - 2.0 * math.pi * 0.6)) / 2.0) ** 4
        knee = 0.06 + knee_flex * swing + 0.2 * knee_flex * stance
        shoulder = -arm_swing * math.sin(w)
        elbow = elbow_bend * (1.0 + 0.6 * max(0.0, -math.sin(w)))
        return hip, -knee, shoulder, elbow

    lh, lk, ls, le = leg(phase)
    rh, rk, rs, re = leg(phase + 0.5)
    # Angles of upper limbs are stored relative to the torso axis, which hangs backward by
    # `lean`; adding it back makes the absolute limb angles what the cycle describes.
    return Pose(
        torso=lean,
        head=-0.5 * lean,
        left_upper_arm=ls + lean,
        left_lower_arm=le,
        right_upper_arm=rs + lean,
        right_lower_arm=re,
        left_thigh=lh + lean,
        left_shin=lk,
        right_thigh=rh + lean,
        right_shin=rk,
        facing=facing,
        view=view,
    )


def random_pose(rng: np.random.Generator | int | None = None) -> Pose:
    """Arbitrary plausible joint angles: within human ranges, not necessarily balanced.

    Parameters
    ----------
    rng : numpy Generator, int or None

    Returns
    -------
    Pose
    """
    rng = np.random.default_rng(rng)
    u = rng.uniform
    return Pose(
        torso=float(u(-0.3, 0.3)),
        head=float(u(-0.35, 0.35)),
        left_upper_arm=float(u(-1.0, 2.9)),
        left_lower_arm=float(u(0.0, 2.2)),
        right_upper_arm=float(u(-1.0, 2.9)),
        right_lower_arm=float(u(0.0, 2.2)),
        left_thigh=float(u(-0.5, 1.4)),
        left_shin=float(u(-1.8, 0.0)),
        right_thigh=float(u(-0.5, 1.4)),
        right_shin=float(u(-1.8, 0.0)),
        facing=int(rng.choice([-1, 1])),
        view=float(u(0.0, 1.0)),
    )


@dataclass(frozen=True)
class Figure:
    """A rendered synthetic person with its exact ground truth.

    Attributes
    ----------
    image : (H, W, 3) uint8 ndarray
        RGB picture.
    mask : (H, W) bool ndarray
        Silhouette: the union of ``part_masks``.
    joints : (14, 2) float64 ndarray
        Joint positions ``(x, y)`` in ``default14`` order; the head joint is the head's centre.
    part_masks : dict of str to (H, W) bool ndarray
        One mask per template part (the head belongs to ``torso``, hands and feet to the lower
        limbs); each is the whole part, including what other parts hide, so masks overlap.
    skeleton : str
        Template name, ``"default14"``.
    bbox : tuple of float
        ``(x, y, w, h)`` of the silhouette in pixel-corner coordinates.
    pose : Pose
        The pose drawn.
    """

    image: np.ndarray
    mask: np.ndarray
    joints: np.ndarray
    part_masks: dict[str, np.ndarray]
    skeleton: str
    bbox: tuple[float, float, float, float]
    pose: Pose | None = None


def _down(angle: float) -> np.ndarray:
    """Unit vector at ``angle`` from the image's downward vertical, positive towards +x."""
    return np.array([math.sin(angle), math.cos(angle)])


def figure_joints(
    pose: Pose, *, height: float = 200.0, center: tuple[float, float] = (0.0, 0.0)
) -> np.ndarray:
    """Joint positions of a pose, without drawing.

    Parameters
    ----------
    pose : Pose
    height : float
        Person height in pixels.
    center : (x, y)
        Position of the hip centre.

    Returns
    -------
    joints : (14, 2) float64 ndarray
        ``default14`` order.
    """
    f = pose.facing
    hip_c = np.asarray(center, dtype=float)
    # Image angles: the forward-positive convention times the facing direction.
    torso_down = -f * pose.torso  # direction from neck to hip
    neck = hip_c - height * _TORSO * _down(torso_down)
    head = neck - height * _NECK * _down(torso_down + f * pose.head)
    across = np.array([math.cos(torso_down), -math.sin(torso_down)])  # image right, rotated
    shoulder_c = neck + height * _SHOULDER_DROP * _down(torso_down)
    spread = pose.view * height
    # The person's left appears on the image's right in a frontal view, whichever way they face.
    ls = shoulder_c + spread * _SHOULDER_HALF * across
    rs = shoulder_c - spread * _SHOULDER_HALF * across
    lh = hip_c + spread * _HIP_HALF * across
    rh = hip_c - spread * _HIP_HALF * across

    def limb(start: np.ndarray, parent: float, rel1: float, rel2: float, l1: float, l2: float):
        a1 = parent + f * rel1
        mid = start + height * l1 * _down(a1)
        a2 = a1 + f * rel2
        end = mid + height * l2 * _down(a2)
        return mid, end

    le, lw = limb(ls, torso_down, pose.left_upper_arm, pose.left_lower_arm, _UPPER_ARM, _LOWER_ARM)
    re, rw = limb(
        rs, torso_down, pose.right_upper_arm, pose.right_lower_arm, _UPPER_ARM, _LOWER_ARM
    )
    lk, la = limb(lh, torso_down, pose.left_thigh, pose.left_shin, _THIGH, _SHIN)
    rk, ra = limb(rh, torso_down, pose.right_thigh, pose.right_shin, _THIGH, _SHIN)
    return np.array([head, neck, ls, le, lw, rs, re, rw, lh, lk, la, rh, rk, ra], dtype=np.float64)


# -- drawing -------------------------------------------------------------------------------------
def _fixed(xy: np.ndarray) -> np.ndarray:
    """Library (x, y) to OpenCV fixed point: pixel centres sit on integers there."""
    return np.round((np.asarray(xy, dtype=float) - 0.5) * _ONE).astype(np.int32)


def _fill_polygon(mask: np.ndarray, xy: np.ndarray) -> None:
    cv2.fillPoly(mask, [_fixed(xy).reshape(-1, 1, 2)], 1, lineType=cv2.LINE_8, shift=_SHIFT)


def _fill_disc(mask: np.ndarray, centre: np.ndarray, radius: float) -> None:
    c = _fixed(centre)
    r = max(1, int(round(radius * _ONE)))
    cv2.circle(mask, (int(c[0]), int(c[1])), r, 1, thickness=-1, lineType=cv2.LINE_8, shift=_SHIFT)


def _fill_capsule(mask: np.ndarray, a: np.ndarray, b: np.ndarray, wa: float, wb: float) -> None:
    """A tapered capsule from ``a`` (full width ``wa``) to ``b`` (full width ``wb``)."""
    d = b - a
    n = float(np.hypot(*d))
    normal = np.array([-d[1], d[0]]) / n if n > 1e-9 else np.array([1.0, 0.0])
    quad = np.array(
        [a + normal * wa / 2, b + normal * wb / 2, b - normal * wb / 2, a - normal * wa / 2]
    )
    _fill_polygon(mask, quad)
    _fill_disc(mask, a, wa / 2)
    _fill_disc(mask, b, wb / 2)


def _part_shapes(
    joints: np.ndarray, pose: Pose, shape: tuple[int, int], height: float, width_scale: float
) -> dict[str, np.ndarray]:
    """One uint8 mask per template part, each the whole part regardless of occlusion."""
    j = {name: joints[i] for i, name in enumerate(load_template(SKELETON).joints)}
    w = height * width_scale
    masks: dict[str, np.ndarray] = {}

    def new() -> np.ndarray:
        return np.zeros(shape, dtype=np.uint8)

    # Torso: a quadrilateral from the shoulder line to the hip line, with the neck and head.
    torso = new()
    neck, hip_c = j["neck"], (j["left_hip"] + j["right_hip"]) / 2
    axis = hip_c - neck
    axis /= max(float(np.hypot(*axis)), 1e-9)
    across = np.array([-axis[1], axis[0]])
    chest = (_CHEST_PROFILE + pose.view * (_CHEST_FRONT - _CHEST_PROFILE)) * w
    waist = (_WAIST_PROFILE + pose.view * (_WAIST_FRONT - _WAIST_PROFILE)) * w
    top = (j["left_shoulder"] + j["right_shoulder"]) / 2
    polygon = np.array(
        [
            top + across * chest,
            hip_c + across * waist,
            hip_c + axis * 0.03 * height + across * waist * 0.8,
            hip_c + axis * 0.03 * height - across * waist * 0.8,
            hip_c - across * waist,
            top - across * chest,
            top - axis * 0.02 * height,
        ]
    )
    _fill_polygon(torso, polygon)
    _fill_disc(torso, top + across * chest * 0.7, chest * 0.3)
    _fill_disc(torso, top - across * chest * 0.7, chest * 0.3)
    _fill_capsule(torso, neck, j["head"], _NECK_WIDTH * w, _NECK_WIDTH * w)
    # The head is a little taller than wide.
    c = _fixed(j["head"])
    r = _HEAD_RADIUS * height
    cv2.ellipse(
        torso,
        (int(c[0]), int(c[1])),
        (int(round(r * 0.88 * _ONE)), int(round(r * 1.05 * _ONE))),
        0.0,
        0.0,
        360.0,
        1,
        thickness=-1,
        lineType=cv2.LINE_8,
        shift=_SHIFT,
    )
    masks["torso"] = torso

    foot_len = _FOOT * height * (1.0 - 0.7 * pose.view)
    for side in ("left", "right"):
        ua, la = new(), new()
        s, e, wr = j[f"{side}_shoulder"], j[f"{side}_elbow"], j[f"{side}_wrist"]
        _fill_capsule(ua, s, e, _WIDTHS["upper_arm"][0] * w, _WIDTHS["upper_arm"][1] * w)
        _fill_capsule(la, e, wr, _WIDTHS["lower_arm"][0] * w, _WIDTHS["lower_arm"][1] * w)
        hand = wr + (wr - e) / max(float(np.hypot(*(wr - e))), 1e-9) * _HAND_RADIUS * height
        _fill_disc(la, hand, _HAND_RADIUS * w)
        masks[f"{side}_upper_arm"], masks[f"{side}_lower_arm"] = ua, la

        th, sh = new(), new()
        h, k, a = j[f"{side}_hip"], j[f"{side}_knee"], j[f"{side}_ankle"]
        _fill_capsule(th, h, k, _WIDTHS["thigh"][0] * w, _WIDTHS["thigh"][1] * w)
        _fill_capsule(sh, k, a, _WIDTHS["shin"][0] * w, _WIDTHS["shin"][1] * w)
        # The foot points forward, square to the shin, from a short heel behind the ankle.
        down = (a - k) / max(float(np.hypot(*(a - k))), 1e-9)
        forward = pose.facing * np.array([down[1], -down[0]])
        base = a + down * 0.02 * height
        _fill_capsule(
            sh,
            base - forward * 0.02 * height,
            base + forward * foot_len,
            _FOOT_WIDTH * w,
            0.8 * _FOOT_WIDTH * w,
        )
        masks[f"{side}_thigh"], masks[f"{side}_shin"] = th, sh
    template = load_template(SKELETON)
    return {name: masks[name] for name in template.part_names}


def _texture(
    rng: np.random.Generator, shape: tuple[int, int], colour: np.ndarray, scale: float
) -> np.ndarray:
    """A colour with stripes at a random angle and pixel noise, (H, W, 3) float."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    angle = rng.uniform(0, math.pi)
    period = rng.uniform(0.03, 0.08) * scale
    amplitude = rng.uniform(10.0, 30.0)
    stripes = amplitude * np.sin(
        2 * math.pi * (xx * math.cos(angle) + yy * math.sin(angle)) / period
    )
    noise = rng.normal(0.0, 6.0, size=(h, w, 3))
    return colour[None, None, :] + stripes[..., None] + noise


def _background(
    rng: np.random.Generator, shape: tuple[int, int], kind: str, scale: float
) -> np.ndarray:
    h, w = shape
    if kind == "plain":
        grey = rng.uniform(175.0, 225.0)
        tint = rng.uniform(-10.0, 10.0, size=3)
        return np.broadcast_to(grey + tint, (h, w, 3)).astype(float).copy()
    if kind != "clutter":
        raise InputError(f"background must be 'clutter' or 'plain', got {kind!r}")
    img = np.empty((h, w, 3), dtype=np.uint8)
    img[:] = rng.integers(60, 200, size=3).astype(np.uint8)
    n_shapes = int(rng.integers(25, 45))
    for _ in range(n_shapes):
        colour = tuple(int(c) for c in rng.integers(0, 256, size=3))
        kind_i = int(rng.integers(0, 3))
        cx, cy = int(rng.integers(0, w)), int(rng.integers(0, h))
        size = max(2, int(rng.uniform(0.03, 0.25) * scale))
        if kind_i == 0:
            x2, y2 = (
                cx + int(rng.integers(-size, size + 1)),
                cy + int(rng.integers(-size, size + 1)),
            )
            cv2.rectangle(img, (cx, cy), (x2, y2), colour, thickness=-1)
        elif kind_i == 1:
            axes = (size, max(1, int(size * rng.uniform(0.2, 1.0))))
            cv2.ellipse(img, (cx, cy), axes, float(rng.uniform(0, 180)), 0, 360, colour, -1)
        else:
            x2, y2 = (
                cx + int(rng.integers(-3 * size, 3 * size + 1)),
                cy + int(rng.integers(-size, size + 1)),
            )
            cv2.line(img, (cx, cy), (x2, y2), colour, thickness=int(rng.integers(1, 5)))
    out = cv2.GaussianBlur(img, (0, 0), 1.0).astype(float)
    return out + rng.normal(0.0, 5.0, size=(h, w, 3))


def _invert_luminance(rgb: np.ndarray) -> np.ndarray:
    """Swap light and dark while keeping the colour's hue (luma flipped in YCrCb)."""
    ycc = cv2.cvtColor(rgb, cv2.COLOR_RGB2YCrCb)
    ycc[..., 0] = 255 - ycc[..., 0]
    return cv2.cvtColor(ycc, cv2.COLOR_YCrCb2RGB)


def render_figure(
    pose: Pose | None = None,
    *,
    image_size: tuple[int, int] = (320, 240),
    height: float = 200.0,
    center: tuple[float, float] | None = None,
    limb_width_scale: float = 1.0,
    background: str = "clutter",
    body_colour: tuple[int, int, int] | None = None,
    invert: bool = False,
    rng: np.random.Generator | int | None = None,
) -> Figure:
    """Draw a textured figure on a background, with its exact joints and masks.

    Parameters
    ----------
    pose : Pose, optional
        Defaults to the walking pose at phase 0.
    image_size : (H, W)
        Image height and width in pixels.
    height : float
        Person height (sole to crown, standing) in pixels.
    center : (x, y), optional
        Position of the hip centre; defaults to the image centre.
    limb_width_scale : float
        Multiplies every limb and torso width (thin or stout people).
    background : {"clutter", "plain"}
        Random shapes with noise, or one flat colour.
    body_colour : (r, g, b), optional
        One colour for the whole body; by default shirt, trousers and skin are drawn from ``rng``.
    invert : bool
        Flip the figure's luminance (dark clothes become light); the background is unchanged, and
        every other random choice is the same as with ``invert=False``.
    rng : numpy Generator, int or None

    Returns
    -------
    Figure

    Raises
    ------
    InputError
        On non-positive sizes, an unknown background, or a figure entirely outside the image.
    """
    rng = np.random.default_rng(rng)
    if pose is None:
        pose = walking_pose(0.0)
    if len(image_size) != 2 or min(image_size) <= 0:
        raise InputError(f"image_size must be (H, W) with positive sides, got {image_size!r}")
    if not (height > 0 and math.isfinite(height)):
        raise InputError(f"height must be a positive number of pixels, got {height!r}")
    if not (limb_width_scale > 0 and math.isfinite(limb_width_scale)):
        raise InputError(f"limb_width_scale must be positive, got {limb_width_scale!r}")
    h_img, w_img = int(image_size[0]), int(image_size[1])
    shape = (h_img, w_img)
    if center is None:
        center = (w_img / 2.0, h_img / 2.0)

    joints = figure_joints(pose, height=height, center=center)
    shapes = _part_shapes(joints, pose, shape, height, limb_width_scale)
    part_masks = {name: m.astype(bool) for name, m in shapes.items()}
    mask = np.zeros(shape, dtype=bool)
    for m in part_masks.values():
        mask |= m
    if not mask.any():
        raise InputError("the figure falls entirely outside the image; check center and height")

    # Random choices in a fixed order, independent of `invert`.
    bg = _background(rng, shape, background, height)
    if body_colour is None:
        shirt = rng.uniform(20.0, 150.0, size=3)
        trousers = rng.uniform(20.0, 120.0, size=3)
        skin = np.array([190.0, 140.0, 110.0]) * rng.uniform(0.5, 1.0)
    else:
        shirt = trousers = skin = np.asarray(body_colour, dtype=float).reshape(3)
    shirt_tex = _texture(rng, shape, shirt, height)
    trousers_tex = _texture(rng, shape, trousers, height)
    skin_tex = skin[None, None, :] + rng.normal(0.0, 4.0, size=(h_img, w_img, 3))

    # Depth order: in profile the side away from the camera is behind the torso and darker.
    # Facing right the camera sees the left side, facing left the right side.
    near, far = ("left", "right") if pose.facing == 1 else ("right", "left")
    layers = [
        (f"{far}_upper_arm", shirt_tex, 0.75),
        (f"{far}_lower_arm", shirt_tex, 0.75),
        (f"{far}_thigh", trousers_tex, 0.8),
        (f"{far}_shin", trousers_tex, 0.8),
        ("torso", shirt_tex, 1.0),
        (f"{near}_thigh", trousers_tex, 1.0),
        (f"{near}_shin", trousers_tex, 1.0),
        (f"{near}_upper_arm", shirt_tex, 1.0),
        (f"{near}_lower_arm", shirt_tex, 1.0),
    ]
    figure = np.zeros((h_img, w_img, 3), dtype=float)
    for name, tex, shade in layers:
        m = part_masks[name]
        figure[m] = tex[m] * shade
    # Skin shows at the head and hands: the head disc above the neck base, hands past the wrist.
    skin_mask = _skin(joints, shape, height, limb_width_scale) & mask
    figure[skin_mask] = skin_tex[skin_mask]
    figure_u8 = np.clip(np.round(figure), 0, 255).astype(np.uint8)
    if invert:
        figure_u8 = _invert_luminance(figure_u8)
    image = np.clip(np.round(bg), 0, 255).astype(np.uint8)
    image[mask] = figure_u8[mask]

    ys, xs = np.nonzero(mask)
    bbox = (
        float(xs.min()),
        float(ys.min()),
        float(xs.max() + 1 - xs.min()),
        float(ys.max() + 1 - ys.min()),
    )
    return Figure(
        image=image,
        mask=mask,
        joints=joints,
        part_masks=part_masks,
        skeleton=SKELETON,
        bbox=bbox,
        pose=pose,
    )


def _skin(joints: np.ndarray, shape: tuple[int, int], height: float, ws: float) -> np.ndarray:
    m = np.zeros(shape, dtype=np.uint8)
    _fill_disc(m, joints[0], _HEAD_RADIUS * height * 1.06)
    for elbow, wrist in ((3, 4), (6, 7)):
        d = joints[wrist] - joints[elbow]
        hand = joints[wrist] + d / max(float(np.hypot(*d)), 1e-9) * _HAND_RADIUS * height
        _fill_disc(m, hand, _HAND_RADIUS * height * ws)
    return m.astype(bool)


def make_walkers(
    n: int, *, rng: np.random.Generator | int | None = None, facing: int = 1, **render_kwargs
) -> list[Figure]:
    """Figures at phases spread over the walking cycle, each a slightly different person.

    Parameters
    ----------
    n : int
        Number of figures.
    rng : numpy Generator, int or None
    facing : {1, -1}
        Walking direction.
    **render_kwargs
        Passed to :func:`render_figure` (not ``pose`` or ``rng``). ``height`` and
        ``limb_width_scale`` are varied by up to 8 % and 15 % around the given (or default)
        values.

    Returns
    -------
    list of Figure
        Phases ``(k + u) / n`` for a random offset ``u``.
    """
    if n < 0:
        raise InputError(f"n must be non-negative, got {n!r}")
    for bad in ("pose", "rng"):
        if bad in render_kwargs:
            raise InputError(f"make_walkers chooses {bad!r} itself; do not pass it")
    rng = np.random.default_rng(rng)
    height = float(render_kwargs.pop("height", 200.0))
    width = float(render_kwargs.pop("limb_width_scale", 1.0))
    offset = rng.uniform()
    out = []
    for k, child in enumerate(rng.spawn(n)):
        pose = walking_pose(
            (k + offset) / max(n, 1),
            arm_swing=float(child.uniform(0.35, 0.55)),
            stride=float(child.uniform(0.35, 0.48)),
            facing=facing,
        )
        out.append(
            render_figure(
                pose,
                height=height * float(child.uniform(0.92, 1.08)),
                limb_width_scale=width * float(child.uniform(0.85, 1.15)),
                rng=child,
                **render_kwargs,
            )
        )
    return out
