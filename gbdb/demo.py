"""The built-in demo: a small database of synthetic walkers, shown as pictures.

The matcher turns this into a full demo (match a held-out figure, per-joint error); until then
it builds the database and draws its exemplars.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gbdb import draw, synth
from gbdb.formats.labels import JointLabel, joints_array
from gbdb.skeleton import load_template
from gbdb.store.database import init_database
from gbdb.store.library import ExemplarInfo, Library


@dataclass
class DemoResult:
    db_path: Path
    exemplars: list[ExemplarInfo]
    pictures: list[Path] = field(default_factory=list)


def figure_joints(fig: synth.Figure) -> list[JointLabel]:
    skel = load_template(fig.skeleton)
    return [
        JointLabel(n, "visible", float(x), float(y))
        for n, (x, y) in zip(skel.joints, fig.joints, strict=True)
    ]


def build_demo_database(
    path: Path, n: int = 12, rng: int = 0
) -> tuple[Library, list[synth.Figure]]:
    """A database at ``path`` with ``n`` synthetic walkers (two sequences)."""
    db = init_database(path)
    lib = Library(db)
    figures = synth.make_walkers(n, rng=rng)
    for k, fig in enumerate(figures):
        if lib.count() > k:
            continue
        lib.add_exemplar(
            synth_png(fig),
            mask=fig.mask,
            joints=figure_joints(fig),
            sequence=f"walker-{k % 2}",
            original_name=f"walker-{k:02d}.png",
            decoded=fig.image,
        )
    return lib, figures


def synth_png(fig: synth.Figure) -> bytes:
    from gbdb.imageio import encode_png

    return encode_png(fig.image)


def run_demo(path: Path, out_dir: Path, n: int = 12) -> DemoResult:
    lib, _ = build_demo_database(path, n)
    out_dir.mkdir(parents=True, exist_ok=True)
    result = DemoResult(db_path=path, exemplars=lib.list())
    tiles = []
    for info in result.exemplars[:6]:
        skel = lib.skeleton(info.template)
        img = lib.load_image(info)
        pic = draw.draw_parts(img, lib.part_masks(info), skel)
        xy, _ = joints_array(info.joints, skel)
        tiles.append(draw.draw_skeleton(pic, xy, skel, sides=True, scale=1))
    if tiles:
        sheet = np.concatenate(tiles, axis=1)
        p = out_dir / "exemplars.png"
        draw.save_png(p, sheet)
        result.pictures.append(p)
    return result
