"""Options and helpers shared by the command modules."""

from __future__ import annotations

import inspect
import re
import sys
import textwrap
from pathlib import Path
from typing import Annotated

import typer
from typer.core import TyperCommand

from gbdb.errors import InputError, NotFoundError
from gbdb.params import DEFAULT, Params, override
from gbdb.sequences import expand_sequences
from gbdb.store.database import Database, open_database, resolve_db_path
from gbdb.store.library import ExemplarInfo, Library

# -- help ------------------------------------------------------------------------------------------
# Help is click's plain layout: flags shown bare, arguments by their metavar, paragraphs rewrapped
# to the terminal (a paragraph that starts with a \b line is kept as written). Typer's rich panels
# showed every flag with a <bool> type it does not take and kept the docstrings' line breaks,
# so the text broke raggedly at 80 columns. Lines break at spaces only: a hyphen inside a flag
# or a path (--top-k, ./gbdb-data) is no place to break.
HELP_SETTINGS = {"help_option_names": ["-h", "--help"]}


def command_group(help: str) -> typer.Typer:
    """A group of commands (``gbdb import``, ``gbdb db``) with the plain help."""
    return typer.Typer(
        help=help, rich_markup_mode=None, no_args_is_help=True, context_settings=HELP_SETTINGS
    )


def add_command(app: typer.Typer, name: str, function) -> None:
    """Register ``function`` as ``gbdb ... name``."""
    app.command(name, cls=Command)(function)


def _argument_metavar(param) -> str:
    name = param.metavar or param.name.upper()
    return name + ("..." if param.nargs != 1 else "")


def _wrap(text: str, width: int) -> list[str]:
    """Lines of at most ``width`` characters: paragraphs rewrapped, ``\b`` ones kept."""
    lines: list[str] = []
    for k, para in enumerate(text.split("\n\n")):
        if k:
            lines.append("")
        if para.startswith("\b\n"):
            lines += para[2:].splitlines()
        else:
            # A bracketed note ("[default: 8]") stays on one line: its spaces are held apart.
            text = re.sub(
                r"\[[^\]]{1,40}\]", lambda m: m[0].replace(" ", "\0"), " ".join(para.split())
            )
            wrapped = textwrap.wrap(text, width, break_on_hyphens=False, break_long_words=False)
            lines += [line.replace("\0", " ") for line in wrapped]
    return lines


class Command(TyperCommand):
    """A command with gbdb's help: the usage line and the argument list name each argument by
    its metavar (``IMAGE...`` when required, ``[ID]...`` when not), and text wraps at spaces."""

    def collect_usage_pieces(self, ctx) -> list[str]:
        pieces = [self.options_metavar] if self.options_metavar else []
        for param in self.get_params(ctx):
            if param.param_type_name == "argument":
                name = _argument_metavar(param)
                pieces.append(name if param.required else f"[{name}]")
        return pieces

    def format_help_text(self, ctx, formatter) -> None:
        text = inspect.cleandoc(self.help or "").partition("\f")[0]
        if text:
            formatter.write_paragraph()
            with formatter.indentation():
                indent = " " * formatter.current_indent
                width = formatter.width - formatter.current_indent
                for line in _wrap(text, width):
                    formatter.write(f"{indent}{line}".rstrip() + "\n")

    def format_options(self, ctx, formatter) -> None:
        args, opts = [], []
        for param in self.get_params(ctx):
            record = param.get_help_record(ctx)
            if record is None:
                continue
            if param.param_type_name == "argument":
                args.append((_argument_metavar(param), param.help or ""))
            else:
                opts.append(record)
        for title, rows in (("Arguments", args), ("Options", opts)):
            if rows:
                with formatter.section(title):
                    _write_rows(formatter, rows)


def _write_rows(formatter, rows: list[tuple[str, str]], col_max: int = 30) -> None:
    """A definition list as click writes one, wrapped by :func:`_wrap`."""
    indent = formatter.current_indent
    first = min(max(len(term) for term, _ in rows), col_max) + 2
    width = max(formatter.width - indent - first, 20)
    for term, text in rows:
        lines = _wrap(text, width) or [""]
        if len(term) <= first - 2:
            formatter.write(f"{'':>{indent}}{term:<{first}}{lines[0]}".rstrip() + "\n")
            rest = lines[1:]
        else:
            formatter.write(f"{'':>{indent}}{term}\n")
            rest = lines
        for line in rest:
            formatter.write(f"{'':>{indent + first}}{line}".rstrip() + "\n")


DbOption = Annotated[
    Path | None,
    typer.Option(
        "--db",
        metavar="DIR",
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
    _names_option(
        "--sequence",
        "Only exemplars of this sequence (repeat, or comma-separated; FIRST..LAST for the "
        "names sorted between).",
    ),
]
#: ``gbdb eval``'s: there every exemplar is a query in turn, matched against other sequences.
QuerySequenceOption = Annotated[
    list[str] | None,
    _names_option(
        "--sequence",
        "Only queries of this sequence (repeat, or comma-separated; FIRST..LAST for the names "
        "sorted between); the exemplars still come from all other sequences.",
    ),
]

#: ``gbdb eval``'s library: the exemplars the queries are matched against.
ExemplarSequenceOption = Annotated[
    list[str] | None,
    _names_option(
        "--exemplar-sequence",
        "Match only against exemplars of this sequence (repeat, comma-separated or "
        "FIRST..LAST): a smaller library, as for a learning curve.",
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
        metavar="N",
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
        metavar="MODE",
        help="Refinement with a rotation per limb: chains or none (default: chains).",
        show_default=False,
    ),
]


MaskThresholdOption = Annotated[
    int | None,
    typer.Option(
        "--mask-threshold",
        metavar="LEVEL",
        min=0,
        max=255,
        help="Read masks that are not strictly black and white (JPEG, smoothed edges, noise) "
        "by their brightness: pixels brighter than this grey level are the person.",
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


def report_refusals(refused: list[tuple], total: int, added: int, what: str) -> None:
    """The end of an add over many files: each refused one with its reason on stderr, a
    summary line for more than five files or any refusal, and exit code 1 if any was refused.

    ``refused`` holds (path, the library's message); ``what`` names the things added
    ("images", "empty photos").
    """
    for path, reason in refused:
        # The library's messages already name the file.
        reason = reason.removeprefix(f"{path}: ")
        typer.echo(f"refused: {path}: {reason}", err=True)
    if total > 5 or refused:
        typer.echo(f"added {added} of {total} {what}, refused {len(refused)}")
    if refused:
        raise typer.Exit(1)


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


def chosen_exemplars(
    lib: Library,
    *,
    ids: list[int] | None = None,
    template: str | None = None,
    sequences: list[str] | None = None,
    unlabeled: bool = False,
    labelled: bool = False,
    strict: bool = True,
    summaries: bool = False,
    entries: list | None = None,
) -> list:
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
    summaries : return :class:`~gbdb.store.library.ExemplarSummary` entries (read for the whole
        library in three plain queries) instead of full ExemplarInfo: what choosing the
        candidates of a match among 100,000 exemplars needs
    entries : the summaries already read (implies ``summaries``), so that several choices
        among them read the catalog once

    Raises
    ------
    NotFoundError
        A given id does not exist; or, when ``strict``, no exemplar has the template or a
        sequence named (the message lists the ones there are).
    """
    if summaries or entries is not None:
        infos = lib.summaries() if entries is None else list(entries)
        if ids:
            wanted = set(ids)
            missing = sorted(wanted - {i.id for i in infos})
            if missing:
                raise NotFoundError(f"no exemplar {', '.join(map(str, missing))}")
            infos = [i for i in infos if i.id in wanted]
    else:
        infos = lib.list(ids=ids or None)
    if template is not None:
        held = sorted({i.template for i in infos})
        if strict and template not in held:
            raise NotFoundError(f"no exemplar of template {template!r}{_there_are(held)}")
        infos = [i for i in infos if i.template == template]
    if sequences:
        held = sorted({i.sequence for i in infos if i.sequence is not None})
        sequences = expand_sequences(sequences, held)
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
