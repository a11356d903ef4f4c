"""The built-in demo: a small database of synthetic walkers, and a held-out walker matched to it.

The figures come from :mod:`gbdb.synth`, which knows every joint exactly, so the demo can say how
far each estimated joint is from the truth. The held-out walker is another person (height and limb
widths differ) at a phase of the walking cycle between those of the exemplars, on its own random
background; it is never in the database.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gbdb import draw, synth
from gbdb.errors import InputError
from gbdb.joints import JointLabel, joints_array
from gbdb.params import Params
from gbdb.pipeline import Matcher, MatchRun, add_exemplar, estimate_pose, part_masks, settings_for
from gbdb.pipeline.pictures import explain_picture, result_picture
from gbdb.skeleton import Skeleton, load_template
from gbdb.store.database import init_database
from gbdb.store.library import ExemplarInfo, Library

#: Exemplars in the demo database: with 24 the walking cycle is sampled every 15 degrees of phase,
#: close enough that the nearest exemplar differs from the held-out pose mostly by deformation.
DEFAULT_EXEMPLARS = 24


@dataclass
class DemoResult:
    """What the demo did.

    Attributes
    ----------
    db_path : Path
    exemplars : list of ExemplarInfo
    held_out : synth.Figure, the query with its true joints
    run : MatchRun
    errors : (J,) float, pixel distance of each estimated joint to the truth
    swapped_errors : (J,) float, the same with the estimate's left and right exchanged
    pictures : list of Path written
    seconds : dict of str to float, ``build`` and ``match``
    """

    db_path: Path
    exemplars: list[ExemplarInfo]
    held_out: synth.Figure
    run: MatchRun
    errors: np.ndarray
    swapped_errors: np.ndarray
    pictures: list[Path] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def skeleton(self) -> Skeleton:
        return self.run.skeleton


def figure_labels(fig: synth.Figure) -> list[JointLabel]:
    """A synthetic figure's exact joints as labels."""
    skel = load_template(fig.skeleton)
    return [
        JointLabel(n, "visible", float(x), float(y))
        for n, (x, y) in zip(skel.joints, fig.joints, strict=True)
    ]


def demo_figures(n: int, rng: int = 0) -> tuple[list[synth.Figure], synth.Figure]:
    """``n`` exemplar walkers and one held out between them.

    Parameters
    ----------
    n : exemplars (at least 2)
    rng : seed of the figures

    Returns
    -------
    exemplars : list of n Figure
    held_out : Figure, the walker at the middle phase of n + 1 evenly spaced ones
    """
    if n < 2:
        raise InputError(f"the demo needs at least 2 exemplars, got {n}")
    figures = synth.make_walkers(n + 1, rng=rng)
    held_out = figures.pop((n + 1) // 2)
    return figures, held_out


def build_demo_database(
    path: Path, n: int = DEFAULT_EXEMPLARS, rng: int = 0
) -> tuple[Library, list[synth.Figure], synth.Figure]:
    """A database at ``path`` with ``n`` synthetic walkers (two sequences).

    An existing demo database at ``path`` is reused: figures already in it are not added again.

    Returns
    -------
    library : Library
    exemplars : list of Figure, the ones in the database
    held_out : Figure, the one not in it
    """
    db = init_database(path)
    lib = Library(db)
    figures, held_out = demo_figures(n, rng)
    for k, fig in enumerate(figures):
        if lib.count() > k:
            continue
        add_exemplar(
            lib,
            synth_png(fig),
            mask=fig.mask,
            joints=figure_labels(fig),
            sequence=f"walker-{k % 2}",
            original_name=f"walker-{k:02d}.png",
            decoded=fig.image,
            template=fig.skeleton,
        )
    return lib, figures, held_out


def synth_png(fig: synth.Figure) -> bytes:
    from gbdb.imageio import encode_png

    return encode_png(fig.image)


def run_demo(
    path: Path,
    out_dir: Path,
    n: int = DEFAULT_EXEMPLARS,
    *,
    rng: int = 0,
    workers: int = 1,
    params: Params | None = None,
) -> DemoResult:
    """Build the demo database, match the held-out walker, score it and draw the pictures.

    Parameters
    ----------
    path : the database folder (created, or reused if it holds the demo already)
    out_dir : where ``result.png``, ``explain.png`` and ``exemplars.png`` go
    n : exemplars
    rng : seed of the figures
    workers : processes for the full matches (1: this process)
    params : settings; None for the demo's own (:func:`gbdb.pipeline.settings_for`)

    Returns
    -------
    DemoResult
    """
    params = settings_for("demo") if params is None else params
    t0 = time.perf_counter()
    lib, _, held = build_demo_database(path, n, rng)
    infos = [i for i in lib.list() if i.labelled]
    skel = lib.skeleton(infos[0].template)
    t1 = time.perf_counter()
    with Matcher(lib, params, workers=workers) as matcher:
        run = estimate_pose(
            matcher,
            held.image,
            [i.id for i in infos],
            skel,
            name="held-out walker (not in the database)",
            mask=held.mask,
        )
        t2 = time.perf_counter()
        out_dir.mkdir(parents=True, exist_ok=True)
        pictures = [out_dir / "result.png", out_dir / "explain.png", out_dir / "exemplars.png"]
        draw.save_png(pictures[0], result_picture(run))
        if run.best is not None:
            draw.save_png(pictures[1], explain_picture(run, matcher))
        else:
            pictures.remove(pictures[1])
    draw.save_png(pictures[-1], exemplar_sheet(lib, infos[:8], skel))
    truth = held.joints
    if run.best is None:
        errors = swapped = np.full(len(skel.joints), np.nan)
    else:
        joints = run.estimate.joints
        errors = np.linalg.norm(joints - truth, axis=1)
        swapped = np.linalg.norm(joints[skel.mirror_permutation()] - truth, axis=1)
    return DemoResult(
        db_path=path,
        exemplars=infos,
        held_out=held,
        run=run,
        errors=errors,
        swapped_errors=swapped,
        pictures=pictures,
        seconds={"build": t1 - t0, "match": t2 - t1},
    )


def exemplar_sheet(lib: Library, infos: list[ExemplarInfo], skel: Skeleton) -> np.ndarray:
    """Exemplars side by side with their part masks, joints and limbs (the two sides coloured).

    Returns
    -------
    (H, W * len(infos), 3) uint8
    """

    tiles = []
    for info in infos:
        img = lib.load_image(info)
        pic = draw.draw_parts(img, part_masks(lib, info), skel)
        xy, _ = joints_array(info.joints, skel)
        tiles.append(draw.draw_skeleton(pic, xy, skel, sides=True, scale=1))
    return np.concatenate(tiles, axis=1)
