"""The package's imports follow the flow of data (``docs/architecture.md``): every import of a
gbdb module, at the top of a file or inside a function, goes down the table below or stays
within its own layer. An arrow anywhere else fails here, naming the file, line and import."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Modules of the core: they import nothing above them (only each other).
CORE = {
    "gbdb",
    "gbdb.errors",
    "gbdb.params",
    "gbdb.skeleton",
    "gbdb.imageio",
    "gbdb.fileio",
    "gbdb.joints",
    "gbdb.featureset",
    "gbdb.silhouette",
    "gbdb.synth",
    "gbdb.rle",
    "gbdb.labels_json",
    "gbdb.codebook",
    "gbdb.sequences",
}

#: Layer -> the layers it may import (itself and the core always).
ALLOWED = {
    "cli": {
        "cli",
        "batch",
        "pipeline",
        "evaluate",
        "label",
        "formats",
        "demo",
        "matching",
        "segmentation",
        "features",
        "store",
        "draw",
        "migrations",
    },
    "batch": {
        "pipeline",
        "evaluate",
        "formats",
        "matching",
        "segmentation",
        "features",
        "store",
        "draw",
    },
    "pipeline": {"matching", "segmentation", "features", "store", "draw"},
    "evaluate": {"pipeline", "matching", "segmentation", "features", "store", "draw"},
    "label": {"pipeline", "matching", "segmentation", "features", "store", "draw"},
    "formats": {"pipeline", "matching", "segmentation", "features", "store", "draw"},
    "demo": {"pipeline", "matching", "segmentation", "features", "store", "draw"},
    "matching": {"features"},
    "segmentation": {"features"},
    "features": set(),
    "draw": set(),
    "store": set(),
    "migrations": {"store"},
    "core": set(),
}


def layer_of(module: str) -> str:
    """The layer of a dotted gbdb module name."""
    if module in CORE:
        return "core"
    parts = module.split(".")
    assert parts[0] == "gbdb", module
    name = parts[1]
    if name in ALLOWED:
        return name
    raise AssertionError(f"{module}: not in the layer table; add it to CORE or a layer")


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[0] in ("cli", "migrations"):  # installed as gbdb.cli and gbdb.migrations
        parts = ["gbdb", *parts]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def gbdb_imports(path: Path, module: str | None = None) -> list[tuple[int, str]]:
    """(line, module) of every gbdb import in a file, in functions too; ``from gbdb import x``
    counts as the submodule ``gbdb.x`` when there is one. ``module`` names the file's own
    module (default: from its place in the checkout)."""
    tree = ast.parse(path.read_text(), str(path))
    name = module or module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "gbdb"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "gbdb":
                continue
            for alias in node.names:
                sub = f"{mod}.{alias.name}"
                found.append((node.lineno, sub if _exists(sub) else mod))
    return found


def _exists(module: str) -> bool:
    parts = module.split(".")[1:]
    if parts and parts[0] in ("cli", "migrations"):
        base = ROOT.joinpath(*parts)
    else:
        base = ROOT.joinpath("gbdb", *parts)
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def source_files() -> list[Path]:
    files = sorted((ROOT / "gbdb").rglob("*.py")) + sorted((ROOT / "cli").rglob("*.py"))
    files += sorted((ROOT / "migrations").rglob("*.py"))
    return [f for f in files if "__pycache__" not in f.parts]


def test_every_import_follows_the_layer_table():
    wrong = []
    for path in source_files():
        src = layer_of(module_name(path))
        for line, target in gbdb_imports(path):
            dst = layer_of(target)
            if dst in ("core", src) or dst in ALLOWED[src]:
                continue
            wrong.append(f"{path.relative_to(ROOT)}:{line}: {src} imports {target} ({dst})")
    assert not wrong, "imports against the layer table:\n" + "\n".join(wrong)


def test_only_the_pipeline_of_its_peers_is_imported_by_the_top():
    """evaluate, label, formats and demo may use the pipeline; the pipeline uses none of them."""
    for path in source_files():
        if layer_of(module_name(path)) != "pipeline":
            continue
        for line, target in gbdb_imports(path):
            assert layer_of(target) not in (
                "batch",
                "evaluate",
                "label",
                "formats",
                "demo",
                "cli",
            ), f"{path.relative_to(ROOT)}:{line} imports {target}"


@pytest.mark.parametrize(
    "module, target, ok",
    [
        ("gbdb.store.library", "gbdb.segmentation.prior", False),
        ("gbdb.matching.match", "gbdb.store.library", False),
        ("gbdb.draw", "gbdb.store.library", False),
        ("gbdb.matching.match", "gbdb.features.distance", True),
        ("gbdb.pipeline.matcher", "gbdb.formats.coco", False),
        ("gbdb.formats.coco", "gbdb.pipeline", True),
        ("gbdb.params", "gbdb.matching", False),
        ("gbdb.batch.worker", "gbdb.evaluate", True),
        ("gbdb.evaluate", "gbdb.batch.worker", False),
        ("gbdb.pipeline.matcher", "gbdb.batch.cluster", False),
    ],
)
def test_the_table_itself(module, target, ok):
    """The check refuses the arrows the design forbids (so a broken table cannot pass)."""
    src, dst = layer_of(module), layer_of(target)
    assert (dst in ("core", src) or dst in ALLOWED[src]) == ok


def test_the_scan_sees_imports_inside_functions(tmp_path):
    path = tmp_path / "probe.py"
    path.write_text(
        "def f():\n    from gbdb.segmentation import prior\n    import gbdb.store.library\n"
    )
    found = [m for _, m in gbdb_imports(path, module="gbdb.matching.probe")]
    assert found == ["gbdb.segmentation.prior", "gbdb.store.library"]


def test_the_command_line_starts_without_the_vision_code():
    """Every command's help and every quick command answers without loading the matcher:
    the pipeline and scipy are imported by the commands that use them, when they run."""
    import subprocess
    import sys

    code = (
        "import sys, gbdb.cli.app; "
        "print(sorted(m for m in ('gbdb.pipeline', 'gbdb.matching.match', 'scipy.spatial') "
        "if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    assert out.stdout.strip() == "[]"
