"""The command line: every command exists and has help with an example; the main flows work."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import typer
from conftest import run_cli as run
from gbdb.cli.app import app

EXPECTED_COMMANDS = [
    ["init"],
    ["add-exemplar"],
    ["list"],
    ["show"],
    ["rm"],
    ["add-empty"],
    ["list-empty"],
    ["rm-empty"],
    ["import", "coco"],
    ["export", "coco"],
    ["check"],
    ["reindex"],
    ["db", "upgrade"],
    ["demo"],
    ["match"],
    ["eval"],
    ["label"],
]


def registered_commands() -> list[list[str]]:
    """Every command and command group the typer app registers, as argument paths.

    Read from the app itself (click's ``.commands``, recursing into groups), so a command added
    without help or without an example fails the help test below.
    """
    found = []

    def walk(command, path):
        for name, sub in sorted(getattr(command, "commands", {}).items()):
            found.append([*path, name])
            walk(sub, [*path, name])

    walk(typer.main.get_command(app), [])
    return found


def test_the_expected_commands_are_registered():
    # the floor: an optional module whose registration is skipped must not shrink the help test
    registered = registered_commands()
    missing = [c for c in EXPECTED_COMMANDS if c not in registered]
    assert not missing, f"not registered: {missing}"


@pytest.mark.parametrize("command", registered_commands(), ids=" ".join)
def test_every_command_has_help_with_an_example(capsys, command):
    code, out, _ = run(capsys, *command, "--help")
    assert code == 0, f"gbdb {' '.join(command)} is missing"
    assert "Example:" in out, f"gbdb {' '.join(command)} --help has no example"
    assert len(out.split("Example:")[0].strip()) > 20


def test_top_level_help_lists_the_commands(capsys):
    code, out, _ = run(capsys, "--help")
    assert code == 0
    for command in {c[0] for c in EXPECTED_COMMANDS}:
        assert command in out


def test_usage_error_exits_2_and_library_error_exits_1(capsys, tmp_path):
    code, _, err = run(capsys, "list", "--no-such-option")
    assert code == 2
    code, _, err = run(capsys, "list", "--db", str(tmp_path / "nowhere"))
    assert code == 1
    assert err.startswith("gbdb: error:") and err.count("\n") == 1


def test_init_add_list_show_rm(capsys, tmp_path, walker_files):
    db = str(tmp_path / "db")
    assert run(capsys, "init", "--db", db)[0] == 0
    img, mask, fig = walker_files[0]
    code, out, err = run(capsys, "add-exemplar", str(img), "--mask", str(mask), "--db", db)
    assert code == 0, err
    assert "added exemplar 1" in out
    code, out, _ = run(capsys, "list", "--db", db, "--json")
    listed = json.loads(out)
    assert [e["id"] for e in listed] == [1]
    pic = tmp_path / "show.png"
    code, out, _ = run(capsys, "show", "1", "--db", db, "--out", str(pic))
    assert code == 0 and pic.stat().st_size > 1000
    assert run(capsys, "rm", "1", "--db", db, "--yes")[0] == 0
    code, out, _ = run(capsys, "list", "--db", db, "--json")
    assert json.loads(out) == []


def test_bulk_add_with_mask_pattern_reports_refusals(capsys, tmp_path, walker_files):
    db = str(tmp_path / "db")
    run(capsys, "init", "--db", db)
    folder = walker_files[0][0].parent
    # one image whose mask is missing: it is refused, the others are added
    walker_files[-1][1].unlink()
    code, out, err = run(
        capsys,
        "add-exemplar",
        str(folder),
        "--masks-like",
        "{dir}/../masks/{stem}-map.png",
        "--db",
        db,
    )
    assert code == 1
    assert f"refused: {walker_files[-1][0]}" in err
    assert f"added {len(walker_files) - 1} of {len(walker_files)}" in out
    code, out, _ = run(capsys, "list", "--db", db, "--json")
    assert len(json.loads(out)) == len(walker_files) - 1


def test_labels_file_and_show_json(capsys, tmp_path, walker_files):
    db = str(tmp_path / "db")
    run(capsys, "init", "--db", db)
    img, mask, fig = walker_files[0]
    labels = {
        "format": "gbdb-labels",
        "version": 1,
        "joints": [
            {
                "name": "head",
                "visibility": "visible",
                "x": float(fig.joints[0, 0]),
                "y": float(fig.joints[0, 1]),
            },
            {"name": "left_knee", "visibility": "absent"},
        ],
    }
    lf = tmp_path / "labels.json"
    lf.write_text(json.dumps(labels))
    code, _, err = run(
        capsys, "add-exemplar", str(img), "--mask", str(mask), "--labels", str(lf), "--db", db
    )
    assert code == 0, err
    code, out, _ = run(capsys, "show", "1", "--db", db, "--json")
    shown = json.loads(out)
    assert {j["name"]: j["visibility"] for j in shown["joints"]} == {
        "head": "visible",
        "left_knee": "absent",
    }


def test_db_default_location_is_gbdb_data(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("GBDB_DB", raising=False)
    assert run(capsys, "init")[0] == 0
    assert (tmp_path / "gbdb-data" / "gbdb.json").is_file()
    monkeypatch.setenv("GBDB_DB", str(tmp_path / "other"))
    assert run(capsys, "init")[0] == 0
    assert (tmp_path / "other" / "gbdb.json").is_file()


def test_gbdb_script_runs_as_a_process(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "gbdb.cli.app", "list", "--db", str(tmp_path / "x")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 1
    assert proc.stderr.startswith("gbdb: error:")


def _registered(group=None, path=()):
    """Every command the gbdb app registers, as its words (``["import", "coco"]``)."""
    import typer
    from gbdb.cli.app import app

    group = typer.main.get_command(app) if group is None else group
    for name, cmd in sorted(group.commands.items()):
        if getattr(cmd, "commands", None):
            yield from _registered(cmd, (*path, name))
        else:
            yield [*path, name]


#: The path pattern fields of --masks-like and --labels: braces that are the syntax itself.
PATTERN_FIELDS = ("{dir}", "{stem}", "{name}", "{ext}")


def test_the_expected_commands_are_the_registered_ones():
    assert sorted(_registered()) == sorted(EXPECTED_COMMANDS)


@pytest.mark.parametrize("command", list(_registered()), ids=" ".join)
def test_help_renders_flags_bare_and_fits_80_columns(capsys, monkeypatch, command):
    monkeypatch.setenv("COLUMNS", "80")
    code, out, _ = run(capsys, *command, "--help")
    assert code == 0
    assert "<bool>" not in out
    braces = out
    for field in PATTERN_FIELDS:
        braces = braces.replace(field, "")
    assert "{" not in braces, [ln for ln in out.splitlines() if "{" in ln]
    long = [ln for ln in out.splitlines() if len(ln) > 80]
    assert not long, long
    # Arguments are named by a metavar in capitals, required ones without brackets.
    usage = out.splitlines()[0]
    assert usage.startswith(f"Usage: gbdb {' '.join(command)} [OPTIONS]")
    assert usage.split("[OPTIONS]")[1].upper() == usage.split("[OPTIONS]")[1]


def test_a_flag_is_shown_and_taken_as_a_flag(capsys, monkeypatch, tmp_path):
    monkeypatch.setenv("COLUMNS", "80")
    _, out, _ = run(capsys, "list", "--help")
    assert any(ln.split()[:2] == ["--json", "JSON"] for ln in out.splitlines())
    assert run(capsys, "list", "--db", str(tmp_path / "x"), "--json", "true")[0] == 2
