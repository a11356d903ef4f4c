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

from gbdb.errors import InputError
from gbdb.formats import rle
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


def parse_labels(data: object, what: str = "labels") -> Labels:
    """Parse the labels format from a decoded JSON value (masks are not size-checked here)."""
    if not isinstance(data, dict):
        raise InputError(f"{what}: expected a JSON object")
    if data.get("format", FORMAT) != FORMAT:
        raise InputError(f"{what}: format {data.get('format')!r} is not {FORMAT!r}")
    if int(data.get("version", VERSION)) > VERSION:
        raise InputError(f"{what}: version {data['version']} is newer than this gbdb reads")
    joints_raw = data.get("joints", [])
    if isinstance(joints_raw, dict):  # tolerate {name: {...}} as well as a list
        joints_raw = [{"name": k, **v} for k, v in joints_raw.items()]
    if not isinstance(joints_raw, list):
        raise InputError(f"{what}: 'joints' must be a list")
    joints = [parse_joint(j) for j in joints_raw]
    masks: dict[str, np.ndarray | None] = {}
    raw_masks = data.get("part_masks") or {}
    if not isinstance(raw_masks, dict):
        raise InputError(f"{what}: 'part_masks' must be an object of part name to RLE")
    for part, r in raw_masks.items():
        masks[str(part)] = None if r is None else rle.decode(r)
    return Labels(data.get("template"), joints, masks)


def read_labels(path: str | Path) -> Labels:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such labels file")
    try:
        data = json.loads(p.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: not valid JSON ({exc})") from None
    return parse_labels(data, str(p))
