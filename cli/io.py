"""``gbdb import coco`` and ``gbdb export coco``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from gbdb.cli.cluster import SchedulerOption, cluster_client
from gbdb.cli.common import (
    DbOption,
    MaskThresholdOption,
    Progress,
    SequenceOption,
    TemplateOption,
    add_command,
    chosen_exemplars,
    command_group,
    one_template,
    open_library,
    split_names,
)

from gbdb.errors import InputError


def register(app: typer.Typer) -> None:
    imp = command_group("Import exemplars.\n\nExample: gbdb import coco people.json")
    add_command(imp, "coco", import_coco_cmd)
    exp = command_group("Export exemplars.\n\nExample: gbdb export coco out/people.json")
    add_command(exp, "coco", export_coco_cmd)
    app.add_typer(imp, name="import")
    app.add_typer(exp, name="export")


def import_coco_cmd(
    file: Annotated[
        Path,
        typer.Argument(
            metavar="FILE", help="COCO keypoint JSON; images relative to it (or to --images)."
        ),
    ],
    db: DbOption = None,
    template: Annotated[
        str | None,
        typer.Option(metavar="NAME", help="Skeleton template (default: matched or derived)."),
    ] = None,
    skip_existing: Annotated[
        bool,
        typer.Option(
            "--skip-existing",
            help="Skip people already in the database (same image, box and template) instead "
            "of refusing them: an import can be run again after adding to its file.",
        ),
    ] = False,
    mask_threshold: MaskThresholdOption = None,
    images: Annotated[
        Path | None,
        typer.Option(
            "--images",
            metavar="DIR",
            help="Folder the file_name and mask_file names are read under (default: the COCO "
            "file's folder); names that leave it are refused.",
        ),
    ] = None,
    scheduler: SchedulerOption = None,
    empty_images: Annotated[
        bool,
        typer.Option(
            "--empty-images",
            help="Store the images no annotation refers to as empty photos (see add-empty).",
        ),
    ] = False,
) -> None:
    """Import a COCO keypoint file: one exemplar per person annotation. With --scheduler the
    descriptors are computed on a Dask cluster's workers and this process stores each exemplar.

    \b
    Example: gbdb import coco ../shared/data/tud/tud-arms.json --template tud13
    Example: gbdb import coco annotations/keypoints.json --images val2017
    """
    from gbdb.formats.coco import import_coco

    lib = open_library(db)
    with cluster_client(scheduler, lib) as client:
        prepare_many = None
        if client is not None:
            from gbdb.batch.driver import prepare_runner

            root = str(Path(lib.db.root).absolute())
            prepare_many = prepare_runner(client, root, lib.db.url, lib.params)
        bar = Progress("importing")
        try:
            report = import_coco(
                lib,
                file,
                template=template,
                images_dir=images,
                progress=bar,
                mask_threshold=mask_threshold,
                prepare_many=prepare_many,
                empty_images=empty_images,
            )
        finally:
            bar.close()
    for note in report.notes:
        typer.echo(note)
    for what, reason in report.refused:
        typer.echo(f"refused: {what}: {reason}", err=True)
    existing = len(report.existing)
    if existing and not skip_existing:
        # One line, not one per person: re-running an import meets every one of them.
        typer.echo(
            f"refused {_people(existing)} already in the database (--skip-existing skips them)",
            err=True,
        )
    estimated = sum(1 for i in report.added if i.mask_estimated)
    refused = len(report.refused) + (0 if skip_existing else existing)
    skipped = f", skipped {existing} already in the database" if skip_existing else ""
    added = len(report.added)
    empties = ""
    if empty_images:
        n_empty = len(report.empty_added)
        empties = f", {n_empty} empty photo{'' if n_empty == 1 else 's'}"
        if report.empty_existing:
            empties += f" ({report.empty_existing} more stored already)"
    typer.echo(
        f"imported {added} exemplar{'' if added == 1 else 's'} ({estimated} with silhouettes "
        f"estimated by GrabCut){empties}{skipped}, refused {refused}"
    )
    if refused:
        raise typer.Exit(1)


def _people(n: int) -> str:
    return f"{n} person" if n == 1 else f"{n} people"


def export_coco_cmd(
    out: Annotated[
        Path, typer.Argument(metavar="FILE", help="Output JSON; images and masks go beside it.")
    ],
    db: DbOption = None,
    template: TemplateOption = None,
    sequence: SequenceOption = None,
) -> None:
    """Export the database as a COCO keypoint file (lossless: joints, visibility, silhouettes,
    edited part masks). One file holds one template: --template chooses it when the database
    holds several.

    \b
    Example: gbdb export coco export/people.json
    """
    from gbdb.formats.coco import export_coco

    lib = open_library(db)
    infos = chosen_exemplars(lib, template=template, sequences=split_names(sequence))
    if not infos:
        raise InputError("nothing to export: the database has no exemplars")
    one_template(infos)
    doc = export_coco(lib, out, ids=[i.id for i in infos])
    typer.echo(f"wrote {out}: {len(doc['images'])} images, {len(doc['annotations'])} people")
