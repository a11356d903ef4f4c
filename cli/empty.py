"""``gbdb add-empty``, ``gbdb list-empty`` and ``gbdb rm-empty``: photos with nobody in them."""

from __future__ import annotations

import json
from typing import Annotated

import typer
from gbdb.cli.common import DbOption, Progress, add_command, open_library, report_refusals
from gbdb.cli.exemplars import expand_images

from gbdb.errors import GbdbError, InputError


def register(app: typer.Typer) -> None:
    add_command(app, "add-empty", add_empty)
    add_command(app, "list-empty", list_empty)
    add_command(app, "rm-empty", rm_empty)


def add_empty(
    images: Annotated[
        list[str], typer.Argument(metavar="IMAGE", help="Image files, folders or globs.")
    ],
    db: DbOption = None,
    sequence: Annotated[
        str | None, typer.Option(metavar="NAME", help="Sequence (recording) name.")
    ] = None,
) -> None:
    """Add photos with nobody in them: the person detector of `gbdb match photo.jpg` learns
    from them what is not a person, and sets its threshold so that few of them report one.

    Photos of the places the library's queries come from (a background plate, the street
    before anyone walks in) help most. Each image is committed on its own; refused ones are
    listed with their reason and the exit code is 1 if any was refused.

    \b
    Example: gbdb add-empty backgrounds/
    """
    from gbdb import pipeline

    lib = open_library(db)
    paths = expand_images(images)
    if not paths:
        raise InputError("no images given")
    refused: list[tuple[str, str]] = []
    added = 0
    bar = Progress("adding", len(paths))
    try:
        for k, path in enumerate(paths):
            try:
                info = pipeline.add_empty_photo(lib, path, sequence=sequence)
                added += 1
                if len(paths) <= 5:
                    typer.echo(f"added empty photo {info.id}: {path}")
            except GbdbError as exc:
                refused.append((str(path), str(exc)))
            bar(k + 1, len(paths))
    finally:
        bar.close()
    report_refusals(refused, len(paths), added, "empty photos")


def list_empty(
    db: DbOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="JSON instead of a table.")] = False,
) -> None:
    """List the empty photos.

    \b
    Example: gbdb list-empty --json
    """
    lib = open_library(db)
    photos = lib.empty_photos()
    if as_json:
        typer.echo(json.dumps([p.to_dict() for p in photos], indent=1))
        return
    if not photos:
        typer.echo("no empty photos")
        return
    typer.echo(f"{'id':>5}  {'size':>9}  sequence / file")
    for p in photos:
        size = f"{p.width}x{p.height}"
        typer.echo(f"{p.id:>5}  {size:>9}  {p.sequence or p.original_name or ''}")
    typer.echo(f"{len(photos)} empty photo" + ("" if len(photos) == 1 else "s"))


def rm_empty(
    empty_ids: Annotated[list[int], typer.Argument(metavar="ID", help="Empty photo ids.")],
    db: DbOption = None,
) -> None:
    """Remove empty photos (the person detector is learnt again without them).

    \b
    Example: gbdb rm-empty 3 4
    """
    lib = open_library(db)
    empty_ids = list(dict.fromkeys(empty_ids))  # an id given twice is removed once
    for i in empty_ids:
        lib.empty_photo(i)  # every id checked before any is removed
    for i in empty_ids:
        lib.remove_empty_photo(i)
    typer.echo(f"removed {len(empty_ids)} empty photo" + ("" if len(empty_ids) == 1 else "s"))
