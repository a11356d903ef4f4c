"""``gbdb demo``: the built-in demonstration on synthetic figures."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Annotated

import typer
from gbdb.cli.common import DEFAULT_WORKERS, RefineOption, WorkersOption, add_command


def register(app: typer.Typer) -> None:
    add_command(app, "demo", demo)


def demo(
    db: Annotated[
        Path | None,
        typer.Option(
            "--db", metavar="DIR", help="Folder for the demo database (default: a temporary one)."
        ),
    ] = None,
    out: Annotated[Path, typer.Option(metavar="DIR", help="Folder for the pictures.")] = Path(
        "demo-out"
    ),
    exemplars: Annotated[
        int, typer.Option("--exemplars", metavar="N", help="Synthetic walkers in the database.")
    ] = 24,
    seed: Annotated[int, typer.Option(metavar="N", help="Seed of the synthetic figures.")] = 0,
    workers: WorkersOption = DEFAULT_WORKERS,
    as_json: Annotated[bool, typer.Option("--json", help="Print the match result JSON.")] = False,
    refine: RefineOption = None,
) -> None:
    """Build a small database of synthetic walkers, match a held-out walker, show the result.

    The synthetic figures come with exact joints, so the demo prints how far each estimated
    joint is from the truth, and writes result.png (the estimated skeleton on the held-out
    walker) and explain.png (exemplar and query with the matched points).

    \b
    Example: gbdb demo --out demo-out
    """
    from gbdb.cli.common import match_settings

    from gbdb.demo import run_demo
    from gbdb.formats.match_document import match_document

    if exemplars < 2:
        raise typer.BadParameter("the demo needs at least 2 exemplars", param_hint="--exemplars")
    if workers < 1:
        raise typer.BadParameter("must be at least 1", param_hint="--workers")
    with tempfile.TemporaryDirectory(prefix="gbdb-demo-") as tmp:
        path = db or Path(tmp) / "db"
        result = run_demo(
            path,
            out,
            exemplars,
            rng=seed,
            workers=workers,
            params=match_settings("demo", refine=refine),
        )
    doc = match_document(result.run, top_n=3)
    if as_json:
        typer.echo(json.dumps(doc, indent=2))
        return
    typer.echo(format_demo(result, doc))
    typer.echo("")
    where = f"{path}" if db is not None else "a temporary folder (removed; keep one with --db)"
    typer.echo(f"Database: {where}")
    captions = {
        "result.png": "the estimated joints (red) and limbs (green) on the held-out walker",
        "explain.png": "exemplar and query side by side, matched points joined",
        "exemplars.png": "some exemplars with their labelled parts and joints",
    }
    for p in result.pictures:
        typer.echo(f"Wrote {p}: {captions.get(p.name, '')}")
    typer.echo("Next: gbdb match YOUR-IMAGE.png --mask YOUR-MASK.png --db YOUR-DATABASE")


def format_demo(result, doc: dict) -> str:
    """The demo's report for a new user: what was built, what matched, how far off each joint
    is. ``result`` is :class:`gbdb.demo.DemoResult`, ``doc`` its match document."""
    import numpy as np

    skel = result.skeleton
    lines = [
        f"Built a database of {len(result.exemplars)} synthetic walkers (exact joints, "
        f"silhouettes) in {result.seconds['build']:.1f} s.",
        "Matched a held-out walker (another person, another phase of the walk) against them "
        f"in {result.seconds['match']:.1f} s;",
        f"  {doc['fully_matched']} of {2 * len(result.exemplars)} candidates (each exemplar "
        "as is and mirrored) passed the prefilter and were fully matched.",
    ]
    best = doc["best"]
    if best is None:
        lines.append("No exemplar could be matched.")
        return "\n".join(lines)
    side = " (mirrored)" if best["mirrored"] else ""
    lines.append(
        f"Best exemplar: {best['exemplar']}{side}, ranking score {best['score']:.3f} "
        f"(lower is better; matching cost {best['cost']:.3f})."
    )
    lines.append("")
    height = result.held_out.bbox[3]
    lines.append(f"{'joint':<16} {'error px':>8}  confidence")
    for k, name in enumerate(skel.joints):
        conf = best["joints"][name]["confidence"]
        err = result.errors[k]
        err_txt = f"{err:8.1f}" if np.isfinite(err) else f"{'-':>8}"
        conf_txt = f"{conf:.2f}" if conf is not None else "-"
        lines.append(f"{name:<16} {err_txt}  {conf_txt}")
    mean = float(np.nanmean(result.errors))
    lines.append(
        f"{'mean':<16} {mean:8.1f}  ({100 * mean / height:.1f} % of the walker's "
        f"{height:.0f} px height)"
    )
    alt = float(np.nanmean(result.swapped_errors))
    if alt < mean:
        lines.append(
            f"With left and right exchanged the mean error would be {alt:.1f} px: a side view "
            "hides which leg is in front, so the sides can swap."
        )
    return "\n".join(lines)
