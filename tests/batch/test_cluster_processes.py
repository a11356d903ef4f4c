"""The worked example of docs/cluster.md, run as its lines say: ``dask scheduler`` and two
``dask worker`` processes on loopback, a PostgreSQL catalog; and a worker process killed in the
middle of a batch of 30 queries, after which the results are complete and the same."""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from batch_support import FAST, assert_same, write_people, write_queries
from conftest import REPO, skip_or_fail

pytestmark = pytest.mark.slow  # about a minute: three batches of 30 queries and an evaluation

N_QUERIES = 30


def example_lines() -> list[str]:
    """The shell lines of the worked example in docs/cluster.md, comments dropped."""
    text = (REPO / "docs" / "cluster.md").read_text()
    section = text.split("## A worked example", 1)[1]
    block = re.search(r"```sh\n(.*?)```", section, re.S).group(1)
    return [ln.strip() for ln in block.splitlines() if ln.strip() and not ln.startswith("#")]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def gbdb(*args, env, check=True, **kw):
    """``gbdb ARGS`` as its own process (the console script's module)."""
    cmd = [sys.executable, "-m", "gbdb.cli.app", *map(str, args)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600, **kw)
    if check:
        assert out.returncode == 0, out.stderr[-3000:]
    return out


class Example:
    """The worked example's processes and files."""

    def __init__(self, root: Path, url: str):
        self.root = root
        self.port = free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.people = write_people(root / "people", 12)
        self.queries = write_queries(root / "queries", N_QUERIES)
        self.results = root / "out" / "results.json"
        # What the example calls machines and shared paths, on this machine.
        self.substitutions = {
            "postgresql://gbdb@dbhost/gbdb": url,
            "/shared/gbdb-data": str(root / "db"),
            "/shared/people/people.json": str(self.people),
            "/shared/queries/queries.json": str(self.queries),
            "/shared/out/results.json": str(self.results),
            "tcp://head:8786": self.address,
            "--host head": "--host 127.0.0.1",
            "--port 8786": f"--port {self.port}",
        }
        self.env = dict(os.environ)
        self.env.pop("GBDB_DATABASE_URL", None)
        self.services: list[subprocess.Popen] = []
        self.workers: list[subprocess.Popen] = []
        self.outputs: dict[str, subprocess.CompletedProcess] = {}
        dask = Path(sys.executable).with_name("dask")
        if not dask.exists():
            skip_or_fail("the dask command is not installed (pip install '.[cluster]')")
        self.dask = str(dask)

    def line(self, text: str) -> list[str]:
        for old, new in self.substitutions.items():
            text = text.replace(old, new)
        return shlex.split(text)

    def run(self) -> None:
        lines = example_lines()
        assert any(ln.startswith("pip install 'gbdb[cluster") for ln in lines)
        for text in lines:
            words = self.line(text)
            if words[0] == "pip":
                continue  # installed already: the tests run in that environment
            if words[0] == "export":
                name, _, value = words[1].partition("=")
                self.env[name] = value
            elif words[:2] == ["dask", "scheduler"]:
                self.services.append(self.start([self.dask, *words[1:]]))
                self.wait_for_port()
            elif words[:2] == ["dask", "worker"]:
                for _ in range(2):  # "on each of the two worker machines"
                    self.workers.append(self.start([self.dask, *words[1:]]))
                self.wait_for_workers(2)
            elif words[0] == "gbdb":
                args = words[1:]
                if args[0] in ("match", "eval"):
                    args += FAST
                self.outputs[args[0]] = gbdb(*args, env=self.env)
            else:
                raise AssertionError(f"the worked example has a line the test cannot run: {text}")

    def start(self, cmd) -> subprocess.Popen:
        name = self.root / f"service-{len(self.services) + len(self.workers)}.log"
        with open(name, "w") as log:  # the child keeps its own descriptor
            return subprocess.Popen(
                cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
            )

    def wait_for_port(self, timeout: float = 60) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", self.port)) == 0:
                    return
            time.sleep(0.2)
        raise AssertionError("the scheduler did not start")

    def wait_for_workers(self, n: int) -> None:
        from distributed import Client

        with Client(self.address, set_as_default=False, timeout=60) as client:
            client.wait_for_workers(n, timeout=120)

    def worker_processes(self) -> list[int]:
        """The PIDs of the processes that run tasks: each ``dask worker``'s nanny's spawned
        child (not multiprocessing's resource tracker beside it)."""
        import psutil

        pids = []
        for w in self.workers:
            for child in psutil.Process(w.pid).children(recursive=True):
                if "spawn_main" in " ".join(child.cmdline()):
                    pids.append(child.pid)
        return pids

    def stop(self) -> None:
        for proc in self.workers + self.services:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in self.workers + self.services:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


@pytest.fixture(scope="module")
def example(tmp_path_factory, postgres_server):
    try:
        import distributed  # noqa: F401
    except ImportError:
        skip_or_fail("Dask's distributed is not installed (pip install '.[cluster]')")
    root = tmp_path_factory.mktemp("worked-example")
    url = postgres_server.new_database(f"gbdb_worked_example_{os.getpid()}")
    ex = Example(root, url)
    try:
        ex.run()
        # The same batch with this machine's own pool, for the comparisons.
        local_env = dict(ex.env)
        local_env.pop("GBDB_SCHEDULER")
        ex.local = root / "local.json"
        gbdb(
            "match", "--coco", ex.queries, "--results", ex.local, "--workers", "2", *FAST,
            env=local_env,
        )  # fmt: skip
        yield ex
    finally:
        ex.stop()


def test_the_worked_example_imports_matches_and_evaluates(example):
    out = example.outputs
    assert "imported 12 exemplars" in out["import"].stdout
    results = json.loads(example.results.read_text())
    assert [e["image_id"] for e in results] == [10 + k for k in range(N_QUERIES)]
    assert_same(results, json.loads(example.local.read_text()))
    assert "queries: 12" in out["eval"].stdout and "mean" in out["eval"].stdout
    assert not example.results.with_name("results.json.partial.jsonl").exists()


def test_a_worker_killed_mid_batch_has_its_tasks_rerun(example):
    out = example.root / "out" / "again.json"
    partial = out.with_name(out.name + ".partial.jsonl")
    cmd = [sys.executable, "-m", "gbdb.cli.app", "match", "--coco", str(example.queries)]
    batch = subprocess.Popen(
        [*cmd, "--results", str(out), *FAST],
        env=example.env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    victims = example.worker_processes()
    assert len(victims) == 2
    end = time.monotonic() + 300
    done = 0
    while time.monotonic() < end and batch.poll() is None:
        done = max(0, len(partial.read_text().splitlines()) - 1) if partial.exists() else 0
        if done >= 1:
            break
        time.sleep(0.05)
    assert 0 < done < N_QUERIES, f"the batch was not under way ({done} queries done)"
    os.kill(victims[0], signal.SIGKILL)
    stdout, stderr = batch.communicate(timeout=600)
    assert batch.returncode == 0, stderr[-3000:]
    assert f"for {N_QUERIES} queries" in stdout
    import psutil

    assert not psutil.pid_exists(victims[0]) or psutil.Process(victims[0]).status() == "zombie"
    # The scheduler saw the worker go while the batch ran (its nanny starts a new one).
    assert "Remove worker" in (example.root / "service-0.log").read_text()
    results = json.loads(out.read_text())
    assert len(results) == N_QUERIES
    assert_same(results, json.loads(example.local.read_text()))
