"""``gbdb init``, ``gbdb check``, ``gbdb reindex`` and ``gbdb db upgrade``."""

from __future__ import annotations

from typing import Annotated

import typer
from gbdb.cli.common import DbOption, Progress, add_command, command_group, db_path, open_library

from gbdb.store.database import Database, init_database


def register(app: typer.Typer) -> None:
    add_command(app, "init", init)
    add_command(app, "check", check)
    add_command(app, "reindex", reindex)
    dbapp = command_group("Catalog schema maintenance.\n\nExample: gbdb db upgrade --db team-db")
    add_command(dbapp, "upgrade", upgrade)
    app.add_typer(dbapp, name="db")


def init(db: DbOption = None) -> None:
    """Create a database folder (or bring an existing one's schema up to date).

    \b
    Example: gbdb init --db my-exemplars
    """
    path = db_path(db)
    database = init_database(path)
    typer.echo(f"database ready at {path} (schema {database.current_revision()})")


def check(
    db: DbOption = None,
    repair: Annotated[
        bool,
        typer.Option(
            "--repair",
            help="Move half-written files to quarantine/ and recompute missing descriptors.",
        ),
    ] = False,
) -> None:
    """Verify that every exemplar has its files and no file is left over.

    \b
    Example: gbdb check --repair
    """
    from gbdb import pipeline

    lib = open_library(db)
    report = pipeline.check(lib, repair=repair)
    for line in report.damaged:
        typer.echo(f"damaged: {line}")
    for path in report.orphans:
        typer.echo(f"orphan: {path}")
    for ex in report.missing_descriptors:
        typer.echo(f"missing descriptors: exemplar {ex}")
    for line in report.index:
        typer.echo(f"index: {line}")
    for line in report.repaired:
        typer.echo(f"repaired: {line}")
    if report.ok:
        empties = f", {report.empty_photos} empty photos" if report.empty_photos else ""
        typer.echo(f"ok: {report.exemplars} exemplars{empties}, consistent")
    else:
        typer.echo(
            "problems found"
            + ("" if repair else "; `gbdb check --repair` fixes orphans and the index")
        )
        raise typer.Exit(1)


def reindex(
    db: DbOption = None,
    force: Annotated[bool, typer.Option("--force", help="Recompute even up-to-date ones.")] = False,
    index: Annotated[
        bool,
        typer.Option(
            "--index",
            help="Also rebuild the retrieval index from the descriptor files (a new "
            "vocabulary, every exemplar's vector, the snapshot).",
        ),
    ] = False,
    ranking: Annotated[
        bool,
        typer.Option(
            "--ranking",
            help="Also learn the joint models that weigh a box query's consensus, from each "
            "template's labelled exemplars, where they are not stored yet (else the first "
            "box match after exemplars or their labels change learns them: about 20 s for "
            "1000).",
        ),
    ] = False,
) -> None:
    """Recompute descriptors of exemplars whose descriptors use other parameters (resumable).

    \b
    Example: gbdb reindex --index --ranking
    """
    from gbdb import pipeline

    lib = open_library(db)
    todo = len(lib.needs_descriptors(force))
    bar = Progress("reindexing", todo)
    try:
        n = pipeline.reindex(lib, progress=bar, force=force)
    finally:
        bar.close()
    typer.echo(f"reindexed {n} exemplars (descriptor parameters {lib.param_hash})")
    if index:
        n = lib.index.rebuild()
        typer.echo(f"rebuilt the retrieval index: {n} exemplars")
    if ranking:
        from gbdb.matching.joint_looks import MIN_TRAINING_EXEMPLARS
        from gbdb.pipeline.looks import prepare_joint_looks

        for r in prepare_joint_looks(lib):
            if r.state == "too few":
                typer.echo(
                    f"joint models ({r.template}): {r.teachers} labelled exemplars, fewer than "
                    f"{MIN_TRAINING_EXEMPLARS}: its box queries go without"
                )
            elif r.state == "learnt":
                typer.echo(
                    f"joint models ({r.template}): learnt from {r.teachers} labelled "
                    f"exemplars in {r.seconds:.1f} s"
                )
            else:
                typer.echo(f"joint models ({r.template}): up to date ({r.teachers} exemplars)")


def upgrade(db: DbOption = None) -> None:
    """Apply schema migrations to the catalog; your data is kept.

    \b
    Example: gbdb db upgrade --db my-exemplars
    """
    from gbdb import pipeline

    database = Database(db_path(db), check_schema=False)
    before, after = database.upgrade()
    if before == after:
        typer.echo(f"already at the current schema ({after})")
    else:
        typer.echo(f"upgraded the catalog from {before or 'empty'} to {after}")
    lib = open_library(db)
    bar = Progress("storing shapes", lib.count())
    try:
        n = pipeline.store_shapes(lib, progress=bar)
    finally:
        bar.close()
    if n:
        typer.echo(f"stored the silhouette shapes of {n} exemplars with their descriptors")
    built = lib.index.refresh(wait=True)
    if lib.index.complete_shapes():
        built = True
    if built:
        typer.echo("built the retrieval index")
