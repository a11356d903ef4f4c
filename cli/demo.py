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

    from gbdb.demo import format_demo, run_demo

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
    if as_json:
        typer.echo(json.dumps(result.document, indent=2))
        return
    typer.echo(format_demo(result))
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
