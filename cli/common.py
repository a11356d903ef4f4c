"""Options and helpers shared by the command modules."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from gbdb.params import DEFAULT, Params, override
from gbdb.store.database import Database, open_database, resolve_db_path
from gbdb.store.library import Library

DbOption = Annotated[
    Path | None,
    typer.Option(
        "--db",
        help="Database folder (default: $GBDB_DB, else ./gbdb-data).",
        envvar="GBDB_DB",
        show_envvar=True,
    ),
]


# Options shared by the commands that run the matcher (match, eval).
WorkersOption = Annotated[int, typer.Option(help="Processes for the full matches.")]
TopKOption = Annotated[
    int | None,
    typer.Option(
        "--top-k",
        help="Exemplar sides fully matched after the prefilter "
        f"(default {DEFAULT.match.ranking.prefilter_top_k}).",
    ),
]
AllExemplarsOption = Annotated[
    bool, typer.Option("--all-exemplars", help="Fully match every exemplar (no prefilter).")
]
NoMirrorOption = Annotated[
    bool, typer.Option("--no-mirror", help="Do not also try each exemplar mirrored.")
]
RefineOption = Annotated[
    str | None,
    typer.Option(
        help="Refinement with a rotation per limb: chains or none (default: chains).",
        show_default=False,
    ),
]


def match_settings(
    use: str,
    *,
    top_k: int | None = None,
    all_exemplars: bool = False,
    no_mirror: bool = False,
    refine: str | None = None,
) -> Params:
    """The settings of a command that matches: its use's defaults with the options applied.

    A bad value (a refinement that does not exist, a prefilter below one) is a usage error.
    """
    from gbdb.errors import InputError
    from gbdb.pipeline import settings_for

    if top_k is not None and all_exemplars:
        raise typer.BadParameter("give --top-k or --all-exemplars, not both")
    changes: dict = {"match__ranking__mirror": not no_mirror}
    if all_exemplars:
        changes["match__ranking__prefilter_top_k"] = None
    elif top_k is not None:
        changes["match__ranking__prefilter_top_k"] = top_k
    if refine is not None:
        changes["match__refine__mode"] = refine
    try:
        return override(settings_for(use), **changes)
    except InputError as exc:
        raise typer.BadParameter(str(exc)) from None


def open_library(db: Path | None) -> Library:
    return Library(open_database(db))


def open_db(db: Path | None) -> Database:
    return open_database(db)


def db_path(db: Path | None) -> Path:
    return resolve_db_path(db)


def parse_bbox(text: str | None) -> tuple[float, float, float, float] | None:
    """``x,y,w,h`` to a tuple; a usage error if malformed."""
    if text is None:
        return None
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 4 or vals[2] <= 0 or vals[3] <= 0:
        raise typer.BadParameter(
            f"{text!r} is not x,y,w,h with positive w and h", param_hint="--bbox"
        )
    return vals  # type: ignore[return-value]


class Progress:
    """A progress bar on stderr for long loops.

    Created at the first update, when the total is known; nothing is drawn for short loops or
    when stderr is not a terminal (logs and captured output stay one line per message).
    """

    def __init__(self, label: str, total: int = 0, min_items: int = 5):
        self.label = label
        self.min_items = min_items
        self.bar = None
        self.done = 0

    def __call__(self, done: int, total: int) -> None:
        if self.bar is None and total >= self.min_items and sys.stderr.isatty():
            # stderr, so a command's --json output on stdout stays clean
            self.bar = typer.progressbar(length=total, label=self.label, file=sys.stderr)
            self.bar.__enter__()
        if self.bar is not None:
            self.bar.update(done - self.done)
        self.done = done

    def close(self) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None
