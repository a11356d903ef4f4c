"""Submitting a batch to a Dask distributed scheduler: the address checked, the catalog checked
against it, chunks submitted and gathered as they finish.

Dask is imported here, inside the functions, and only when a command names a scheduler: the
local process pool stays the default and needs no Dask at all.

Why futures and ``as_completed`` (not ``dask.bag`` or delayed graphs): a batch is a flat list of
independent chunks whose results are wanted one by one as they finish (a progress bar, the
partial file an interrupted batch resumes from), and the scheduler reruns a chunk whose worker
died, which is all the fault tolerance a batch of pure tasks needs.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Callable, Iterable, Iterator

from gbdb.errors import GbdbError, InputError

#: Environment variable that names the scheduler when ``--scheduler`` is not given.
SCHEDULER_ENV = "GBDB_SCHEDULER"
#: Seconds to wait for the scheduler to answer before giving up.
CONNECT_TIMEOUT = 20


def scheduler_host(address: str) -> tuple[str, str]:
    """The protocol and host of a scheduler address (``tcp://10.0.0.5:8786``, ``[::1]:8786``,
    ``localhost:8786``, ``inproc://...``); the protocol is ``tcp`` when none is written."""
    proto, sep, rest = address.strip().partition("://")
    if not sep:
        proto, rest = "tcp", address.strip()
    rest = rest.partition("/")[0]  # inproc://host/pid/n
    if rest.startswith("["):  # [IPv6]:port
        return proto, rest[1:].partition("]")[0]
    if rest.count(":") > 1:  # a bare IPv6 address, no port
        return proto, rest
    return proto, rest.partition(":")[0]


#: The protocols of Dask's communication layer a scheduler address may name.
PROTOCOLS = ("tcp", "tls", "inproc", "ws", "wss", "ucx")


def check_address(address: str) -> None:
    """Refuse an address Dask could not parse, before a client is made of it (a client made of
    a malformed address fails, then waits at exit to close what it never opened).

    Raises
    ------
    InputError
        An unknown protocol, no host, or a port that is not a number.
    """
    proto, host = scheduler_host(address)
    text = address.strip()
    rest = (text.partition("://")[2] if "://" in text else text).partition("/")[0]
    if rest.startswith("["):  # [IPv6]:port
        port = rest.partition("]")[2].removeprefix(":")
    elif rest.count(":") == 1:  # host:port (a bare IPv6 address has no port)
        port = rest.partition(":")[2]
    else:
        port = ""
    bad = proto not in PROTOCOLS or (not host and proto != "inproc")
    if bad or (port and not port.isdigit()):
        raise InputError(
            f"--scheduler: {address!r} is not a scheduler address like tcp://HOST:8786"
        )


def is_local_scheduler(address: str) -> bool:
    """Whether every worker of this scheduler runs on this machine: an in-process scheduler or
    one on a loopback address (127.x, ``localhost``, ``::1``), as a ``LocalCluster`` is."""
    proto, host = scheduler_host(address)
    if proto == "inproc":
        return True
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_catalog(address: str, db_url: str) -> None:
    """Refuse a catalog the cluster's workers cannot share.

    A SQLite catalog is one file whose locks hold on one machine (and not over network file
    systems), so it serves only a scheduler whose workers all run here.

    Raises
    ------
    InputError
        A SQLite catalog with a scheduler that is not on this machine.
    """
    if db_url.startswith("sqlite") and not is_local_scheduler(address):
        raise InputError(
            f"the scheduler {address} is not on this machine and workers elsewhere cannot "
            "share a SQLite catalog: use a PostgreSQL catalog (GBDB_DATABASE_URL, see "
            "docs/cluster.md)"
        )


def connect(address: str):
    """A Dask client of the scheduler at ``address``.

    Raises
    ------
    GbdbError
        Dask is not installed, or the scheduler does not answer.
    """
    try:
        from distributed import Client
    except ImportError:
        raise GbdbError(
            "--scheduler needs Dask's distributed scheduler: pip install 'gbdb[cluster]'"
        ) from None
    try:
        return Client(address, timeout=CONNECT_TIMEOUT, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise GbdbError(f"cannot reach the Dask scheduler at {address}: {exc}") from None


def share(client, value):
    """``value`` sent once to every worker; the future to hand tasks instead of the value, so
    each task carries only its own chunk."""
    return client.scatter(value, broadcast=True, hash=False)


def run_tasks(
    client,
    task: Callable,
    items: Iterable,
    *shared,
    window: int | None = None,
) -> Iterator[tuple[int, object]]:
    """``task(*shared, item)`` for every item on the cluster; yields ``(k, result)`` as each
    finishes, ``k`` the item's place in ``items``.

    Parameters
    ----------
    client : distributed.Client
    task : a function importable on the workers
    items : the chunks (read lazily when ``window`` is set)
    shared : futures of :func:`share`, or small values, given to every task
    window : at most so many tasks in flight (their inputs and results held here); None: all

    Raises
    ------
    GbdbError
        A task failed on every worker the scheduler tried (``distributed.KilledWorker``).
    """
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    source = iter(enumerate(items))
    place: dict = {}  # future key -> (item's place, future), the tasks in flight

    def submit_next(done) -> bool:
        for k, item in source:
            fut = client.submit(task, *shared, item, pure=False)
            place[fut.key] = (k, fut)
            done.add(fut)
            return True
        return False

    pending = as_completed(loop=client.loop)
    limit = window if window is not None else float("inf")
    n = 0
    while n < limit and submit_next(pending):
        n += 1
    try:
        for fut in pending:
            try:
                result = fut.result()
            except KilledWorker as exc:
                raise GbdbError(f"a batch task killed every worker that ran it: {exc}") from None
            k, _ = place.pop(fut.key)
            fut.release()
            if window is not None:
                submit_next(pending)
            yield k, result
    finally:
        # Interrupted (ctrl-c, an error here): the tasks still queued are of no use to anyone.
        if place:
            client.cancel([fut for _, fut in place.values()])
