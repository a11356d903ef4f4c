"""Options and helpers shared by the command modules."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from gbdb.errors import InputError, NotFoundError
from gbdb.params import DEFAULT
from gbdb.store.database import Database, open_database, resolve_db_path
from gbdb.store.library import ExemplarInfo, Library

DbOption = Annotated[
    Path | None,
    typer.Option(
        "--db",
        help="Database folder (default: $GBDB_DB, else ./gbdb-data).",
        envvar="GBDB_DB",
        show_envvar=True,
    ),
]


def _names_option(flag: str, help: str):
    return typer.Option(flag, metavar="NAME", help=help)


# Which exemplars a command works on: the same two options wherever exemplars are chosen.
TemplateOption = Annotated[
    str | None, _names_option("--template", "Only exemplars of this skeleton template.")
]
SequenceOption = Annotated[
    list[str] | None,
    _names_option("--sequence", "Only exemplars of this sequence (repeat, or comma-separated)."),
]
#: ``gbdb eval``'s: there every exemplar is a query in turn, matched against other sequences.
QuerySequenceOption = Annotated[
    list[str] | None,
    _names_option(
        "--sequence",
        "Only queries of this sequence (repeat, or comma-separated); the exemplars still come "
        "from all other sequences.",
    ),
]


# Options shared by the commands that run the matcher (match, eval, demo).
#: Two processes suit a laptop's cores; the Matcher keeps a handful of full matches in this
#: process whatever the setting, where starting workers would cost more than it saves.
DEFAULT_WORKERS = 2
WorkersOption = Annotated[
    int,
    typer.Option(
        metavar="N", help="Processes for the full matches (a few are matched in this process)."
    ),
]
TopKOption = Annotated[
    int | None,
    typer.Option(
        "--top-k",
        help=f"Exemplars kept by the prefilter (default {DEFAULT.match.prefilter_top_k}).",
    ),
]
AllExemplarsOption = Annotated[
    bool, typer.Option("--all-exemplars", help="Fully match every exemplar (no prefilter).")
]
NoMirrorOption = Annotated[
    bool, typer.Option("--no-mirror", help="Do not also try each exemplar mirrored.")
]
RefineOption = Annotated[
    str, typer.Option(help="Refinement: auto (chains when installed), chains or none.")
]


MaskThresholdOption = Annotated[
    int | None,
    typer.Option(
        "--mask-threshold",
        metavar="LEVEL",
        min=0,
        max=255,
        help="Read masks that are not strictly black and white (JPEG, smoothed edges, noise) "
        "by their brightness: pixels brighter than this grey level (0-255) are the person.",
    ),
]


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


def split_names(values: list[str] | None) -> list[str] | None:
    """Names given repeated (``--sequence a --sequence b``) or comma-separated (``a,b``)."""
    if not values:
        return None
    out = [s.strip() for v in values for s in v.split(",") if s.strip()]
    return list(dict.fromkeys(out)) or None


def select_exemplars(
    lib: Library,
    *,
    ids: list[int] | None = None,
    template: str | None = None,
    sequences: list[str] | None = None,
    unlabeled: bool = False,
    labelled: bool = False,
    strict: bool = True,
) -> list[ExemplarInfo]:
    """The exemplars a command works on, in id order.

    Parameters
    ----------
    lib : Library
    ids : only these (each must exist)
    template : only exemplars of this template
    sequences : only exemplars of these sequences (names as given, see :func:`split_names`)
    unlabeled, labelled : only exemplars without joints, or only those with
    strict : refuse a template or sequence that no exemplar (among ``ids``) has, so a misspelt
        name is not taken for an empty selection; a name that is there may still select none
        (all of its exemplars labelled, say)

    Raises
    ------
    NotFoundError
        A given id does not exist; or, when ``strict``, no exemplar has the template or a
        sequence named (the message lists the ones there are).
    """
    infos = lib.list(ids=ids or None)
    if template is not None:
        held = sorted({i.template for i in infos})
        if strict and template not in held:
            raise NotFoundError(f"no exemplar of template {template!r}{_there_are(held)}")
        infos = [i for i in infos if i.template == template]
    if sequences:
        held = sorted({i.sequence for i in infos if i.sequence is not None})
        unknown = [s for s in sequences if s not in held]
        if strict and unknown:
            names = ", ".join(repr(s) for s in unknown)
            raise NotFoundError(f"no exemplar in sequence {names}{_there_are(held)}")
        wanted = set(sequences)
        infos = [i for i in infos if i.sequence in wanted]
    if unlabeled:
        infos = [i for i in infos if not i.labelled]
    if labelled:
        infos = [i for i in infos if i.labelled]
    return infos


def _there_are(names: list[str], most: int = 8) -> str:
    if not names:
        return ""
    shown = ", ".join(names[:most]) + (
        f" and {len(names) - most} more" if len(names) > most else ""
    )
    return f" (there are: {shown})"


def templates_held(infos: list[ExemplarInfo]) -> dict[str, int]:
    """Exemplars per template, by template name."""
    out: dict[str, int] = {}
    for i in infos:
        out[i.template] = out.get(i.template, 0) + 1
    return dict(sorted(out.items()))


def one_template(infos: list[ExemplarInfo], what: str = "exemplars") -> str:
    """The template of ``infos`` when they share one; else an error that asks for --template.

    Raises
    ------
    InputError
        No exemplar, or exemplars of several templates.
    """
    held = templates_held(infos)
    if not held:
        raise InputError(f"no {what}")
    if len(held) > 1:
        names = ", ".join(f"{t} ({n})" for t, n in held.items())
        raise InputError(f"{what} of several templates: {names}; choose one with --template")
    return next(iter(held))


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
            self.bar.length = total  # a total first estimated may be corrected on the way
            self.bar.update(done - self.done)
        self.done = done

    def close(self) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None
