"""The ``gbdb`` command: a thin layer over the library. Only this package prints and exits."""

from __future__ import annotations

import os
import sys

# gbdb's matrices are small: one BLAS thread is faster than several fighting over the cores the
# worker processes already use. Set before numpy loads; the user's own setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import typer  # noqa: E402
from gbdb.cli.common import HELP_SETTINGS  # noqa: E402

from gbdb.errors import GbdbError  # noqa: E402

app = typer.Typer(
    name="gbdb",
    help="Exemplar database and pose estimation by rotated geometric blur.\n\n"
    "Example: gbdb init && gbdb add-exemplar person.png --mask person-mask.png",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    rich_markup_mode=None,
    context_settings=HELP_SETTINGS,
)


def _register() -> None:
    from gbdb.cli import demo, empty, evaluate, exemplars, io, label, maintenance, match

    for module in (maintenance, exemplars, empty, io, demo, match, evaluate, label):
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
