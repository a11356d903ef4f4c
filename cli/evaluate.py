"""``gbdb eval``: the paper's evaluation protocol on a labelled database."""

from __future__ import annotations

import json
from typing import Annotated

import typer
from gbdb.cli.cluster import SchedulerOption, cluster_client
from gbdb.cli.common import (
    DEFAULT_WORKERS,
    AllExemplarsOption,
    DbOption,
    ExemplarSequenceOption,
    NoMirrorOption,
    QuerySequenceOption,
    RefineOption,
    TemplateOption,
    TopKOption,
    WorkersOption,
    add_command,
    chosen_exemplars,
    match_settings,
    one_template,
    open_library,
    split_names,
)

from gbdb.errors import InputError


def register(app: typer.Typer) -> None:
    add_command(app, "eval", evaluate_command)


def evaluate_command(
    db: DbOption = None,
    per_sequence: Annotated[
        int, typer.Option("--per-sequence", metavar="N", help="Exemplar frames per other sequence.")
    ] = 8,
    sequences: Annotated[
        int, typer.Option(metavar="N", help="Other sequences drawn per query.")
    ] = 7,
    all_others: Annotated[
        bool,
        typer.Option("--all", help="Every image of another sequence is an exemplar (PARSE)."),
    ] = False,
    template: TemplateOption = None,
    sequence: QuerySequenceOption = None,
    exemplar_sequence: ExemplarSequenceOption = None,
    seed: Annotated[
        int, typer.Option(metavar="N", help="Seed of the exemplar draw and the matching.")
    ] = 0,
    draws: Annotated[
        int,
        typer.Option(
            metavar="N",
            help="Exemplar draws to pool, seeds --seed, --seed + 1, ...: one draw's mean moves "
            "with its seed by tenths of a pixel.",
        ),
    ] = 1,
    as_json: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
    foreground: Annotated[
        str,
        typer.Option(
            metavar="KIND",
            help="Query foreground: mask (the stored silhouette), box (GrabCut from the "
            "person's box enlarged by 10 %), detect (the photo alone: the person detector, "
            "learnt from the other sequences' exemplars, finds the box) or none.",
        ),
    ] = "mask",
    workers: WorkersOption = DEFAULT_WORKERS,
    top_k: TopKOption = None,
    all_exemplars: AllExemplarsOption = False,
    max_queries: Annotated[
        int | None, typer.Option("--max-queries", metavar="N", help="Stop after this many queries.")
    ] = None,
    side_swap: Annotated[
        bool | None,
        typer.Option(
            "--side-swap/--no-side-swap",
            help="Score each image under the better of its two side assignments "
            "(default: on for templates whose sides are not left/right).",
            show_default=False,
        ),
    ] = None,
    detector_folds: Annotated[
        int | None,
        typer.Option(
            "--detector-folds",
            metavar="N",
            help="With --foreground detect: deal the sequences into N folds; each query's "
            "detector learns from the other folds (one detector a fold, not a sequence: for "
            "data sets whose every photo is its own sequence).",
        ),
    ] = None,
    look_folds: Annotated[
        int,
        typer.Option(
            "--look-folds",
            metavar="N",
            help="With --foreground box or detect: cut the sorted sequences into N "
            "contiguous blocks; each query's joint models learn from the other blocks (for "
            "LSP, 2 keeps the report half's models to the tuning half).",
        ),
    ] = 2,
    no_mirror: NoMirrorOption = False,
    refine: RefineOption = None,
    scheduler: SchedulerOption = None,
) -> None:
    """Run the paper's evaluation protocol (Chen et al.) and print the error table.

    Each labelled exemplar in turn is the query, matched against min(per-sequence, length)
    frames of each of --sequences seeded random other sequences (never its own). The table
    gives per joint group the mean and standard deviation of the error in pixels (the paper's
    Table 1), the mean as a percentage of the person's height, PCK at 0.05 and 0.1 of the
    height, and a bootstrap 95 % interval of the mean.

    \b
    Example: gbdb eval --db tud-db --per-sequence 8 --sequences 7 --max-queries 20
    """
    from gbdb.cli.match import StderrProgress

    from gbdb.evaluate import FOREGROUNDS, EvalConfig, evaluate_draws

    if foreground not in FOREGROUNDS:
        raise typer.BadParameter(
            f"{foreground!r} is not one of {', '.join(FOREGROUNDS)}", param_hint="--foreground"
        )
    for name, value in (("--per-sequence", per_sequence), ("--sequences", sequences)):
        if value < 1:
            raise typer.BadParameter("must be at least 1", param_hint=name)
    if workers < 1:
        raise typer.BadParameter("must be at least 1", param_hint="--workers")
    if draws < 1:
        raise typer.BadParameter("must be at least 1", param_hint="--draws")
    if max_queries is not None and max_queries < 1:
        raise typer.BadParameter("must be at least 1", param_hint="--max-queries")
    if detector_folds is not None and detector_folds < 2:
        raise typer.BadParameter("must be at least 2", param_hint="--detector-folds")
    if look_folds < 2:
        raise typer.BadParameter("must be at least 2", param_hint="--look-folds")
    params = match_settings(
        "eval", top_k=top_k, all_exemplars=all_exemplars, no_mirror=no_mirror, refine=refine
    )
    cfg = EvalConfig(
        per_sequence=per_sequence,
        sequences=sequences,
        all_others=all_others,
        queries=split_names(sequence),
        exemplar_sequences=split_names(exemplar_sequence),
        template=template,
        seed=seed,
        side_swap=side_swap,
        foreground=foreground,
        workers=workers,
        max_queries=max_queries,
        detector_folds=detector_folds,
        look_folds=look_folds,
    )
    library = open_library(db)
    labelled = chosen_exemplars(library, template=template, labelled=True)
    if not labelled:
        raise InputError("the database has no labelled exemplars to evaluate")
    one_template(labelled, "labelled exemplars")
    with cluster_client(scheduler, library) as client:
        run_queries = None
        if client is not None:
            from pathlib import Path

            from gbdb.batch.driver import eval_runner

            run_queries = eval_runner(client, str(Path(library.db.root).absolute()), library.db.url)
        bar = StderrProgress("evaluating")
        try:
            report = evaluate_draws(
                library, cfg, params, draws, progress=bar, run_queries=run_queries
            )
        finally:
            bar.close()
    if as_json:
        typer.echo(json.dumps(report.to_dict(), indent=2))
        return
    typer.echo(format_report(report))


def format_report(report) -> str:
    """The evaluation's text: what was run, the table, and how it was scored."""
    import numpy as np

    from gbdb.evaluate import FOUND_IOU, format_table

    cfg = report.config
    n = len(report.outcomes)
    counts = [len(o.exemplar_ids) for o in report.outcomes]
    failed = [o for o in report.outcomes if o.best_exemplar is None]
    if cfg.all_others:
        protocol = "every image of another sequence is an exemplar (--all)"
    else:
        seeds = (
            f"seeds {report.draws[0][0]}-{report.draws[-1][0]}"
            if report.draws
            else f"seed {cfg.seed}"
        )
        protocol = (
            f"up to {cfg.per_sequence} frames from each of {cfg.sequences} random other "
            f"sequences ({seeds})"
        )
    lines = [
        f"queries: {n}; exemplars per query: {protocol}",
        f"exemplars per query, as drawn: mean {np.mean(counts):.1f} "
        f"(min {min(counts)}, max {max(counts)})"
        if counts
        else "exemplars per query: none",
        f"query foreground: {cfg.foreground}; refinement: {report.refinement}; "
        f"{report.seconds:.1f} s ({report.seconds / max(n, 1):.2f} s per query)",
    ]
    if cfg.side_swap:
        swapped = sum(o.swapped for o in report.outcomes)
        lines.append(
            "side-swap scoring: each image scored under the better of its two side "
            f"assignments (the template's sides are not left/right); swapped in {swapped} of {n}"
        )
    found = report.found()
    if found is not None:
        lines.append(
            f"photo alone: the labelled person found (a detection at IoU >= {FOUND_IOU} with "
            f"their box, confirmed by its match) in {found[0]} of {found[1]}; the others "
            "scored by the first confirmed proposal's pose, or with none, the best one's"
        )
    rho = report.confidence_spearman()
    if rho is not None:
        lines.append(
            f"joint confidence against error: Spearman {rho[0]:+.2f} over {rho[1]} joints "
            "(negative: the confident joints are the good ones)"
        )
    if report.draws:
        means = np.array([m for _, m in report.draws])
        each = ", ".join(f"{m:.2f}" for m in means)
        lines.append(
            f"{len(means)} exemplar draws pooled, each query once per draw; mean per draw "
            f"{each} px (spread {means.std(ddof=1):.2f} px)"
        )
    lines.append("")
    lines.append(format_table(report))
    lines.append("(errors in pixels; % H: of the person's height; PCK: share within 0.05 / 0.1 H;")
    lines.append(" PCK.2T: within 0.2 of the torso, left shoulder to right hip; strict: the mean")
    lines.append(" with the sides as labelled)")
    for o in failed:
        lines.append(f"query {o.query_id}: not scored ({o.reason})")
    return "\n".join(lines)
