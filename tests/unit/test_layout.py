"""The house rules, read from the code: which package may import which, and
nothing refers outside the repository."""
from __future__ import annotations

import ast
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("uuv_core", "autopilot", "sim_vehicle", "gcs_tools", "studies")
#: package -> the project packages it must never import (at any depth, lazily or not)
FORBIDDEN = {
    "uuv_core": {"autopilot", "sim_vehicle", "gcs_tools", "studies"},
    "autopilot": {"sim_vehicle", "gcs_tools", "studies"},
    "sim_vehicle": {"autopilot", "gcs_tools", "studies"},
    "gcs_tools": {"autopilot", "sim_vehicle", "studies"},
    "studies": set(),
}


def imported_packages(path: Path) -> set[str]:
    """Top-level names of every absolute import in ``path``."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", PACKAGES)
def test_import_rules(package):
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, package
    broken = {str(f.relative_to(ROOT)): sorted(imported_packages(f) & FORBIDDEN[package]) for f in files}
    assert {f: bad for f, bad in broken.items() if bad} == {}


def test_the_rules_see_a_violation(tmp_path):
    bad = tmp_path / "x.py"
    bad.write_text("def f():\n    from autopilot.core import AutopilotCore\n    import sim_vehicle.hil\n")
    assert imported_packages(bad) == {"autopilot", "sim_vehicle"}


def test_nothing_refers_outside_the_repository():
    tracked = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    if not tracked:
        pytest.skip("not a git checkout")
    hits = []
    for name in tracked:
        path = ROOT / name
        if path.suffix not in {".py", ".md", ".toml", ".json", ".txt", ""} or not path.is_file():
            continue
        text = path.read_text(errors="replace")
        for needle in ("DESIGN" + ".md", "../" + "shared", "/" + "work/"):
            if needle in text:
                hits.append(f"{name}: {needle}")
    assert hits == []
