"""``gbdb match``: estimate a person's pose in one image, or in many (COCO keypoint results)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer
from gbdb.cli.cluster import SchedulerOption, cluster_client
from gbdb.cli.common import (
    DEFAULT_WORKERS,
    AllExemplarsOption,
    DbOption,
    MaskThresholdOption,
    NoMirrorOption,
    Progress,
    RefineOption,
    SequenceOption,
    TemplateOption,
    TopKOption,
    WorkersOption,
    add_command,
    chosen_exemplars,
    match_settings,
    one_template,
    open_library,
    parse_bbox,
    split_names,
)

from gbdb.errors import InputError, NoPersonError


def register(app: typer.Typer) -> None:
    add_command(app, "match", match)


def StderrProgress(label: str) -> Progress:  # noqa: N802 (kept as the name callers use)
    """A progress bar on stderr, opened at the first report; see gbdb.cli.common.Progress."""
    return Progress(label, min_items=2)


def match(
    images: Annotated[
        list[Path] | None,
        typer.Argument(
            metavar="IMAGE",
            help="Query image(s); several (or --coco) need --results.",
            show_default=False,
        ),
    ] = None,
    db: DbOption = None,
    mask: Annotated[
        Path | None, typer.Option(metavar="FILE", help="The person's silhouette (one image).")
    ] = None,
    mask_threshold: MaskThresholdOption = None,
    background: Annotated[
        Path | None,
        typer.Option(metavar="FILE", help="Empty background plate: background subtraction."),
    ] = None,
    bbox: Annotated[
        str | None,
        typer.Option(
            metavar="X,Y,W,H",
            help="Person box x,y,w,h, drawn about 10 % larger than the person each side: "
            "GrabCut estimates the silhouette.",
        ),
    ] = None,
    runners_up: Annotated[
        int,
        typer.Option(
            "--runners-up",
            metavar="N",
            help="Matches after the best one to list (--top-k says how many are matched).",
        ),
    ] = 5,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result JSON.")] = False,
    out: Annotated[
        Path | None,
        typer.Option(metavar="FILE", help="Picture of the estimated joints over the query (PNG)."),
    ] = None,
    explain: Annotated[
        Path | None,
        typer.Option(
            metavar="FILE",
            help="Picture of exemplar and query with the correspondences, and of the "
            "consensus' members with their votes (PNG).",
        ),
    ] = None,
    workers: WorkersOption = DEFAULT_WORKERS,
    top_k: TopKOption = None,
    all_exemplars: AllExemplarsOption = False,
    no_mirror: NoMirrorOption = False,
    template: TemplateOption = None,
    sequence: SequenceOption = None,
    exclude: Annotated[
        list[int] | None,
        typer.Option(
            metavar="ID", help="Leave this exemplar out of the candidates (repeat for several)."
        ),
    ] = None,
    exclude_sequence: Annotated[
        list[str] | None,
        typer.Option(
            "--exclude-sequence",
            metavar="NAME",
            help="Leave this sequence's exemplars out (repeat, or comma-separated).",
        ),
    ] = None,
    results: Annotated[
        Path | None,
        typer.Option(
            metavar="FILE", help="Write COCO keypoint results of every query to this JSON file."
        ),
    ] = None,
    coco: Annotated[
        Path | None,
        typer.Option(
            metavar="FILE", help="Queries from a COCO file: its images, ids, boxes and masks."
        ),
    ] = None,
    images_root: Annotated[
        Path | None,
        typer.Option(
            "--images",
            metavar="DIR",
            help="Folder the --coco file's image and mask names are read under (default: the "
            "COCO file's folder); names that lead out of it are refused.",
        ),
    ] = None,
    refine: RefineOption = None,
    seed: Annotated[int, typer.Option(metavar="N", help="Seed of the sampling and RANSAC.")] = 0,
    max_people: Annotated[
        int,
        typer.Option(
            "--max-people",
            metavar="N",
            help="With no --mask, --background or --bbox the person detector proposes the "
            "people in the photo: pose at most this many, best detections first (those their "
            "matches confirm are reported).",
        ),
    ] = 10,
    scheduler: SchedulerOption = None,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume",
            help="With --results: keep the queries an interrupted run of the same batch "
            "finished (OUT.partial.jsonl) and match only the rest.",
        ),
    ] = False,
) -> None:
    """Estimate the pose of the person in an image by matching the database's exemplars.

    Prints which foreground was used, the best exemplar and its cost, each joint's position
    and confidence, and the runners-up. A photo with no --mask, --background or --bbox is
    searched for people first (a detector learnt from the exemplars), and each one found is
    posed from its box; a photo with nobody in it exits with 1. With --results (several
    images, or --coco) writes COCO keypoint results instead, one per person.

    \b
    Example: gbdb match me.png --mask me-mask.png --out pose.png --explain why.png
    """
    from gbdb.formats.coco import coco_queries, image_queries
    from gbdb.pipeline import Matcher

    images = list(images or [])
    box = parse_bbox(bbox)
    n_fg = sum(x is not None for x in (mask, background, box))
    if n_fg > 1:
        raise typer.BadParameter("give at most one of --mask, --background, --bbox")
    if workers < 1:
        raise typer.BadParameter("must be at least 1", param_hint="--workers")
    if runners_up < 0:
        raise typer.BadParameter("must be at least 0", param_hint="--runners-up")
    if max_people < 1:
        raise typer.BadParameter("must be at least 1", param_hint="--max-people")
    batch = coco is not None or len(images) > 1 or results is not None
    if coco is not None and images:
        raise typer.BadParameter("give query images or --coco, not both")
    if not images and coco is None:
        raise typer.BadParameter("give a query image (or --coco FILE --results OUT)")
    if batch and results is None:
        raise typer.BadParameter("several queries (or --coco) need --results FILE")
    if not batch and (scheduler or resume):
        raise typer.BadParameter(
            "runs a batch: give --results FILE",
            param_hint="--scheduler" if scheduler else "--resume",
        )
    if batch and (out is not None or explain is not None):
        raise typer.BadParameter("--out and --explain draw one query; not with --results")
    if mask is not None and (len(images) != 1 or coco is not None):
        raise typer.BadParameter("--mask belongs to one query image", param_hint="--mask")
    if images_root is not None and coco is None:
        raise typer.BadParameter("reads the --coco file's names", param_hint="--images")
    if mask_threshold is not None and mask is None and coco is None:
        raise typer.BadParameter(
            "reads --mask or --coco's mask files", param_hint="--mask-threshold"
        )
    params = match_settings(
        "batch" if batch else "match",
        top_k=top_k,
        all_exemplars=all_exemplars,
        no_mirror=no_mirror,
        refine=refine,
    )

    library = open_library(db)
    tpl, infos = candidates(
        library, template, split_names(sequence), exclude, split_names(exclude_sequence)
    )
    ids = [i.id for i in infos]
    skeleton = library.skeleton(tpl)
    with Matcher(library, params, workers=workers) as matcher:
        from gbdb.store.library import summary_rows

        rows = summary_rows(infos)
        job = _Job(matcher, ids, skeleton, seed, mask_threshold, max_people, rows)
        if batch:
            queries = (
                coco_queries(coco, images_dir=images_root)
                if coco is not None
                else image_queries(images, bbox=box)
            )
            note_self_matches(infos, [q.image_file for q in queries])
            if coco is None and background is None:
                note_joint_models(library, ids, skeleton, params)
            _batch(job, queries, results, background, as_json, scheduler, resume)
        else:
            note_self_matches(infos, images)
            if mask is None and background is None:
                note_joint_models(library, ids, skeleton, params)
            _single(job, images[0], mask, background, box, runners_up, as_json, out, explain)


def candidates(
    library,
    template: str | None,
    sequences: list[str] | None,
    exclude: list[int] | None = None,
    exclude_sequences: list[str] | None = None,
):
    """The template to match and its labelled exemplars: of ``sequences`` if given, without
    the ``exclude`` ids and the ``exclude_sequences``' exemplars.

    Returns
    -------
    template : str
    infos : list of ExemplarSummary, in id order

    Raises
    ------
    NotFoundError
        An id or sequence to exclude that no exemplar has (a typo would exclude nothing).
    InputError
        No labelled exemplar is left, or they are of several templates and none is named.
    """
    every = library.summaries()
    infos = chosen_exemplars(
        library, template=template, sequences=sequences, labelled=True, entries=every
    )
    if exclude:
        chosen_exemplars(library, ids=exclude, entries=every)
    if exclude_sequences:
        chosen_exemplars(library, sequences=exclude_sequences, entries=every)
    dropped, dropped_seqs = set(exclude or ()), set(exclude_sequences or ())
    kept = [i for i in infos if i.id not in dropped and i.sequence not in dropped_seqs]
    if not kept:
        where = f" in sequence {', '.join(sequences)}" if sequences else ""
        left = " left after the exclusions" if len(kept) < len(infos) else ""
        raise InputError(f"the database has no labelled exemplars{where}{left} to match against")
    tpl = one_template(kept, "labelled exemplars")
    return tpl, kept


def note_self_matches(infos, files) -> None:
    """One line on stderr when query images are candidates' own images.

    Such a query finds its own exemplar at a cost near zero, which says nothing about how well
    the database covers new people. The images are known by the hash of their bytes, as the
    library stores them; files that cannot be read are left to the match to report.
    """
    by_sha: dict[str, list] = {}
    for info in infos:
        by_sha.setdefault(info.image_sha256, []).append(info)
    same: list = []
    n_queries = 0
    for f in dict.fromkeys(Path(f) for f in files):
        try:
            sha = hashlib.sha256(f.read_bytes()).hexdigest()
        except OSError:
            continue
        n_queries += sha in by_sha
        same += by_sha.get(sha, [])
    if not same:
        return
    ids = sorted({i.id for i in same})
    seqs = sorted({i.sequence for i in same if i.sequence is not None})
    hint = " ".join(f"--exclude {i}" for i in ids[:3]) + (" ..." if len(ids) > 3 else "")
    if seqs:
        hint += f" (or --exclude-sequence {','.join(seqs[:3])}{',...' if len(seqs) > 3 else ''})"
    exemplars = f"exemplar {ids[0]}" if len(ids) == 1 else f"exemplars {_id_list(ids)}"
    if len(files) == 1:
        what = f"the query is the image of {exemplars}, so it will match itself"
    else:
        are, they = ("is an image", "it") if n_queries == 1 else ("are images", "they")
        what = f"{n_queries} of the queries {are} of {exemplars}, which {they} will match"
    them = "it" if len(ids) == 1 else "them"
    typer.echo(f"note: {what}; add {hint} to leave {them} out", err=True)


def note_joint_models(library, ids: list[int], skeleton, params) -> None:
    """One line on stderr when box queries will first learn the joint models
    (``gbdb.pipeline.looks``): the one slow match after the library changed."""
    if params.match.consensus.look_scale <= 0:
        return
    from gbdb.pipeline.looks import learning_seconds, looks_pending

    n = looks_pending(library, ids, skeleton)
    if n:
        typer.echo(
            f"note: learning the joint models from {n} labelled exemplars first (about "
            f"{learning_seconds(n)} s, once; gbdb reindex --ranking learns them ahead)",
            err=True,
        )


def _id_list(ids: list[int], most: int = 8) -> str:
    shown = ", ".join(map(str, ids[:most]))
    return shown + (f" and {len(ids) - most} more" if len(ids) > most else "")


@dataclass
class _Job:
    """What every query of one command shares: the matcher and the exemplars to rank."""

    matcher: object
    ids: list[int]
    skeleton: object
    seed: int
    mask_threshold: int | None = None
    max_people: int = 10
    #: The candidates' descriptor set rows, read with them: the index's keys.
    rows: object = None

    def run(self, image, name, progress: bool = False, **foreground):
        """The pose of one query; with ``progress`` a bar on stderr (a terminal only) over the
        ranking, which for a few hundred exemplars takes many seconds, most of them reading the
        exemplars for the prefilter the first time."""
        from gbdb.pipeline import estimate_pose

        return self._with_bar(estimate_pose, image, name, progress, **foreground)

    def people(self, image, name, progress: bool = False):
        """Everyone in a photo: the person detector's best proposals, each posed from its box,
        those their matches confirm.

        Raises NoPersonError when none is confirmed."""
        from gbdb.pipeline.people import estimate_people

        return self._with_bar(estimate_people, image, name, progress, max_people=self.max_people)

    def _with_bar(self, estimate, image, name, progress: bool, **kw):
        bar = StderrProgress("matching") if progress else None
        try:
            return estimate(
                self.matcher,
                image,
                self.ids,
                self.skeleton,
                name=name,
                seed=self.seed,
                progress=bar,
                index_rows=self.rows,
                **kw,
            )
        finally:
            if bar is not None:
                bar.close()


def _single(
    job: _Job, image_path, mask, background, box, runners_up, as_json, out, explain
) -> None:
    from gbdb.cli.match_text import format_match

    from gbdb import draw, imageio
    from gbdb.formats.match_document import match_document
    from gbdb.pipeline.pictures import explain_picture, result_picture

    image = imageio.load_image(image_path)
    if box is not None:
        # Before the silhouette is estimated, so a box for another image (or given as corners)
        # is named as such rather than as a failed segmentation.
        imageio.box_in_image(box, image.shape)
    m = imageio.load_mask(mask, image.shape[:2], job.mask_threshold) if mask is not None else None
    plate = imageio.load_image(background) if background is not None else None
    if m is None and plate is None and box is None:
        _photo_alone(job, image, image_path, runners_up, as_json, out, explain)
        return
    run = job.run(image, str(image_path), progress=True, mask=m, background=plate, bbox=box)
    doc = match_document(run, top_n=runners_up)
    if out is not None:
        draw.save_png(out, result_picture(run))
    if explain is not None and run.best is not None:
        draw.save_png(explain, explain_picture(run, job.matcher))
    if as_json:
        typer.echo(json.dumps(doc, indent=2))
        return
    typer.echo(format_match(doc))
    if out is not None:
        typer.echo(f"wrote {out}")
    if explain is not None:
        typer.echo(f"wrote {explain}" if run.best is not None else "nothing to explain: no match")


def _photo_alone(job: _Job, image, image_path, runners_up, as_json, out, explain) -> None:
    """A photo with no foreground: find the people, pose each, report them all."""
    from gbdb.cli.match_text import format_people

    from gbdb import draw
    from gbdb.formats.match_document import no_person_document, people_document
    from gbdb.pipeline.pictures import explain_picture, people_picture

    try:
        people = job.people(image, str(image_path), progress=True)
    except NoPersonError as exc:
        if as_json:
            size = (image.shape[1], image.shape[0])
            doc = no_person_document(str(image_path), size, job.skeleton.name, exc.proposed)
            typer.echo(json.dumps(doc))
        raise
    doc = people_document(people, top_n=runners_up)
    first = people.people[0]
    if out is not None:
        draw.save_png(out, people_picture(people))
    if explain is not None and first.run.best is not None:
        picture = explain_picture(
            first.run, job.matcher, detection=first.detection, person_score=first.score
        )
        draw.save_png(explain, picture)
    if as_json:
        typer.echo(json.dumps(doc, indent=2))
        return
    typer.echo(format_people(doc))
    if job.matcher.library.count_empty_photos() == 0:
        typer.echo(
            "note: the library holds no empty photos; if it finds people in the background, "
            "`gbdb add-empty` photos of these places with nobody in them",
            err=True,
        )
    if out is not None:
        typer.echo(f"wrote {out}")
    if explain is not None:
        typer.echo(f"wrote {explain}" if first.run.best is not None else "nothing to explain")


def _batch(
    job: _Job, queries, results: Path, background, as_json: bool, scheduler, resume: bool
) -> None:
    from gbdb import imageio
    from gbdb.batch.driver import match_batch, new_run
    from gbdb.batch.partial import PartialResults
    from gbdb.batch.records import MatchJob

    plate = imageio.load_image(background) if background is not None else None
    db = job.matcher.library.db
    spec = MatchJob(
        db_root=str(Path(db.root).absolute()),
        db_url=db.url,
        params=job.matcher.params,
        ids=tuple(job.ids),
        template=job.skeleton.name,
        seed=job.seed,
        mask_threshold=job.mask_threshold,
        max_people=job.max_people,
        background=None if background is None else str(Path(background).absolute()),
        with_docs=as_json,
        rows=None if job.rows is None else tuple(int(r) for r in job.rows),
        run=new_run(),
    )
    with cluster_client(scheduler, job.matcher.library) as client:
        partial = PartialResults(results, spec.key(queries), resume=resume)
        bar = StderrProgress("matching")
        try:
            records = match_batch(
                spec,
                queries,
                partial,
                client=client,
                matcher=job.matcher,
                skeleton=job.skeleton,
                plate=plate,
                progress=bar,
            )
        except BaseException:
            partial.close()  # kept: --resume goes on from what it holds
            raise
        finally:
            bar.close()
    entries = [e for r in records for e in r["entries"]]
    partial.finish(results, (json.dumps(entries, indent=1) + "\n").encode())
    if as_json:
        typer.echo(json.dumps([r["doc"] for r in records if r["doc"] is not None], indent=2))
        return
    for r in records:
        if r["skipped"] is not None:
            typer.echo(f"skipped {r['name']}: {r['skipped']}")
    typer.echo(
        f"wrote {len(entries)} keypoint results for {len(queries)} queries to {results} "
        f"(template {job.skeleton.name}: {', '.join(job.skeleton.joints)})"
    )
