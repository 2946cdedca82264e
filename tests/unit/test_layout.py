"""The house rules, read from the code: which package may import which,
nothing refers outside the repository, and no class is over
:data:`MAX_CLASS_LINES` lines."""
from __future__ import annotations

import ast
import subprocess
import warnings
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


#: the longest a class may be (its ``class`` line to its last, docstring and blank lines included)
MAX_CLASS_LINES = 300
#: classes still over it while their owners split them: (file, class) -> who removes the entry, and when
OVER_THE_LIMIT: dict[tuple[str, str], str] = {}


def class_lengths(path: Path) -> dict[str, int]:
    """Lines of every class in ``path`` (nested ones too), by name."""
    return {node.name: node.end_lineno - node.lineno + 1
            for node in ast.walk(ast.parse(path.read_text(), str(path))) if isinstance(node, ast.ClassDef)}


def long_classes() -> dict[tuple[str, str], int]:
    return {(str(f.relative_to(ROOT)), name): length
            for package in PACKAGES for f in sorted((ROOT / package).rglob("*.py"))
            for name, length in class_lengths(f).items() if length > MAX_CLASS_LINES}


def test_no_class_is_over_300_lines():
    over = {key: length for key, length in long_classes().items() if key not in OVER_THE_LIMIT}
    assert over == {}, f"split these into cohesive pieces (at most {MAX_CLASS_LINES} lines each): {over}"


def test_every_class_over_the_limit_still_is():
    """An entry of OVER_THE_LIMIT goes with the split that makes it needless:
    one that is no longer needed is said (a warning, so that a split landing
    before its entry is removed fails nobody's run)."""
    stale = {key: who for key, who in OVER_THE_LIMIT.items() if key not in long_classes()}
    if stale:
        warnings.warn(f"no longer over {MAX_CLASS_LINES} lines: remove these entries of OVER_THE_LIMIT "
                      f"(tests/unit/test_layout.py): {stale}", stacklevel=1)


def test_the_class_rule_sees_a_long_class(tmp_path):
    long = tmp_path / "x.py"
    long.write_text("class Short:\n    pass\n\n\nclass Long:\n" + "    x = 1\n" * 300
                    + "\n    class Inner:\n        pass\n")
    assert class_lengths(long) == {"Short": 2, "Long": 304, "Inner": 2}


def test_the_wheel_holds_every_package():
    """pyproject.toml lists the packages by name: a new subpackage left out of
    it installs nowhere (the wheel's programs then fail on an import)."""
    import tomllib

    root = Path(__file__).resolve().parents[2]
    listed = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(init.parent.relative_to(root).parts)
             for top in ("uuv_core", "autopilot", "sim_vehicle", "gcs_tools", "studies")
             for init in (root / top).rglob("__init__.py")}
    assert found - listed == set(), f"not in pyproject.toml's packages: {sorted(found - listed)}"
