"""``gbdb label``: the labelling page, or labels set from the command line for scripts."""

from __future__ import annotations

import os
import signal
import sys
import threading
import webbrowser
from pathlib import Path
from typing import Annotated

import typer
from gbdb.cli.common import (
    DbOption,
    SequenceOption,
    TemplateOption,
    add_command,
    chosen_exemplars,
    open_library,
    split_names,
)

from gbdb.errors import InputError, NotFoundError
from gbdb.joints import VISIBILITIES, JointLabel
from gbdb.labels_json import Labels, read_labels


def register(app: typer.Typer) -> None:
    add_command(app, "label", label)


def parse_joint_option(text: str) -> JointLabel:
    """``NAME=X,Y``, ``NAME=X,Y,VISIBILITY`` or ``NAME=absent`` to a JointLabel."""
    name, sep, value = text.partition("=")
    name, value = name.strip(), value.strip()
    if not sep or not name or not value:
        raise typer.BadParameter(
            f"{text!r} is not NAME=X,Y[,visibility] or NAME=absent", param_hint="--joint"
        )
    if value == "absent":
        return JointLabel(name, "absent")
    fields = [f.strip() for f in value.split(",")]
    vis = fields.pop() if len(fields) == 3 else "visible"
    if vis not in VISIBILITIES or len(fields) != 2:
        raise typer.BadParameter(
            f"{text!r}: expected X,Y and optionally one of {', '.join(VISIBILITIES)}",
            param_hint="--joint",
        )
    try:
        x, y = float(fields[0]), float(fields[1])
    except ValueError:
        raise typer.BadParameter(
            f"{text!r}: X and Y must be numbers", param_hint="--joint"
        ) from None
    return JointLabel(name, vis, x, y)


def _label_from_options(lib, exemplar_id: int, joints: list[str], labels: Path | None) -> None:
    info = lib.get(exemplar_id)
    if labels is not None:
        doc = read_labels(labels, (info.height, info.width))
    else:
        # --joint edits: the joints named change, the others stay as they are.
        given = {}
        for text in joints:
            j = parse_joint_option(text)
            if j.name in given:
                raise InputError(f"joint {j.name!r} is given twice")
            given[j.name] = j
        kept = [j for j in info.joints if j.name not in given]
        doc = Labels(None, kept + list(given.values()), {})
    from gbdb.label.api import apply_labels

    new = apply_labels(lib, exemplar_id, doc, expected_version=info.version)
    placed = sum(1 for j in new.joints if j.visibility != "absent")
    masks = f", {len(doc.part_masks)} part masks" if doc.part_masks else ""
    typer.echo(
        f"labelled exemplar {new.id}: {len(new.joints)} joints ({placed} placed){masks} "
        f"(version {new.version})"
    )


def _to_label(lib, ids, template, sequences, unlabeled) -> list[int]:
    """Ids of the exemplars to label; NotFoundError when the selection is empty."""
    try:
        infos = chosen_exemplars(
            lib, ids=ids, template=template, sequences=sequences, unlabeled=unlabeled
        )
    except NotFoundError as exc:
        raise NotFoundError(f"no exemplars to label: {exc}") from None
    if not infos:
        what = ["unlabelled"] if unlabeled else []
        what += [f"template {template}"] if template is not None else []
        what += [f"sequence {', '.join(sequences)}"] if sequences else []
        raise NotFoundError(f"no exemplars to label{' (' + ', '.join(what) + ')' if what else ''}")
    return [i.id for i in infos]


def _least_confident(lib, ids: list[int], n: int) -> tuple[list[int], dict]:
    """The ``n`` of ``ids`` least confidently estimated, least first, printed with their
    confidence; and their suggestions, for the page."""
    from gbdb.cli.match import StderrProgress

    from gbdb.pipeline import least_confident

    bar = StderrProgress("estimating")
    try:
        found = least_confident(lib, ids, n, progress=bar)
    finally:
        bar.close()
    typer.echo(f"the {len(found)} least confident of {len(ids)} unlabelled exemplars:")
    for eid, confidence, _ in found:
        typer.echo(f"  {eid:>6}  confidence {confidence:.3f}")
    return [eid for eid, _, _ in found], {eid: got for eid, _, got in found}


def _open_browser(url: str) -> bool:
    """Open ``url`` if this machine has a graphical browser to open it in.

    On a server without a display, webbrowser would fall back to a console browser (lynx, w3m)
    that takes over the very terminal the address and ctrl-c belong to: those are skipped.
    """
    desktop = sys.platform in ("darwin", "win32") or any(
        os.environ.get(v) for v in ("DISPLAY", "WAYLAND_DISPLAY")
    )
    if not desktop:
        return False
    try:
        browser = webbrowser.get()
    except webbrowser.Error:
        return False
    if isinstance(browser, webbrowser.GenericBrowser) and not isinstance(
        browser, webbrowser.BackgroundBrowser
    ):
        return False  # runs in the foreground: a console browser
    try:
        return bool(browser.open(url))
    except Exception:  # a broken browser launcher must not stop the server
        return False


def label(
    ids: Annotated[
        list[int] | None, typer.Argument(metavar="ID", help="Exemplar ids to label (default: all).")
    ] = None,
    db: DbOption = None,
    unlabeled: Annotated[
        bool, typer.Option("--unlabeled", help="Only exemplars without joints.")
    ] = False,
    template: TemplateOption = None,
    sequence: SequenceOption = None,
    joint: Annotated[
        list[str] | None,
        typer.Option(
            "--joint",
            metavar="NAME=X,Y",
            help="Set one joint without the page: NAME=X,Y[,visible|occluded] or NAME=absent "
            "(repeat; other joints are kept).",
        ),
    ] = None,
    labels: Annotated[
        Path | None,
        typer.Option(
            metavar="FILE", help="Set joints and part masks from a labels JSON file (gbdb-labels)."
        ),
    ] = None,
    next_n: Annotated[
        int | None,
        typer.Option(
            "--next",
            metavar="N",
            help="The N unlabelled exemplars (of the selection) whose estimated poses are "
            "least confident, least first: where a label teaches the library most.",
        ),
    ] = None,
    host: Annotated[
        str,
        typer.Option(
            metavar="ADDRESS",
            help="Interface to serve on; another than 127.0.0.1 shares the page.",
        ),
    ] = "127.0.0.1",
    port: Annotated[
        int, typer.Option(metavar="N", help="Port (default: a free one).", show_default=False)
    ] = 0,
    no_browser: Annotated[
        bool, typer.Option("--no-browser", help="Print the address, do not open a browser.")
    ] = False,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Log every request.")] = False,
) -> None:
    """Label joints and part masks in the browser, or set them from the command line.

    Starts a local server, prints its address with a secret token and opens
    it in the browser; ctrl-c stops it (a save under way finishes first).
    With --joint or --labels, sets the labels of one exemplar and exits.

    \b
    Example: gbdb label --unlabeled
    Example: gbdb label --next 20
    Example: gbdb label 3 --joint head=120,44 --joint left_knee=101,230,occluded
    """
    lib = open_library(db)
    if next_n is not None and next_n < 1:
        raise typer.BadParameter("must be at least 1", param_hint="--next")
    if next_n is not None and (joint or labels is not None):
        raise typer.BadParameter("--next chooses exemplars for the page; not with --joint/--labels")
    if joint or labels is not None:
        if joint and labels is not None:
            raise typer.BadParameter("give --joint or --labels, not both")
        if not ids or len(ids) != 1 or unlabeled or sequence or template is not None:
            raise typer.BadParameter(
                "--joint and --labels label exactly one exemplar: gbdb label ID"
            )
        _label_from_options(lib, ids[0], joint or [], labels)
        return
    if port < 0 or port > 65535:
        raise typer.BadParameter(f"{port} is not a port number", param_hint="--port")

    from gbdb.label.api import LabelSession
    from gbdb.label.server import LabelServer, is_loopback

    chosen = _to_label(lib, ids, template, split_names(sequence), unlabeled or next_n is not None)
    known = None
    if next_n is not None:
        chosen, known = _least_confident(lib, chosen, next_n)
    session = LabelSession(lib, chosen, known=known)
    log = (lambda line: typer.echo(line, err=True)) if verbose else None
    try:
        server = LabelServer(session, host, port, log=log)
    except OSError as exc:
        raise InputError(f"cannot serve on {host}:{port}: {exc.strerror or exc}") from None
    if not is_loopback(server.host):
        typer.echo(
            f"warning: serving on {host}: anyone on that network who has the address below can "
            "read and change these exemplars",
            err=True,
        )
    # SIGTERM (a service manager, `kill`) stops the server as cleanly as ctrl-c does. SIGINT
    # is set too: a shell without job control starts background commands with it ignored,
    # and Python then never raises KeyboardInterrupt, so `kill -INT` would not stop it.
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler) if in_main else None
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler) if in_main else None
    try:
        typer.echo(f"labelling {len(chosen)} exemplars at {server.token_url}")
        typer.echo("press ctrl-c to stop")
        if not no_browser and not _open_browser(server.token_url):
            typer.echo("(no browser found: open the address above yourself)")
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            typer.echo("stopping: waiting for saves under way")
    finally:
        server.server_close()  # joins the request threads, so no save is cut off
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if previous_int is not None:
            signal.signal(signal.SIGINT, previous_int)
        lib.db.dispose()
    typer.echo("stopped")
