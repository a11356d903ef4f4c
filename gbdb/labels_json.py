"""The labels JSON format: one exemplar's joints and (optionally) edited part masks.

Documented field by field in ``docs/labels-format.md``. Example::

    {"format": "gbdb-labels", "version": 1, "template": "default14",
     "joints": [{"name": "head", "visibility": "visible", "x": 120.0, "y": 44.0},
                {"name": "left_knee", "visibility": "absent"}],
     "part_masks": {"torso": {"size": [320, 240], "counts": [...]}}}
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gbdb import rle
from gbdb.errors import InputError
from gbdb.joints import JointLabel, parse_joint

FORMAT = "gbdb-labels"
VERSION = 1


@dataclass(frozen=True)
class Labels:
    template: str | None
    joints: list[JointLabel]
    part_masks: dict[str, np.ndarray | None]

    def to_dict(self) -> dict:
        out: dict = {"format": FORMAT, "version": VERSION}
        if self.template:
            out["template"] = self.template
        out["joints"] = [j.to_dict() for j in self.joints]
        if self.part_masks:
            out["part_masks"] = {
                k: (rle.encode(v) if v is not None else None) for k, v in self.part_masks.items()
            }
        return out


def parse_labels(
    data: object, what: str = "labels", shape: tuple[int, int] | None = None
) -> Labels:
    """Parse the labels format from a decoded JSON value.

    Parameters
    ----------
    data : the decoded JSON document
    what : what to call the document in messages (its path)
    shape : (H, W) of the exemplar's image, when known: each part mask's declared size is
        checked against it before the mask is decoded. Without it only the pixel limit of
        :func:`gbdb.rle.decode` applies, and the store checks the sizes later.

    Raises
    ------
    InputError
        For anything malformed: not an object, another format or a newer version, a field of
        the wrong type, a joint or an RLE that does not parse, or a mask of another size.
    """
    if not isinstance(data, dict):
        raise InputError(f"{what}: expected a JSON object")
    if data.get("format", FORMAT) != FORMAT:
        raise InputError(f"{what}: format {data.get('format')!r} is not {FORMAT!r}")
    version = data.get("version", VERSION)
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise InputError(f"{what}: 'version' must be a whole number from 1, got {version!r}")
    if version > VERSION:
        raise InputError(f"{what}: version {version} is newer than this gbdb reads")
    template = data.get("template")
    if template is not None and (not isinstance(template, str) or not template):
        raise InputError(f"{what}: 'template' must be a template's name, got {template!r}")
    joints_raw = data.get("joints", [])
    if isinstance(joints_raw, dict):  # tolerate {name: {...}} as well as a list
        if not all(isinstance(v, dict) for v in joints_raw.values()):
            raise InputError(f"{what}: each joint in 'joints' must be an object")
        joints_raw = [{"name": k, **v} for k, v in joints_raw.items()]
    if not isinstance(joints_raw, list):
        raise InputError(f"{what}: 'joints' must be a list")
    try:
        joints = [parse_joint(j) for j in joints_raw]
    except InputError as exc:
        raise InputError(f"{what}: {exc}") from None
    masks: dict[str, np.ndarray | None] = {}
    raw_masks = data.get("part_masks")
    if raw_masks is None:
        raw_masks = {}
    if not isinstance(raw_masks, dict):
        raise InputError(f"{what}: 'part_masks' must be an object of part name to RLE")
    for part, r in raw_masks.items():
        masks[part] = (
            None if r is None else rle.decode(r, shape, what=f"{what}: part mask {part!r}")
        )
    return Labels(template, joints, masks)


def read_labels(path: str | Path, shape: tuple[int, int] | None = None) -> Labels:
    """Read a labels JSON file; see :func:`parse_labels` (``shape`` checks the masks' size)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such labels file")
    try:
        data = json.loads(p.read_text())
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:
        raise InputError(f"{p}: not valid JSON ({exc})") from None
    return parse_labels(data, str(p), shape)
