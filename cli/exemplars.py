"""``gbdb add-exemplar``, ``gbdb list``, ``gbdb show`` and ``gbdb rm``."""

from __future__ import annotations

import glob
import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from gbdb.cli.common import (
    DbOption,
    MaskThresholdOption,
    Progress,
    SequenceOption,
    TemplateOption,
    add_command,
    chosen_exemplars,
    open_library,
    parse_bbox,
    report_refusals,
    split_names,
    templates_held,
)

from gbdb.errors import GbdbError, InputError, NotFoundError
from gbdb.joints import joints_array
from gbdb.labels_json import read_labels
from gbdb.skeleton import DEFAULT_TEMPLATE

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp"}


def register(app: typer.Typer) -> None:
    add_command(app, "add-exemplar", add_exemplar)
    add_command(app, "list", list_exemplars)
    add_command(app, "show", show)
    add_command(app, "rm", rm)


def expand_images(items: list[str]) -> list[Path]:
    """Files, folders (their images, sorted) and globs, in the order given."""
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            out += sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
        elif any(c in item for c in "*?["):
            matches = sorted(Path(m) for m in glob.glob(item))
            if not matches:
                raise InputError(f"{item}: no file matches")
            out += matches
        else:
            out.append(p)
    return out


def fill_pattern(pattern: str, image: Path) -> Path:
    """``{dir}``, ``{stem}``, ``{name}`` and ``{ext}`` of an image in a path pattern."""
    try:
        return Path(
            pattern.format(
                dir=str(image.parent), stem=image.stem, name=image.name, ext=image.suffix
            )
        )
    except (KeyError, IndexError, ValueError) as exc:
        raise InputError(f"pattern {pattern!r}: {exc}") from None


def add_exemplar(
    images: Annotated[
        list[str], typer.Argument(metavar="IMAGE", help="Image files, folders or globs.")
    ],
    db: DbOption = None,
    mask: Annotated[
        Path | None, typer.Option(metavar="FILE", help="Silhouette mask (one image).")
    ] = None,
    masks_like: Annotated[
        str | None,
        typer.Option(
            "--masks-like",
            metavar="PATTERN",
            help="Mask path pattern per image, e.g. '{dir}/../masks/{stem}-map.png'.",
        ),
    ] = None,
    mask_threshold: MaskThresholdOption = None,
    background: Annotated[
        Path | None,
        typer.Option(metavar="FILE", help="Empty background plate for background subtraction."),
    ] = None,
    bbox: Annotated[
        str | None,
        typer.Option(
            metavar="X,Y,W,H",
            help="Person box x,y,w,h, drawn about 10 % larger than the person each side "
            "(GrabCut estimates the silhouette).",
        ),
    ] = None,
    labels: Annotated[
        str | None,
        typer.Option(
            metavar="FILE", help="Labels JSON (gbdb-labels format); a pattern with {stem} for many."
        ),
    ] = None,
    sequence: Annotated[
        str | None, typer.Option(metavar="NAME", help="Sequence (recording) name.")
    ] = None,
    template: Annotated[
        str | None,
        typer.Option(
            metavar="NAME",
            help=f"Skeleton template (default: the database's, when all its exemplars share "
            f"one, else {DEFAULT_TEMPLATE}).",
            show_default=False,
        ),
    ] = None,
    verbose: Annotated[
        bool, typer.Option("--verbose", "-v", help="Print every added exemplar.")
    ] = False,
) -> None:
    """Add exemplars: people in images, with a silhouette (mask, background plate or GrabCut).

    Each image is committed on its own; refused ones are listed with their reason and the exit
    code is 1 if any was refused.

    \b
    Example: gbdb add-exemplar frames/ --masks-like '{dir}/{stem}-mask.png'
    """
    from gbdb import imageio, pipeline

    given = sum(x is not None for x in (mask, masks_like, background))
    if given > 1:
        raise typer.BadParameter("give at most one of --mask, --masks-like, --background")
    lib = open_library(db)
    paths = expand_images(images)
    if not paths:
        raise InputError("no images given")
    if mask is not None and len(paths) > 1:
        raise typer.BadParameter("--mask is for one image; use --masks-like for many")
    if labels and "{" not in labels and len(paths) > 1:
        raise typer.BadParameter("--labels FILE is for one image; use a pattern with {stem}")
    if mask_threshold is not None and mask is None and masks_like is None:
        raise typer.BadParameter("reads --mask or --masks-like", param_hint="--mask-threshold")
    box = parse_bbox(bbox)
    held = templates_held(lib.list())
    if template is None:
        template = pipeline.default_template(lib)
    warned: set[str] = set()
    refused: list[tuple[Path, str]] = []
    added = 0
    bar = Progress("adding", len(paths))
    try:
        for k, path in enumerate(paths):
            try:
                m = (
                    mask
                    if mask is not None
                    else (fill_pattern(masks_like, path) if masks_like else None)
                )
                pixels = None
                if box is not None or (m is not None and mask_threshold is not None):
                    # Decoded here (and handed on) to check the box against the image, and
                    # to read the mask by the image's size.
                    pixels = imageio.load_image(path)
                    if box is not None:
                        imageio.box_in_image(box, pixels.shape)
                    if m is not None and mask_threshold is not None:
                        m = imageio.load_mask(m, pixels.shape[:2], mask_threshold)
                lab = None
                if labels:
                    # The image's size from its header, so that the part masks' declared sizes
                    # are checked before any is decoded.
                    shape = pixels.shape[:2] if pixels is not None else imageio.read_size(path)
                    lab = read_labels(
                        fill_pattern(labels, path) if "{" in labels else labels, shape
                    )
                chosen = lab.template if lab and lab.template else template
                if held and chosen not in held and chosen not in warned:
                    warned.add(chosen)
                    typer.echo(_mixing_warning(held, chosen), err=True)
                info = pipeline.add_exemplar(
                    lib,
                    path,
                    mask=m,
                    background=background,
                    bbox=box,
                    joints=lab.joints if lab else None,
                    part_masks={k2: v for k2, v in lab.part_masks.items() if v is not None}
                    if lab
                    else None,
                    template=chosen,
                    sequence=sequence,
                    decoded=pixels,
                )
                added += 1
                if len(paths) <= 5 or verbose:
                    est = " (silhouette estimated by GrabCut)" if info.mask_estimated else ""
                    typer.echo(f"added exemplar {info.id}: {path} {info.n_points} points{est}")
            except GbdbError as exc:
                refused.append((path, str(exc)))
            bar(k + 1, len(paths))
    finally:
        bar.close()
    report_refusals(refused, len(paths), added, "images")


def _mixing_warning(held: dict[str, int], adding: str) -> str:
    """The warning before exemplars of a template the database does not hold yet are added."""
    names = ", ".join(f"{t} ({n})" for t, n in held.items())
    kind = "template" if len(held) == 1 else "templates"
    return (
        f"warning: the database holds exemplars of {kind} {names}; adding {adding} ones "
        "mixes templates (match, eval and export then need --template)"
    )


def list_exemplars(
    db: DbOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="JSON instead of a table.")] = False,
    template: TemplateOption = None,
    sequence: SequenceOption = None,
    unlabeled: Annotated[bool, typer.Option("--unlabeled", help="Only unlabelled.")] = False,
) -> None:
    """List the exemplars.

    \b
    Example: gbdb list --json
    """
    lib = open_library(db)
    # A listing may well come out empty: no refusal of names no exemplar has.
    infos = chosen_exemplars(
        lib,
        template=template,
        sequences=split_names(sequence),
        unlabeled=unlabeled,
        strict=False,
    )
    if as_json:
        typer.echo(json.dumps([i.to_dict() for i in infos], indent=1))
        return
    if not infos:
        typer.echo("no exemplars")
        return
    header = f"{'id':>5}  {'template':<10} {'size':>9}  {'joints':>6}  {'points':>6}  {'mask':<9} sequence / source"
    typer.echo(header)
    for i in infos:
        placed = sum(1 for j in i.joints if j.visibility != "absent")
        typer.echo(
            f"{i.id:>5}  {i.template:<10} {f'{i.width}x{i.height}':>9}  {placed:>6}  "
            f"{i.n_points if i.n_points is not None else '-':>6}  "
            f"{'estimated' if i.mask_estimated else 'given':<9} {i.sequence or i.source or ''}"
        )
    typer.echo(f"{len(infos)} exemplars")


def show(
    exemplar_id: Annotated[int, typer.Argument(metavar="ID", help="Exemplar id.")],
    db: DbOption = None,
    out: Annotated[
        Path | None,
        typer.Option(metavar="FILE", help="Write a picture: joints, limbs and part masks."),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="JSON output.")] = False,
) -> None:
    """Show one exemplar's details, and draw it with --out.

    \b
    Example: gbdb show 3 --out exemplar3.png
    """
    from gbdb import draw, pipeline

    lib = open_library(db)
    info = lib.get(exemplar_id)
    if as_json:
        typer.echo(json.dumps(info.to_dict(), indent=1))
    else:
        typer.echo(f"exemplar {info.id} ({info.uid})")
        typer.echo(f"  image     {info.image_file} ({info.width} x {info.height})")
        typer.echo(f"  source    {info.source}")
        typer.echo(f"  sequence  {info.sequence or '-'}")
        typer.echo(f"  template  {info.template}")
        typer.echo("  box       " + ", ".join(f"{v:g}" for v in info.bbox))
        typer.echo(f"  mask      {'estimated by GrabCut' if info.mask_estimated else 'given'}")
        typer.echo(f"  points    {info.n_points}")
        typer.echo(f"  version   {info.version}")
        typer.echo(f"  edited    {', '.join(info.edited_parts) or 'no part masks edited'}")
        for j in info.joints:
            pos = "" if j.visibility == "absent" else f"{j.x:8.2f} {j.y:8.2f}"
            typer.echo(f"    {j.name:<16} {j.visibility:<9} {pos}")
        if not info.joints:
            typer.echo("  joints    none yet (label them with `gbdb label`)")
    if out is not None:
        skel = lib.skeleton(info.template)
        img = lib.load_image(info)
        picture = draw.draw_parts(img, pipeline.part_masks(lib, info), skel)
        xy, _ = joints_array(info.joints, skel)
        picture = draw.draw_skeleton(picture, xy, skel, sides=True)
        draw.save_png(out, picture)
        typer.echo(f"wrote {out}")


def rm(
    exemplar_ids: Annotated[
        list[int] | None, typer.Argument(metavar="ID", help="Exemplar ids.", show_default=False)
    ] = None,
    db: DbOption = None,
    template: TemplateOption = None,
    sequence: SequenceOption = None,
    yes: Annotated[bool, typer.Option("--yes", "-y", help="Do not ask.")] = False,
) -> None:
    """Remove exemplars: the ids given, or all of a sequence or template (asks first unless --yes).

    \b
    Example: gbdb rm 4 5 --yes
    Example: gbdb rm --sequence walk-01
    """
    if not exemplar_ids and template is None and not sequence:
        raise typer.BadParameter("give exemplar ids, --sequence or --template")
    lib = open_library(db)
    infos = chosen_exemplars(
        lib, ids=exemplar_ids, template=template, sequences=split_names(sequence)
    )
    if not infos:
        raise NotFoundError("no exemplar is both among the ids given and in that selection")
    if not yes:
        names = ", ".join(f"{i.id} ({Path(i.source or '').name})" for i in infos[:10])
        more = f" and {len(infos) - 10} more" if len(infos) > 10 else ""
        if not typer.confirm(f"remove {_exemplars(len(infos))}: {names}{more}?", default=False):
            typer.echo("nothing removed")
            raise typer.Exit(1)
    for i in infos:
        lib.remove_exemplar(i.id)
        if len(infos) <= 5:
            typer.echo(f"removed exemplar {i.id}")
    typer.echo(f"removed {_exemplars(len(infos))}")


def _exemplars(n: int) -> str:
    return f"{n} exemplar" + ("" if n == 1 else "s")


_ = np  # numpy is used through the library's arrays
