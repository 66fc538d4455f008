"""DESIGN.md's boundaries: rvd imports neither sim nor sensors; sim imports neither of the others."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {"rvd": {"sim", "sensors"}, "sim": {"sensors", "rvd"}, "sensors": set()}


def _imported_top_levels(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in (
                "import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant):
            names.add(str(node.args[0].value).split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_respects_boundaries(package: str) -> None:
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no sources found for {package}"
    offences = [f"{p.relative_to(ROOT)} imports {name}" for p in files
                for name in sorted(_imported_top_levels(p) & FORBIDDEN[package])]
    assert not offences, "; ".join(offences)


def test_the_checker_sees_a_forbidden_import(tmp_path: Path) -> None:
    p = tmp_path / "x.py"
    p.write_text("import os\nfrom sim.state import WorldState\n"
                 "import importlib\nimportlib.import_module('sensors.rig')\n")
    assert {"sim", "sensors"} <= _imported_top_levels(p)
