"""Small helpers the tests import (kept out of conftest so they can be imported by name)."""

from __future__ import annotations

from gbdb.formats.labels import JointLabel
from gbdb.skeleton import load_template


def figure_joints(fig) -> list[JointLabel]:
    skel = load_template(fig.skeleton)
    return [
        JointLabel(n, "visible", float(x), float(y))
        for n, (x, y) in zip(skel.joints, fig.joints, strict=True)
    ]
