"""The ``gbdb`` command: a thin layer over the library. Only this package prints and exits."""

from __future__ import annotations

import sys

import typer

from gbdb.errors import GbdbError

app = typer.Typer(
    name="gbdb",
    help="Exemplar database and pose estimation by rotated geometric blur.\n\n"
    "Example: gbdb init && gbdb add-exemplar person.png --mask person-mask.png",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _register() -> None:
    from gbdb.cli import demo, exemplars, io, maintenance

    maintenance.register(app)
    exemplars.register(app)
    io.register(app)
    demo.register(app)
    for optional in ("match", "evaluate", "label"):
        try:
            module = __import__(f"gbdb.cli.{optional}", fromlist=["register"])
        except ModuleNotFoundError as exc:
            if exc.name != f"gbdb.cli.{optional}":
                raise
            continue
        module.register(app)


_register()


def main(argv: list[str] | None = None) -> int:
    """Entry point: library errors become one line on stderr and exit code 1."""
    try:
        app(args=argv, prog_name="gbdb", standalone_mode=True)
    except GbdbError as exc:
        typer.echo(f"gbdb: error: {exc}", err=True)
        return 1
    except KeyboardInterrupt:
        typer.echo("gbdb: interrupted", err=True)
        return 130
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    return 0


def run() -> None:
    sys.exit(main())


if __name__ == "__main__":
    run()
