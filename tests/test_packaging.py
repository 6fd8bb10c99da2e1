"""Packaging: one import namespace. A wheel built from the tree holds ``muscleplan`` (and its
dist-info) at the top and nothing else, with the preset model files inside."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.network
def test_wheel_has_only_the_muscleplan_namespace(tmp_path, registry):
    import shutil

    source = tmp_path / "src"  # a copy: building writes build/ and *.egg-info beside the sources
    shutil.copytree(
        ROOT,
        source,
        ignore=shutil.ignore_patterns(".*", "build", "*.egg-info", "__pycache__", "out"),
    )
    result = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path), str(source)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    (wheel,) = tmp_path.glob("muscleplan-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names}
    assert top == {"muscleplan", next(t for t in top if t.endswith(".dist-info"))}, sorted(top)
    for stage in ("capture", "retarget", "sim", "plan", "cli"):
        assert f"muscleplan/{stage}/__init__.py" in names
    assert "muscleplan/sim/presets/paper.toml" in names and "muscleplan/pipeline.py" in names
    assert not any(n.startswith("muscleplan/tests/") or n.startswith("muscleplan/bench/") for n in names)
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "muscleplan = muscleplan.cli.main:main" in zipfile.ZipFile(wheel).read(entry).decode()


def test_import_directions():
    """sim imports no other stage; plan only sim; capture and retarget never plan or cli."""
    import ast

    allowed = {
        "sim": {"sim", "errors"},
        "plan": {"plan", "sim", "errors"},
        "capture": {"capture", "sim", "errors"},
        "retarget": {"retarget", "sim", "errors"},
    }
    for stage, ok in allowed.items():
        for path in (ROOT / stage).rglob("*.py"):
            tree = ast.parse(path.read_text())
            for node in ast.walk(tree):
                names = []
                if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("muscleplan"):
                    parts = node.module.split(".")
                    names = [parts[1]] if len(parts) > 1 else [a.name for a in node.names]
                elif isinstance(node, ast.Import):
                    names = [a.name.split(".")[1] for a in node.names if a.name.startswith("muscleplan.")]
                for name in names:
                    assert name in ok, f"{path.relative_to(ROOT)} imports muscleplan.{name}"
