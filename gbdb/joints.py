"""Labelled joints: one joint's label, their checks against a template and an image, and the
array form the vision code works on."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gbdb.errors import InputError
from gbdb.skeleton import Skeleton

VISIBILITIES = ("visible", "occluded", "absent")


@dataclass(frozen=True)
class JointLabel:
    """One labelled joint. ``x``, ``y`` are None exactly when the joint is absent."""

    name: str
    visibility: str
    x: float | None = None
    y: float | None = None

    def to_dict(self) -> dict:
        d = {"name": self.name, "visibility": self.visibility}
        if self.visibility != "absent":
            d["x"], d["y"] = self.x, self.y
        return d


def parse_joint(d: object) -> JointLabel:
    """A JointLabel from its dictionary form; InputError on anything malformed."""
    if not isinstance(d, dict) or "name" not in d:
        raise InputError(f"a joint must be an object with a name, got {d!r}")
    name = str(d["name"])
    vis = d.get("visibility", "visible")
    if vis not in VISIBILITIES:
        raise InputError(
            f"joint {name!r}: visibility {vis!r} is not one of {', '.join(VISIBILITIES)}"
        )
    if vis == "absent":
        return JointLabel(name, vis)
    try:
        x, y = float(d["x"]), float(d["y"])
    except (KeyError, TypeError, ValueError, OverflowError):
        raise InputError(f"joint {name!r}: {vis} joints need numeric x and y") from None
    return JointLabel(name, vis, x, y)


#: How far past the image's border (pixels) a joint may lie: a foot cut by the frame is often
#: clicked on the very edge, and PARSE labels two ankles 0.4 and 0.6 px below the image.
EDGE_TOLERANCE = 2.0


def validate_joints(
    joints: list[JointLabel], skeleton: Skeleton, size: tuple[int, int]
) -> list[JointLabel]:
    """Check names against the template and coordinates against the image.

    Parameters
    ----------
    size : (H, W) of the image; coordinates must lie in [0, W] x [0, H], give or take
        ``EDGE_TOLERANCE`` pixels (kept as given).

    Returns
    -------
    The joints in template order.
    """
    h, w = size
    seen: dict[str, JointLabel] = {}
    for j in joints:
        skeleton.joint_index(j.name)  # raises on an unknown name
        if j.name in seen:
            raise InputError(f"joint {j.name!r} is given twice")
        if j.visibility not in VISIBILITIES:
            raise InputError(f"joint {j.name!r}: unknown visibility {j.visibility!r}")
        if j.visibility != "absent":
            if j.x is None or j.y is None or not (math.isfinite(j.x) and math.isfinite(j.y)):
                raise InputError(f"joint {j.name!r}: needs finite x and y")
            tol = EDGE_TOLERANCE
            if not (-tol <= j.x <= w + tol and -tol <= j.y <= h + tol):
                raise InputError(
                    f"joint {j.name!r} at ({j.x:g}, {j.y:g}) is outside the {w} x {h} image"
                )
        seen[j.name] = j
    return [seen[n] for n in skeleton.joints if n in seen]


def joints_array(joints: list[JointLabel], skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """Joints as arrays in template order.

    Returns
    -------
    xy : (J, 2) float64, NaN where a joint is absent or unlabelled
    visibility : (J,) int8, 2 visible, 1 occluded, 0 absent, -1 unlabelled
    """
    xy = np.full((len(skeleton.joints), 2), np.nan)
    vis = np.full(len(skeleton.joints), -1, np.int8)
    code = {"visible": 2, "occluded": 1, "absent": 0}
    for j in joints:
        i = skeleton.joint_index(j.name)
        vis[i] = code[j.visibility]
        if j.visibility != "absent":
            xy[i] = (j.x, j.y)
    return xy, vis


def validate_part_masks(
    part_masks: dict[str, object] | None, skeleton: Skeleton, size: tuple[int, int]
) -> dict[str, np.ndarray | None]:
    """Check edited part masks against the template and the image.

    Parameters
    ----------
    part_masks : part name -> (H, W) mask, or None (to reset that part to its default)
    skeleton : the template whose parts they are
    size : (H, W) of the image

    Returns
    -------
    dict of part name -> (H, W) bool, or None where given as None

    Raises
    ------
    InputError
        An unknown part, or a mask of another size than the image.
    """
    h, w = size
    out: dict[str, np.ndarray | None] = {}
    for part, m in (part_masks or {}).items():
        skeleton.part(part)  # an unknown part raises
        if m is None:
            out[part] = None
            continue
        m = np.asarray(m)
        if m.shape != (h, w):
            raise InputError(
                f"part mask {part!r} of size {m.shape[1] if m.ndim > 1 else '?'} x "
                f"{m.shape[0] if m.ndim else '?'} does not match the image's {w} x {h}"
            )
        out[part] = m.astype(bool)
    return out
