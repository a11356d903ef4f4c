"""The ``--scheduler`` option of the commands that can run on a Dask cluster (match, eval,
import coco), and the client they open."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Annotated

import typer

SchedulerOption = Annotated[
    str | None,
    typer.Option(
        "--scheduler",
        metavar="ADDRESS",
        help="Run on the Dask scheduler at this address (tcp://HOST:8786; needs "
        "pip install 'gbdb[cluster]', and a PostgreSQL catalog unless the scheduler is on "
        "this machine; see docs/cluster.md). Default: this machine's processes.",
        envvar="GBDB_SCHEDULER",
        show_envvar=True,
    ),
]


@contextmanager
def cluster_client(address: str | None, library):
    """A Dask client of ``address`` for a command on ``library``, or None without one.

    The address and the catalog are checked before the scheduler is asked, so a malformed
    address or a SQLite catalog with a remote scheduler is one line and nothing else happens.
    """
    if not address:
        yield None
        return
    from gbdb.batch import cluster

    cluster.check_address(address)
    cluster.check_catalog(address, library.db.url)
    client = cluster.connect(address)
    try:
        yield client
    finally:
        client.close()
