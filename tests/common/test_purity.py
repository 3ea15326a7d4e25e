"""The pure core imports no I/O, messaging or clock modules.

Every module of the core packages (pulses, propagation, estimation, detection,
emulation) is checked: numpy in, numpy out.  Zenoh, files and processes live in
``common.edge`` and the node packages.
"""

import ast
from pathlib import Path

import pytest

CORE_PACKAGES = ["pulses", "propagation", "estimation", "detection", "emulation"]
EDGE_PACKAGES = ["edge"]
FORBIDDEN = {"zenoh", "msgpack", "time", "datetime", "os", "pathlib", "socket", "sqlite3",
             "subprocess", "logging", "json", "io", "random", "threading", "sys"}
ROOT = Path(__file__).resolve().parents[2] / "common"
CORE_MODULES = sorted(p for pkg in CORE_PACKAGES for p in (ROOT / pkg).glob("*.py"))


def _imports(path: Path) -> tuple[set[str], set[str]]:
    """Top-level names and ``common.<package>`` names a module imports."""
    tree = ast.parse(path.read_text())
    names, packages = set(), set()
    for node in ast.walk(tree):
        mods = []
        if isinstance(node, ast.Import):
            mods = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            if node.level == 0:
                mods = [node.module]
            elif node.level == 2:                     # from ..edge import x
                mods = ["common." + node.module]
        for m in mods:
            names.add(m.split(".")[0])
            parts = m.split(".")
            if parts[0] == "common" and len(parts) > 1:
                packages.add(parts[1])
    return names, packages


def test_every_module_of_common_is_in_a_known_package():
    loose = [p.name for p in ROOT.glob("*.py") if p.name != "__init__.py"]
    assert not loose, f"modules outside the core and edge packages: {loose}"
    pkgs = {p.name for p in ROOT.iterdir() if (p / "__init__.py").exists()}
    assert pkgs == set(CORE_PACKAGES) | set(EDGE_PACKAGES)


@pytest.mark.parametrize("path", CORE_MODULES, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_core_module_imports_nothing_impure(path):
    names, packages = _imports(path)
    assert not (names & FORBIDDEN), f"{path.name} imports {names & FORBIDDEN}"
    assert not (packages & set(EDGE_PACKAGES)), f"{path.name} imports the edge: {packages & set(EDGE_PACKAGES)}"
