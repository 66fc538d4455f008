"""The arrows between the packages, exactly as docs/architecture.md states them: which package may import
which modules of the others. ``rvd`` and ``sim`` import nothing of the others; ``sensors`` only
``sim``'s state types and stream registry and ``rvd``'s recording schema and shared primitives;
``harness``, the top floor, anything; nothing imports ``harness``."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rvd", "sim", "sensors", "harness")

#: package -> the modules of the OTHER packages it may import ("pkg" alone: any module of pkg).
ALLOWED: dict[str, set[str]] = {
    "rvd": set(),
    "sim": set(),
    "sensors": {"sim.state", "sim.streams", "rvd.drive", "rvd.calibration", "rvd.geometry", "rvd.boxes",
                "rvd.typed_config", "rvd.errors", "rvd.atomic", "rvd.frame_selection"},
    "harness": {"rvd", "sim", "sensors"},
}


def imported_modules(path: Path) -> set[str]:
    """The project modules a file imports, as dotted names of at most two parts (``rvd.drive``):
    ``import a.b``, ``from a.b import c`` and ``from a import b`` (b a module of package a), and
    ``importlib.import_module("a.b")`` / ``__import__("a.b")`` with a constant name."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if "." in node.module:
                names.add(node.module)
            else:
                names.update(f"{node.module}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in (
                "import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant):
            names.add(str(node.args[0].value))
    return {".".join(n.split(".")[:2]) for n in names if n.split(".")[0] in PACKAGES}


def offences(package: str) -> list[str]:
    found = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for module in sorted(imported_modules(path)):
            top = module.split(".")[0]
            if top == package:
                continue
            if top not in ALLOWED[package] and module not in ALLOWED[package]:
                found.append(f"{path.relative_to(ROOT)} imports {module}")
    return found


@pytest.mark.parametrize("package", PACKAGES)
def test_package_imports_only_what_its_arrows_allow(package: str) -> None:
    assert list((ROOT / package).rglob("*.py")), f"no sources found for {package}"
    assert not offences(package), "; ".join(offences(package))


def test_nothing_imports_the_harness() -> None:
    assert all("harness" not in ALLOWED[p] for p in PACKAGES if p != "harness")


def test_the_checker_sees_every_kind_of_import(tmp_path: Path) -> None:
    p = tmp_path / "x.py"
    p.write_text("import os\nfrom sim.state import WorldState\nfrom rvd import geometry\nimport harness.study\n"
                 "import importlib\nimportlib.import_module('sensors.rig')\n")
    assert imported_modules(p) == {"sim.state", "rvd.geometry", "harness.study", "sensors.rig"}


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _import_time_edges() -> dict[str, set[str]]:
    """module -> the project modules it imports when it is imported (module-level statements; an
    import inside a function or under ``if TYPE_CHECKING`` runs later or never)."""
    modules = {_module_name(p): p for package in PACKAGES for p in (ROOT / package).rglob("*.py")}
    edges: dict[str, set[str]] = {}
    for name, path in modules.items():
        tree = ast.parse(path.read_text())
        out: set[str] = set()
        for node in tree.body:
            if isinstance(node, ast.Import):
                out.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                out.add(node.module)
                out.update(f"{node.module}.{a.name}" for a in node.names)
        edges[name] = {m for m in out if m in modules and m != name}
    return edges


def test_there_is_no_import_cycle() -> None:
    edges = _import_time_edges()
    state: dict[str, int] = {}  # 1 on the path, 2 done
    path: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        path.append(m)
        for n in sorted(edges[m]):
            if state.get(n) == 1:
                cycle = [*path[path.index(n):], n]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if n not in state:
                visit(n)
        path.pop()
        state[m] = 2

    for module in sorted(edges):
        if module not in state:
            visit(module)
    assert len(state) > 50
