"""The wheel installs cleanly into a fresh venv, ships the migrations and no top-level `cli`."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import venv
import zipfile

import pytest
from conftest import REPO

pytestmark = pytest.mark.slow


def test_wheel_installs_and_runs_offline(tmp_path):
    dist = tmp_path / "dist"
    build = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            str(REPO),
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "-w",
            str(dist),
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert build.returncode == 0, build.stderr[-2000:]
    wheel = next(dist.glob("gbdb-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    assert "gbdb/migrations/env.py" in names
    assert any(n.startswith("gbdb/migrations/versions/0001") for n in names)
    assert "gbdb/cli/app.py" in names
    assert "gbdb/skeletons/default14.toml" in names
    assert not any(n.startswith("cli/") or n.startswith("migrations/") for n in names)

    env_dir = tmp_path / "venv"
    venv.EnvBuilder(system_site_packages=True, with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    # A venv made from inside another venv does not see the outer one's packages: point it there.
    site = subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    if sys.prefix != sys.base_prefix:
        with open(os.path.join(site, "outer.pth"), "w") as fh:
            fh.write(sysconfig.get_paths()["purelib"] + "\n")
    inst = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(py),
            "install",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            str(wheel),
        ],
        capture_output=True,
        text=True,
    )
    if inst.returncode != 0 and "no such option: --python" in inst.stderr:
        inst = subprocess.run(
            [
                sys.executable,
                "-m",
                "pip",
                "install",
                "--no-deps",
                "--no-index",
                "--target",
                site,
                str(wheel),
            ],
            capture_output=True,
            text=True,
        )
    assert inst.returncode == 0, inst.stderr[-2000:]
    where = subprocess.run(
        [
            str(py),
            "-c",
            "import gbdb, gbdb.cli, gbdb.migrations; print(gbdb.__file__); "
            "import importlib.util as u; print(u.find_spec('cli'))",
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert where.returncode == 0, where.stderr
    first, second = where.stdout.splitlines()
    assert first.startswith(site), f"gbdb imported from {first}, not the fresh venv"
    assert second == "None", "a top-level module named cli was installed"
    gbdb_bin = env_dir / "bin" / "gbdb"
    assert gbdb_bin.exists()
    helped = subprocess.run([str(gbdb_bin), "--help"], capture_output=True, text=True, cwd=tmp_path)
    assert helped.returncode == 0 and "add-exemplar" in helped.stdout
    init = subprocess.run(
        [str(gbdb_bin), "init", "--db", str(tmp_path / "db")],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert init.returncode == 0, init.stderr
    assert (tmp_path / "db" / "catalog.sqlite").is_file()
