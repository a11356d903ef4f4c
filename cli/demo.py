"""``gbdb demo``: the built-in demonstration on synthetic figures."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)


def demo(
    db: Annotated[
        Path | None, typer.Option("--db", help="Folder for the demo database (default: temporary).")
    ] = None,
    out: Annotated[Path, typer.Option(help="Folder for the pictures.")] = Path("demo-out"),
    n: Annotated[int, typer.Option(help="Number of synthetic exemplars.")] = 12,
) -> None:
    """Build a small database of synthetic walkers and draw it.

    Example: gbdb demo --out demo-out
    """
    from gbdb.demo import run_demo

    with tempfile.TemporaryDirectory(prefix="gbdb-demo-") as tmp:
        path = db or Path(tmp) / "db"
        result = run_demo(path, out, n)
        typer.echo(f"demo database: {path}{' (temporary)' if db is None else ''}")
        for info in result.exemplars:
            typer.echo(
                f"  exemplar {info.id:>3}  {info.sequence:<9} {len(info.joints)} joints, "
                f"{info.n_points} descriptor points"
            )
        for p in result.pictures:
            typer.echo(f"wrote {p}")
